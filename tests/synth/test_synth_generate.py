"""generate(): WOMD layout, metadata, determinism and independence from how a job is split."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synth_helpers import SEED, SMALL, scenarios

from longcomp_bench.errors import ConfigError
from longcomp_bench.io.scenario import FOCAL_TYPES, SIGNAL_STATES
from longcomp_bench.io.validate import assert_scenarios_equal, validate_scenario
from longcomp_bench.synth import SYNTH_DATASET, SYNTH_VERSION, SynthConfig, generate, scenario_id_for


def test_womd_layout_and_validation() -> None:
    for s in scenarios():
        validate_scenario(s)
        assert s.dataset == SYNTH_DATASET == "longcomp-synth" and s.version == SYNTH_VERSION
        assert s.num_steps == 91 and s.current_time_index == 10
        np.testing.assert_allclose(np.diff(s.timestamps), 0.1)
        assert len(s.scenario_id) == 16 and int(s.scenario_id, 16) >= 0
        assert set(s.tracks.object_types) <= set(FOCAL_TYPES)
        assert 1 <= s.tracks.num_tracks <= 128
        assert s.tracks.valid[s.sdc_index].all(), "the SDC is observed at every step"
        assert s.tracks.object_types[s.sdc_index] == "VEHICLE"
    assert len({s.scenario_id for s in scenarios()}) == len(scenarios())


def test_tracks_come_and_go() -> None:
    valid = np.concatenate([s.tracks.valid for s in scenarios()])
    partial = valid.any(axis=1) & ~valid.all(axis=1)
    assert partial.mean() > 0.2
    late_start = valid.argmax(axis=1) > 0
    early_end = ~valid[:, -1]
    assert late_start.any() and early_end.any()
    # Gaps inside a track (occlusions), not only late starts and early ends.
    runs = (np.diff(valid.astype(np.int8), axis=1) == 1).sum(axis=1)
    assert (runs >= 2).any()


def test_tracks_to_predict_are_chosen_the_womd_way() -> None:
    chosen_moving, all_moving = [], []
    for s in scenarios():
        ttp = s.tracks_to_predict
        assert ttp.dtype == np.int64 and 1 <= ttp.size <= 8
        assert np.unique(ttp).size == ttp.size
        valid = s.tracks.valid
        assert valid[ttp, s.current_time_index].all()
        assert (valid[ttp, s.current_time_index + 1 :].sum(axis=1) >= 40).all()
        assert set(s.tracks_to_predict_difficulty.tolist()) <= {1, 2}
        xy = s.tracks.position[..., :2]
        disp = np.where(valid, np.linalg.norm(xy - xy[:, s.current_time_index][:, None], axis=-1), 0).max(
            axis=1
        )
        cand = valid[:, s.current_time_index] & (valid[:, s.current_time_index + 1 :].sum(axis=1) >= 40)
        chosen_moving.append((disp[ttp] > 2.0).mean())
        all_moving.append((disp[cand] > 2.0).mean())
        assert len(s.objects_of_interest) in (0, 2)
        assert set(s.objects_of_interest) <= set(s.tracks.ids)
    assert np.mean(chosen_moving) > np.mean(all_moving), "selection is biased toward moving agents"


def test_type_mix_sizes_and_speed_limits() -> None:
    types = np.concatenate([s.tracks.object_types for s in scenarios()])
    assert {"VEHICLE", "PEDESTRIAN", "CYCLIST"} <= set(types)
    for s in scenarios():
        tr = s.tracks
        for kind, (lo, hi) in {
            "VEHICLE": (3.4, 13.0),
            "PEDESTRIAN": (0.3, 1.5),
            "CYCLIST": (1.3, 2.3),
        }.items():
            rows = tr.object_types == kind
            if rows.any():
                length = tr.size[rows, :, 0][tr.valid[rows]]
                assert lo <= length.min() and length.max() <= hi, kind
        limits = {lane.speed_limit_mph for lane in s.map.lanes}
        assert limits and all(5.0 <= v <= 70.0 and float(v).is_integer() for v in limits), "mph as in WOMD"


def test_traffic_lights_cycle_with_raw_state_names() -> None:
    lit = [s for s in scenarios(48) if s.traffic_lights]
    assert lit, "some scenarios are signalised"
    changed = 0
    for s in lit:
        lane_ids = {lane.id for lane in s.map.lanes}
        for light in s.traffic_lights:
            assert light.lane_id in lane_ids
            assert light.states.shape == (91,) and set(light.states) <= set(SIGNAL_STATES)
            changed += int((light.states[1:] != light.states[:-1]).any())
        assert "signal" in s.extra_metadata["synth_controls"]
    assert changed > 0


def test_same_seed_same_scenarios_and_prefix_property() -> None:
    a = list(generate(3, seed=SEED, config=SMALL))
    b = scenarios()[:3]
    for x, y in zip(a, b):
        assert_scenarios_equal(x, y)
    # Scenario i depends only on (seed, i): a shard starting at 5 sees the same scenarios.
    c = list(generate(2, seed=SEED, config=SMALL, start=5))
    for x, y in zip(c, scenarios()[5:7]):
        assert_scenarios_equal(x, y)
    assert c[0].scenario_id == scenario_id_for(SEED, 5)
    other = next(generate(1, seed=SEED + 1, config=SMALL))
    assert other.scenario_id != b[0].scenario_id


def test_block_size_does_not_change_a_scenario() -> None:
    # Scenarios simulated alone or next to others come out bit-identical.
    alone = list(generate(3, seed=SEED, config=dataclasses.replace(SMALL, batch_size=1)))
    for x, y in zip(alone, scenarios()[:3]):
        assert_scenarios_equal(x, y)


def test_noise_free_config_changes_only_the_observation() -> None:
    clean = scenarios(4, noise=False)
    noisy = scenarios(4)
    for c, n in zip(clean, noisy):
        assert c.scenario_id == n.scenario_id
        assert c.extra_metadata["synth_layout"] == n.extra_metadata["synth_layout"]
        assert len(c.map.lanes) == len(n.map.lanes)
    assert SynthConfig().without_noise().sensor.position_noise_m == 0.0


def test_block_size_argument_changes_nothing_but_speed() -> None:
    # Blocks of 3 from index 1 (not aligned to the batch size) give the same scenarios.
    blocked = list(generate(5, seed=SEED, config=SMALL, start=1, block_size=3))
    for x, y in zip(blocked, scenarios()[1:6]):
        assert_scenarios_equal(x, y)
    with pytest.raises(ConfigError, match="block_size"):
        list(generate(1, seed=SEED, config=SMALL, block_size=0))
