"""Generator v2: a real difficulty tail (checked with the benchmark's own Kalman difficulty),
determinism, and v1 left exactly as it was."""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from synth_helpers import SEED, SMALL_V2, scenarios

from longcomp_bench.errors import ConfigError
from longcomp_bench.features.config import FeatureConfig
from longcomp_bench.features.difficulty import difficulty_class, kalman_difficulty
from longcomp_bench.io.database import database_fingerprint, read_database
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.io.validate import assert_scenarios_equal, validate_scenario
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor
from longcomp_bench.synth import SynthConfig, generate, write_synthetic_database

# Band of the class shares of focal agents over 96 scenarios (docs/synthetic_data.md gives the
# mix over 4,096: 4.7 % hard and 13.9 % medium; 96 scenarios spread around it).
V2_HARD_BAND = (0.02, 0.10)
V2_MEDIUM_BAND = (0.09, 0.25)

# v1 pinned: (scenario id, tracks, tracks_to_predict, event types, lanes, sum of x and of y of the
# valid positions relative to the SDC at the current step, sum of |velocity|, sum of headings).
V1_PIN = (
    (
        "74d0f222487c7933",
        28,
        (0, 1, 4, 7, 9, 10, 12, 13),
        (),
        148,
        7041.0474320016465,
        32348.85419019885,
        7042.4518825334435,
        848.9892216902201,
    ),
    (
        "1f74523a74afc826",
        61,
        (3, 5, 15, 16, 27, 28, 45, 55),
        (),
        102,
        92070.70908826808,
        93030.90762423165,
        32449.926906881185,
        -259.35937367387766,
    ),
    (
        "39af40f576a81a3f",
        48,
        (6, 15, 16, 21, 25, 37, 38, 43),
        (),
        80,
        -62365.7845312686,
        10782.346941634694,
        6973.175575383521,
        3073.9022723903727,
    ),
    (
        "b1320e1980c23b7c",
        97,
        (6, 16, 18, 24, 27, 29, 70, 90),
        ("cut_in",),
        78,
        -110328.32825542023,
        167592.1312154203,
        28905.51608866547,
        1264.3227478580113,
    ),
)


def focal_classes(scenarios_: tuple[Scenario, ...]) -> collections.Counter:
    """Difficulty class of every focal agent, computed as the characterization stage does."""
    config = FeatureConfig()
    counts: collections.Counter = collections.Counter()
    for s in scenarios_:
        cur = s.current_time_index
        start = max(0, cur + 1 - config.history_steps)
        rows = s.tracks_to_predict
        xy = s.tracks.position[rows, :, :2]
        valid = s.tracks.valid[rows]
        kalman = kalman_difficulty(
            xy[:, start : cur + 1],
            valid[:, start : cur + 1],
            xy[:, cur + 1 :],
            valid[:, cur + 1 :],
            horizons=config.kalman_horizons,
        )
        counts.update(difficulty_class(kalman, config.difficulty_thresholds).tolist())
    return counts


def test_v1_output_is_pinned() -> None:
    # The default generator must not move: the frozen longcomp-synth v1 benchmark is regenerated
    # from it. Tolerances allow last-bit rounding only (1e-5 m over ~10^4 positions).
    for s, (sid, n, ttp, kinds, lanes, sx, sy, sv, sh) in zip(generate(4, seed=0), V1_PIN):
        assert (
            s.scenario_id,
            s.tracks.num_tracks,
            tuple(s.tracks_to_predict.tolist()),
            len(s.map.lanes),
        ) == (sid, n, ttp, lanes)
        assert tuple(sorted(e["type"] for e in s.extra_metadata["synth_events"])) == kinds
        v = s.tracks.valid
        rel = s.tracks.position[..., :2] - s.tracks.position[s.sdc_index, s.current_time_index, :2]
        got = (
            rel[..., 0][v].sum(),
            rel[..., 1][v].sum(),
            np.abs(s.tracks.velocity[v]).sum(),
            s.tracks.heading[v].sum(),
        )
        np.testing.assert_allclose(got, (sx, sy, sv, sh), rtol=1e-10, atol=1e-6)
        assert s.version == "v1.0"


def test_v2_has_a_difficulty_tail_and_v1_does_not() -> None:
    v2 = focal_classes(scenarios(96, generator="v2"))
    total = sum(v2.values())
    assert total > 600
    hard, medium = v2["hard"] / total, v2["medium"] / total
    assert V2_HARD_BAND[0] <= hard <= V2_HARD_BAND[1], f"v2: {hard:.1%} hard"
    assert V2_MEDIUM_BAND[0] <= medium <= V2_MEDIUM_BAND[1], f"v2: {medium:.1%} medium"
    v1 = focal_classes(scenarios(96))
    assert v1["hard"] / sum(v1.values()) < 0.01, "v1 is the benchmark without a tail"
    assert v2["hard"] > 5 * max(v1["hard"], 1)


