"""Hand-built scenarios for the viz tests: a four-way junction with lanes, crosswalks, signs, signals."""

from __future__ import annotations

import numpy as np

from longcomp_bench.io.scenario import (
    Lane,
    MapFeatures,
    Polygon,
    Polyline,
    Scenario,
    StopSign,
    Tracks,
    TrafficLight,
)

T = 91
CURRENT = 10


def _line(start: tuple[float, float], end: tuple[float, float], n: int = 30) -> np.ndarray:
    xy = np.linspace(start, end, n)
    return np.column_stack([xy, np.zeros(n)])


def junction_map() -> MapFeatures:
    lanes = (
        Lane("l0", "LANE_SURFACE_STREET", _line((-60, -2), (60, -2)), speed_limit_mph=25.0),
        Lane("l1", "LANE_SURFACE_STREET", _line((60, 2), (-60, 2)), speed_limit_mph=25.0),
        Lane("l2", "LANE_SURFACE_STREET", _line((2, -60), (2, 60))),
        Lane("l3", "LANE_SURFACE_STREET", _line((-2, 60), (-2, -60))),
    )
    edges = tuple(
        Polyline(f"e{i}", "ROAD_EDGE_BOUNDARY", _line(a, b))
        for i, (a, b) in enumerate(
            [((-60, -5), (-5, -5)), ((5, -5), (60, -5)), ((-60, 5), (-5, 5)), ((5, 5), (60, 5))]
        )
    )
    lines = (
        Polyline("r0", "ROAD_LINE_SOLID_DOUBLE_YELLOW", _line((-60, 0), (-6, 0))),
        Polyline("r1", "ROAD_LINE_BROKEN_SINGLE_WHITE", _line((6, 0), (60, 0))),
    )
    crosswalk = np.array([[-9.0, -5, 0], [-6, -5, 0], [-6, 5, 0], [-9, 5, 0]])
    return MapFeatures(
        lanes=lanes,
        road_lines=lines,
        road_edges=edges,
        stop_signs=(StopSign("s0", np.array([-7.0, -6.0, 0.0]), lanes=("l0",)),),
        crosswalks=(Polygon("c0", "CROSSWALK", crosswalk),),
        speed_bumps=(Polygon("b0", "SPEED_BUMP", crosswalk + np.array([30.0, 0, 0])),),
    )


def make_scene(scenario_id: str, track_ids: list[int], seed: int = 0) -> Scenario:
    """Agents driving through the junction; the first is a vehicle heading east."""
    rng = np.random.default_rng(seed)
    n = len(track_ids)
    t = np.arange(T) * 0.1
    start = rng.uniform(-40, 0, size=(n, 2))
    velocity = rng.uniform(-8, 8, size=(n, 2))
    start[0], velocity[0] = (-30.0, -2.0), (8.0, 0.0)
    position = np.zeros((n, T, 3))
    position[:, :, :2] = start[:, None, :] + velocity[:, None, :] * t[None, :, None]
    valid = np.ones((n, T), dtype=bool)
    if n > 2:
        valid[2, :5] = False
    types = np.array((["VEHICLE", "PEDESTRIAN", "CYCLIST", "VEHICLE"] * n)[:n])
    tracks = Tracks(
        ids=np.array([str(i) for i in track_ids]),
        object_types=types,
        position=position,
        heading=np.repeat(np.arctan2(velocity[:, 1], velocity[:, 0])[:, None], T, axis=1),
        velocity=np.repeat(velocity[:, None, :], T, axis=1),
        size=np.tile(np.array([4.5, 2.0, 1.5]), (n, T, 1)),
        valid=valid,
    )
    lights = (
        TrafficLight("l2", np.array([2.0, -6.0, 0.0]), np.array(["LANE_STATE_STOP"] * T)),
        TrafficLight("l3", np.array([-2.0, 6.0, 0.0]), np.array(["LANE_STATE_GO"] * T)),
    )
    return Scenario(
        scenario_id=scenario_id,
        dataset="test",
        timestamps=t,
        current_time_index=CURRENT,
        tracks=tracks,
        map=junction_map(),
        traffic_lights=lights,
        tracks_to_predict=np.arange(min(n, 2), dtype=np.int64),
    )
