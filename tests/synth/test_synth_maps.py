"""Procedural maps: lane connectivity, neighbours, boundaries, junction devices and signals."""

from __future__ import annotations

import numpy as np
import pytest

from longcomp_bench.io.scenario import SIGNAL_STATES
from longcomp_bench.synth import LAYOUTS, MapConfig
from longcomp_bench.synth.geometry import polyline_headings, wrap_angle
from longcomp_bench.synth.maps import CONTROL_NONE, CONTROL_SIGNAL, build_map

STEPS = 103


def one_layout(layout: str) -> MapConfig:
    weights = tuple(1.0 if name == layout else 0.0 for name in LAYOUTS)
    return MapConfig(layout_weights=weights)


def maps(layout: str, count: int = 6):
    config = one_layout(layout)
    return [build_map(np.random.default_rng([5, k]), config, STEPS) for k in range(count)]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_lane_graph_is_consistent(layout: str) -> None:
    for smap in maps(layout):
        feats = smap.to_features()
        lanes = feats.lane_by_id()
        lines = {p.id: p.kind for p in feats.road_lines}
        edges = {p.id for p in feats.road_edges}
        assert len(lanes) == len(feats.lanes), "lane ids are unique"
        for lane in feats.lanes:
            assert lane.polyline.shape[0] >= 2 and lane.polyline.shape[1] == 3
            assert np.isfinite(lane.polyline).all()
            for nxt in lane.exit_lanes:
                assert lane.id in lanes[nxt].entry_lanes
                # Consecutive lanes join without a gap.
                assert np.allclose(lane.polyline[-1], lanes[nxt].polyline[0], atol=1e-6)
            for prv in lane.entry_lanes:
                assert lane.id in lanes[prv].exit_lanes
            for side, other_side in (
                ("left_neighbors", "right_neighbors"),
                ("right_neighbors", "left_neighbors"),
            ):
                for nb in getattr(lane, side):
                    other = lanes[nb.feature_id]
                    assert lane.id in [n.feature_id for n in getattr(other, other_side)]
                    assert nb.self_end_index == lane.polyline.shape[0] - 1
                    assert nb.neighbor_end_index == other.polyline.shape[0] - 1
                    # Same direction, side by side.
                    dh = wrap_angle(
                        polyline_headings(lane.polyline[:, :2]) - polyline_headings(other.polyline[:, :2])
                    )
                    assert np.abs(dh).max() < np.radians(20)
                    gap = np.linalg.norm(lane.polyline[:, :2] - other.polyline[:, :2], axis=1)
                    assert 1.0 < gap.min() and gap.max() < 4.5
            for seg in lane.left_boundaries + lane.right_boundaries:
                assert seg.boundary_feature_id in lines or seg.boundary_feature_id in edges
                if seg.boundary_feature_id in lines:
                    assert seg.boundary_type == lines[seg.boundary_feature_id]
                else:
                    assert seg.boundary_type == "UNKNOWN"  # WOMD: road-edge boundaries carry no line type
            assert lane.speed_limit_mph in SPEED_LIMITS_MPH


_CFG = MapConfig()
SPEED_LIMITS_MPH = _CFG.main_speed_limits_mph + _CFG.minor_speed_limits_mph + _CFG.freeway_speed_limits_mph


@pytest.mark.parametrize("layout", ["intersection4", "intersection3", "corridor"])
def test_junctions_connect_every_approach(layout: str) -> None:
    for smap in maps(layout):
        arms = sorted(len(j.arms) for j in smap.junctions)
        assert arms == {"intersection4": [4], "intersection3": [3], "corridor": [3, 4]}[layout]
        for junction in smap.junctions:
            for arm in junction.arms:
                road = smap.roads[arm.road]
                table = road.bwd if arm.at_start else road.fwd
                for row in table:  # every lane entering the junction continues through it
                    assert smap.lanes[row[-1]].exits, f"dead-end approach lane in {layout}"
            movements = {smap.lanes[c].movement for c in junction.connectors}
            assert {0, 1, 2} <= movements or len(junction.arms) == 3
            assert all(smap.lanes[c].junction >= 0 for c in junction.connectors)
        feats = smap.to_features()
        assert any(lane.interpolating for lane in feats.lanes)


def test_signals_and_stop_signs() -> None:
    changes = 0
    seen_signal = seen_stop = False
    for layout in ("intersection4", "intersection3", "corridor"):
        for smap in maps(layout, 8):
            feats = smap.to_features()
            lanes = feats.lane_by_id()
            if smap.control == CONTROL_SIGNAL:
                seen_signal = True
                assert smap.signals
            for sig in smap.signals:
                assert set(sig.raw) <= set(SIGNAL_STATES)
                assert smap.lanes[sig.lane].junction >= 0, "lights sit on junction lanes, as in WOMD"
                assert np.allclose(sig.stop_point, smap.lanes[sig.lane].polyline[0])
                changes += int((sig.raw[1:] != sig.raw[:-1]).any())
                assert ((sig.code == 3) == np.isin(sig.raw, ["LANE_STATE_GO", "LANE_STATE_ARROW_GO"])).all()
            for sign in feats.stop_signs:
                seen_stop = True
                assert sign.lanes and all(lanes[lid].interpolating is False for lid in sign.lanes)
                ends = np.array([lanes[lid].polyline[-1] for lid in sign.lanes])
                assert np.linalg.norm(ends[:, :2] - sign.position[:2], axis=1).min() < 15.0
    assert seen_signal and seen_stop
    assert changes > 0, "signal states cycle over time"


@pytest.mark.parametrize("layout", ["arterial", "freeway"])
def test_roads_without_junctions(layout: str) -> None:
    for smap in maps(layout):
        assert smap.control == CONTROL_NONE and not smap.junctions and not smap.signals
        feats = smap.to_features()
        types = {lane.lane_type for lane in feats.lanes}
        if layout == "freeway":
            assert types == {"LANE_FREEWAY"}
            assert not smap.ped_paths and not feats.crosswalks
            assert any(e.kind == "ROAD_EDGE_MEDIAN" for e in feats.road_edges)
        else:
            assert "LANE_SURFACE_STREET" in types


def test_polygons_and_road_lines() -> None:
    kinds_seen: set[str] = set()
    polygons = 0
    for layout in LAYOUTS:
        for smap in maps(layout, 4):
            feats = smap.to_features()
            for poly in feats.crosswalks + feats.speed_bumps + feats.driveways:
                assert poly.polygon.shape == (4, 3)
                polygons += 1
            kinds_seen |= {p.kind for p in feats.road_lines} | {p.kind for p in feats.road_edges}
    assert polygons > 0
    assert {
        "ROAD_LINE_BROKEN_SINGLE_WHITE",
        "ROAD_LINE_SOLID_DOUBLE_YELLOW",
        "ROAD_EDGE_BOUNDARY",
    } <= kinds_seen


def test_global_frame_is_rotated_and_translated() -> None:
    smap = maps("intersection4", 1)[0]
    feats = smap.to_features()
    pts = np.concatenate([lane.polyline for lane in feats.lanes])
    assert np.abs(pts[:, :2].mean(axis=0)).max() > 10.0 or smap.translation.max() < 10.0
    local = smap.lanes[0].polyline
    back = smap.to_global(local)
    assert np.allclose(back, feats.lanes[0].polyline[:, :2])
    # Distances are preserved by the transform.
    assert np.allclose(
        np.linalg.norm(np.diff(back, axis=0), axis=1), np.linalg.norm(np.diff(local, axis=0), axis=1)
    )
