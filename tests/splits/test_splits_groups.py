"""Overlapping windows of one log: the same track never lands in two splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from longcomp_bench.features import FeatureConfig
from longcomp_bench.features.pipeline import characterize_database
from longcomp_bench.features.store import read_features
from longcomp_bench.io.database import read_database, write_database
from longcomp_bench.io.windowing import window_scenario
from longcomp_bench.splits import load_split
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.build import write_settings
from longcomp_bench.splits.config import SETTINGS, SPLITS, SplitConfig
from longcomp_bench.splits.groups import WindowSources, overlap_groups, window_sources


def test_overlap_groups_chain_overlapping_windows_of_one_track() -> None:
    # Log L cut at starts 0, 20, 40 (length 91: a chain) and 200 (no overlap); log M at 0.
    sources = WindowSources(
        source_id={"L0": "L", "L20": "L", "L40": "L", "L200": "L", "M0": "M"},
        start={"L0": 0, "L20": 20, "L40": 40, "L200": 200, "M0": 0},
        length={"L0": 91, "L20": 91, "L40": 91, "L200": 91, "M0": 91},
    )
    sid = np.array(["L0", "L20", "L40", "L200", "L0", "L40", "M0"])
    tid = np.array([1, 1, 1, 1, 2, 2, 1])
    g = overlap_groups(sid, tid, sources)
    assert g[0] == g[1] == g[2]  # track 1 of L, chained through w20
    assert len({g[0], g[3], g[4], g[6]}) == 4  # w200 apart; track 2 apart; log M apart
    assert g[4] == g[5]  # track 2 in w0 and w40 only: 40 steps apart, so they still share steps
    stride_100 = WindowSources({"a": "L", "b": "L"}, {"a": 0, "b": 100}, {"a": 91, "b": 91})
    assert len(set(overlap_groups(np.array(["a", "b"]), np.array([1, 1]), stride_100))) == 2


def test_without_windows_the_build_is_the_per_agent_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 400
    sid = np.char.add("s", (np.arange(n) // 8).astype(str))
    tid = (np.arange(n) % 8).astype(np.int64)
    agents = SplitAgents.from_arrays(
        sid,
        tid,
        np.full(n, "VEHICLE"),
        np.char.add("VEHICLE/", rng.integers(0, 5, n).astype(str)),
        np.char.add("VEHICLE/", rng.integers(0, 5, n).astype(str)),
        rng.uniform(0, 80, (n, 3)),
    )
    plain = write_settings(agents, tmp_path / "a", dataset="toy", version="1")
    own = WindowSources(
        {s: s for s in np.unique(sid)}, {s: 0 for s in np.unique(sid)}, {s: 91 for s in np.unique(sid)}
    )
    same = write_settings(agents, tmp_path / "b", dataset="toy", version="1", sources=own)
    for setting in SETTINGS:
        assert plain[setting].read_bytes() == same[setting].read_bytes()


def test_the_real_20_s_log_windowed_with_stride_20_keeps_each_track_in_one_split(
    scenarionet_root: Path, tmp_path: Path
) -> None:
    """The ScenarioNet overpass log (199 steps) cut into six 91-step windows 20 steps apart. Labels
    here depend on the window, so one track gets different contexts at different times, as real
    labels do; without grouping its windows would land in different splits."""
    source = read_database(scenarionet_root / "overpass")[0]
    windows = window_scenario(source, stride=20)
    assert len(windows) == 6
    db = write_database(windows, tmp_path / "db")
    table = read_features(characterize_database(db, tmp_path / "features", FeatureConfig(), agents="all"))
    window_index = np.array([int(s.rpartition("_w")[2]) // 20 for s in table.scenario_id])
    types = table.object_type.astype(str)
    c_e = np.char.add(np.char.add(types, "/"), ((table.track_id + window_index) % 4).astype(str))
    c_s = np.char.add(np.char.add(types, "/"), ((table.track_id // 3 + window_index) % 3).astype(str))
    agents = SplitAgents.from_arrays(table.scenario_id, table.track_id, types, c_e, c_s, table.kalman)
    sources = window_sources(read_database(db), table.scenario_id)
    assert sources.has_windows and set(sources.source_id.values()) == {source.scenario_id}
    config = SplitConfig(test_unseen_fraction=0.2)
    grouped = write_settings(
        agents, tmp_path / "grouped", dataset="overpass", version="1", config=config, sources=sources
    )
    ungrouped = write_settings(agents, tmp_path / "plain", dataset="overpass", version="1", config=config)

    def splits_per_track(folder: Path, setting: str) -> dict[int, set[str]]:
        out: dict[int, set[str]] = {}
        for name in SPLITS:
            manifest = load_split(setting, name, "overpass", "1", splits_dir=folder).manifest
            for track in manifest.column("track_id").to_pylist():
                out.setdefault(track, set()).add(name)
        return out

    for setting in SETTINGS:
        # Every window of this log overlaps the next, so a track's windows form one group.
        assert all(len(names) == 1 for names in splits_per_track(tmp_path / "grouped", setting).values())
        assert any(len(names) > 1 for names in splits_per_track(tmp_path / "plain", setting).values())
        card = load_split(setting, "train", "overpass", "1", splits_dir=tmp_path / "grouped").card
        assert card["overlap"]["groups_over_several_windows"] > 0
        kept = sum(card["counts"][name] for name in SPLITS)
        dropped = card["overlap"]["dropped_seen"] + card["overlap"]["dropped_unseen"]
        assert kept + dropped == len(agents) and card["counts"]["test_unseen"] > 0
    assert grouped.keys() == ungrouped.keys()
