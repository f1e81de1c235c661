"""``Split.to_hf(db)``: a real ``datasets.Dataset`` holding each agent's history, future and nearby map."""

from __future__ import annotations

import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from splits_testdata import make_agents

from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.database import write_database
from longcomp_bench.io.scenario import Lane, MapFeatures, Polygon, Polyline, Scenario, StopSign, Tracks
from longcomp_bench.splits import load_split
from longcomp_bench.splits.build import write_settings

datasets = pytest.importorskip("datasets")

RADIUS = 30.0


def _scenario(scenario_id: str, track_ids: list[int]) -> Scenario:
    """Random walks; odd scenarios are short (current step 4 of 40), so windows run off both ends."""
    rng = np.random.default_rng(zlib.crc32(scenario_id.encode()))
    short = zlib.crc32(scenario_id.encode()) % 2 == 1
    steps, current = (40, 4) if short else (91, 10)
    ids = [str(t) for t in track_ids] + ["5"]
    a = len(ids)
    position = np.cumsum(rng.normal(size=(a, steps, 3)), axis=1) * 3
    valid = rng.random((a, steps)) > 0.2
    position[~valid] = np.nan  # values at invalid steps are meaningless
    tracks = Tracks(
        ids=np.array(ids),
        object_types=np.array(["VEHICLE"] * a),
        position=position,
        heading=rng.normal(size=(a, steps)),
        velocity=rng.normal(size=(a, steps, 2)),
        size=np.ones((a, steps, 3)),
        valid=valid,
    )
    line = np.stack([np.linspace(-80, 80, 33), np.linspace(-20, 20, 33), np.zeros(33)], 1)
    square = np.array([[5.0, 5, 0], [9, 5, 0], [9, 9, 0], [5, 9, 0]])
    features = MapFeatures(
        lanes=(Lane("l1", "LANE_SURFACE_STREET", line), Lane("l2", "LANE_BIKE_LANE", line[:, [1, 0, 2]])),
        road_edges=(Polyline("e1", "ROAD_EDGE_BOUNDARY", line + [0, 25, 0]),),
        stop_signs=(StopSign("s1", np.array([2.0, -3.0, 0.0])),),
        crosswalks=(Polygon("c1", "CROSSWALK", square),),
    )
    return Scenario(
        scenario_id=scenario_id,
        dataset="toy",
        timestamps=np.arange(steps) * 0.1,
        current_time_index=current,
        tracks=tracks,
        map=features,
    )


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("hf")
    agents = make_agents(n_scenarios=12, agents_per_scenario=3, n_clusters=3)
    write_settings(agents, root / "splits", dataset="toy", command="test")
    by_scn: dict[str, list[int]] = {}
    for sid, tid in zip(agents.scenario_id.tolist(), agents.track_id.tolist()):
        by_scn.setdefault(sid, []).append(tid)
    scenarios = {sid: _scenario(sid, tids) for sid, tids in sorted(by_scn.items())}
    db = write_database(list(scenarios.values()), root / "db", progress=False)
    return root / "splits", db, scenarios