def test_v2_hard_agents_come_from_several_manoeuvres() -> None:
    by_event: collections.Counter = collections.Counter()
    config = FeatureConfig()
    for s in scenarios(96, generator="v2"):
        cur = s.current_time_index
        rows = s.tracks_to_predict
        xy, valid = s.tracks.position[rows, :, :2], s.tracks.valid[rows]
        start = cur + 1 - config.history_steps
        kalman = kalman_difficulty(
            xy[:, start : cur + 1], valid[:, start : cur + 1], xy[:, cur + 1 :], valid[:, cur + 1 :]
        )
        hard = set(rows[difficulty_class(kalman) == "hard"].tolist())
        for ev in s.extra_metadata["synth_events"]:
            row = s.tracks.index_of(ev["track_ids"][0])
            if row in hard:
                by_event[ev["type"]] += 1
                hard.discard(row)
    assert len(by_event) >= 3, by_event
    assert max(by_event.values()) < 0.7 * sum(by_event.values()), (
        f"hard agents concentrated in one event: {by_event}"
    )


def test_v2_scenarios_are_valid_and_named_v2() -> None:
    for s in scenarios(16, generator="v2"):
        validate_scenario(s)
        assert s.version == "v2.0" and s.dataset == "longcomp-synth"
        assert s.tracks.valid[s.sdc_index].all()
        assert 1 <= s.tracks_to_predict.size <= 8


def test_v2_keeps_v1_maps_and_draws() -> None:
    # v2 manoeuvres draw from a stream of their own: scenario i has v1's map (and seed words).
    for a, b in zip(scenarios(8), scenarios(8, generator="v2")):
        assert a.scenario_id == b.scenario_id
        assert a.extra_metadata["synth_layout"] == b.extra_metadata["synth_layout"]
        assert [lane.id for lane in a.map.lanes] == [lane.id for lane in b.map.lanes]
        np.testing.assert_array_equal(a.map.lanes[0].polyline, b.map.lanes[0].polyline)


def test_v2_does_not_depend_on_blocks_or_shards() -> None:
    alone = list(generate(3, seed=SEED, config=dataclasses.replace(SMALL_V2, batch_size=1)))
    for x, y in zip(alone, scenarios(24, generator="v2")[:3]):
        assert_scenarios_equal(x, y)
    later = list(generate(2, seed=SEED, config=SMALL_V2, start=5))
    for x, y in zip(later, scenarios(24, generator="v2")[5:7]):
        assert_scenarios_equal(x, y)


def test_v2_database_is_identical_with_one_or_two_workers(tmp_path: Path) -> None:
    tiny = dataclasses.replace(SMALL_V2, batch_size=4)
    one = write_synthetic_database(
        tmp_path / "one", 10, SEED, tiny, SequentialExecutor(progress=False), shard_size=4
    )
    two = write_synthetic_database(
        tmp_path / "two", 10, SEED, tiny, ProcessExecutor(workers=2, progress=False), shard_size=4
    )
    files = {p.relative_to(one): p.read_bytes() for p in sorted(one.rglob("*")) if p.is_file()}
    assert files == {p.relative_to(two): p.read_bytes() for p in sorted(two.rglob("*")) if p.is_file()}
    assert database_fingerprint(one) == database_fingerprint(two)
    names = [p.name for p in one.rglob("sd_*.pkl")]
    assert len(names) == 10 and all(name.startswith("sd_longcomp-synth_v2.0_") for name in names)
    assert read_database(one)[0].version == "v2.0"


def test_presets_and_their_serialisation() -> None:
    assert SynthConfig.preset("v1") == SynthConfig()
    v2 = SynthConfig.preset("v2")
    assert v2.generator == "v2" and v2.version == "v2.0" and v2.events.plants_manoeuvres
    assert SynthConfig.from_dict(v2.to_dict()) == v2
    assert v2.fingerprint() != SynthConfig().fingerprint()
    # v1 serialises exactly as before v2 existed (its databases keep their manifests).
    assert SynthConfig().fingerprint() == "7dfc7fa8db9f0ee6"
    assert "generator" not in SynthConfig().to_dict() and "launch" not in SynthConfig().to_dict()["events"]
    with pytest.raises(ConfigError, match="unknown generator"):
        SynthConfig.preset("v3")
    with pytest.raises(ConfigError, match="generator"):
        SynthConfig(generator="v9")
    with pytest.raises(ConfigError, match="event_window_s"):
        SynthConfig().with_events(event_window_s=(3.0, 1.0))
    with pytest.raises(ConfigError, match="manoeuvre_rng"):
        from longcomp_bench.synth.agents import populate
        from longcomp_bench.synth.generator import scenario_rng
        from longcomp_bench.synth.maps import build_map

        rng = scenario_rng(0, 0)
        populate(build_map(rng, v2.map, 103), rng, v2)