def _expected_window(scenario: Scenario, row: int, first: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """One agent's positions and validity, step by step (the independent computation)."""
    xy, valid = np.zeros((steps, 2), np.float32), np.zeros(steps, bool)
    for j in range(steps):
        t = first + j
        if 0 <= t < scenario.num_steps and scenario.tracks.valid[row, t]:
            xy[j], valid[j] = scenario.tracks.position[row, t, :2], True
    return xy, valid


def _expected_map(scenario: Scenario, center: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The map pieces within RADIUS of ``center``, polyline by polyline, point by point."""
    f = scenario.map
    lines = [(lane.lane_type, lane.polyline) for lane in f.lanes] + [
        (e.kind, e.polyline) for e in f.road_edges
    ]
    lines += [("STOP_SIGN", s.position[None]) for s in f.stop_signs]
    lines += [(c.kind, np.concatenate([c.polygon, c.polygon[:1]])) for c in f.crosswalks]
    pieces = []
    for kind, points in lines:
        current: list[np.ndarray] = []
        for p in points[:, :2].astype(np.float32):
            if np.sum((p - center.astype(np.float32)) ** 2) <= np.float32(RADIUS) ** 2:
                current.append(p)
            elif current:
                pieces.append((kind, np.array(current)))
                current = []
        if current:
            pieces.append((kind, np.array(current)))
    return pieces


def test_rows_hold_history_future_and_map_as_computed_by_hand(built) -> None:
    splits_dir, db, scenarios = built
    split = load_split("closed_world", "train", dataset="toy", splits_dir=splits_dir)
    ds = split.to_hf(db, future=True, map_radius_m=RADIUS)
    assert isinstance(ds, datasets.Dataset) and ds.num_rows == len(split)
    assert {"history_xy", "history_valid", "future_xy", "map_polylines", "c_e", "kalman_6s"} <= set(
        ds.column_names
    )
    assert ds.features["history_xy"].length == 11 and ds.features["future_valid"].length == 80
    rows = ds.with_format("numpy")
    for k, (sid, tid) in enumerate(split.keys):
        item = rows[k]
        assert item["scenario_id"] == sid and item["track_id"] == tid
        scenario = scenarios[sid]
        row = scenario.tracks.ids.tolist().index(str(tid))
        now = scenario.current_time_index
        xy, valid = _expected_window(scenario, row, now - 10, 11)
        assert item["history_xy"].shape == (11, 2) and item["history_xy"].dtype == np.float32
        np.testing.assert_array_equal(item["history_valid"], valid)
        np.testing.assert_array_equal(item["history_xy"], xy)
        xy, valid = _expected_window(scenario, row, now + 1, 80)
        np.testing.assert_array_equal(item["future_valid"], valid)
        np.testing.assert_array_equal(item["future_xy"], xy)
        expected = _expected_map(scenario, scenario.tracks.position[row, now, :2])
        got = list(zip(ds[k]["map_polyline_type"], ds[k]["map_polylines"]))
        assert [kind for kind, _ in got] == [kind for kind, _ in expected]
        for (_, g), (_, e) in zip(got, expected):
            np.testing.assert_array_equal(np.array(g, dtype=np.float32), e)
    short = [k for k, (sid, _) in enumerate(split.keys) if scenarios[sid].num_steps == 40]
    assert short and not rows[short[0]]["history_valid"][:6].any()  # before the first step
    assert not rows[short[0]]["future_valid"][35:].any()  # past the last step


def test_it_behaves_as_a_dataset_filtered_saved_and_memory_mapped(built, tmp_path: Path) -> None:
    splits_dir, db, _ = built
    split = load_split("closed_world", "val", dataset="toy", splits_dir=splits_dir)
    in_memory = split.to_hf(db)
    assert "future_xy" not in in_memory.column_names and "map_polylines" not in in_memory.column_names
    mapped = split.to_hf(db, out=tmp_path / "val.arrow")
    assert (tmp_path / "val.arrow").is_file() and mapped.num_rows == len(split)
    assert mapped.with_format("numpy")[:]["history_xy"].shape == (len(split), 11, 2)
    np.testing.assert_array_equal(
        mapped.with_format("numpy")[:]["history_xy"], in_memory.with_format("numpy")[:]["history_xy"]
    )
    some = mapped.filter(lambda r: r["object_type"] == "VEHICLE")
    assert some.num_rows == sum(t == "VEHICLE" for t in split.manifest.column("object_type").to_pylist())
    mapped.save_to_disk(str(tmp_path / "saved"))
    reloaded = datasets.load_from_disk(str(tmp_path / "saved"))
    assert (
        reloaded.column_names == mapped.column_names
        and reloaded[0]["history_valid"] == mapped[0]["history_valid"]
    )
    torch = pytest.importorskip("torch")
    batch = next(
        iter(
            torch.utils.data.DataLoader(
                in_memory.with_format("torch", columns=["history_xy", "track_id"]), batch_size=2
            )
        )
    )
    assert batch["history_xy"].shape == (2, 11, 2) and batch["history_xy"].dtype == torch.float32


def test_labels_only_without_a_database_and_errors(built) -> None:
    splits_dir, db, scenarios = built
    split = load_split("closed_world", "test_seen", dataset="toy", splits_dir=splits_dir)
    assert split.to_hf().column_names == split.manifest.column_names
    with pytest.raises(ConfigError, match="pass db="):
        split.to_hf(future=True)
    with pytest.raises(ConfigError, match="map_radius_m must be positive"):
        split.to_hf(db, map_radius_m=0)
    smaller = write_database([scenarios[split.scenario_ids[0]]], db.parent / "smaller", progress=False)
    if len(split.scenario_ids) > 1:
        with pytest.raises(ManifestError, match=f"{split.scenario_ids[1]}"):
            split.to_hf(smaller)
    empty = replace(split, manifest=split.manifest.slice(0, 0))
    assert empty.to_hf(db, future=True, map_radius_m=RADIUS).num_rows == 0
