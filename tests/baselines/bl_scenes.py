"""Hand-built scenarios for the baseline tests: a small road map and agents with known kinematics."""

from __future__ import annotations

import numpy as np

from longcomp_bench.io.scenario import Lane, MapFeatures, Polygon, Polyline, Scenario, StopSign, Tracks

STEPS = 91
DT = 0.1


def straight_map(length: float = 200.0, offset: tuple[float, float] = (0.0, 0.0)) -> MapFeatures:
    """Two eastbound lanes, a northbound lane, road edges, a crosswalk and a stop sign."""
    ox, oy = offset
    xs = np.linspace(-length / 2, length / 2, 41)
    lanes = tuple(
        Lane(
            id=f"lane{i}",
            lane_type="LANE_SURFACE_STREET",
            polyline=np.stack([xs + ox, np.full_like(xs, y + oy), np.zeros_like(xs)], 1),
        )
        for i, y in enumerate((0.0, 3.5))
    ) + (
        Lane(
            id="lane_n",
            lane_type="LANE_FREEWAY",
            polyline=np.stack([np.full_like(xs, 40.0 + ox), xs + oy, np.zeros_like(xs)], 1),
        ),
    )
    edges = tuple(
        Polyline(
            id=f"edge{i}",
            kind="ROAD_EDGE_BOUNDARY",
            polyline=np.stack([xs + ox, np.full_like(xs, y + oy), np.zeros_like(xs)], 1),
        )
        for i, y in enumerate((-1.75, 5.25))
    )
    line = Polyline(
        id="line0",
        kind="ROAD_LINE_BROKEN_SINGLE_WHITE",
        polyline=np.stack([xs + ox, np.full_like(xs, 1.75 + oy), np.zeros_like(xs)], 1),
    )
    crosswalk = Polygon(
        id="cw",
        kind="CROSSWALK",
        polygon=np.array([[20, -2, 0], [24, -2, 0], [24, 6, 0], [20, 6, 0]], float) + [ox, oy, 0],
    )
    sign = StopSign(id="stop", position=np.array([30.0 + ox, -2.0 + oy, 0.0]))
    return MapFeatures(
        lanes=lanes, road_lines=(line,), road_edges=edges, stop_signs=(sign,), crosswalks=(crosswalk,)
    )


def unicycle(
    start: np.ndarray, heading0: float, speed0: float, accel: float, yaw_rate: float, steps: int = STEPS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact-step unicycle: positions (T, 2), headings (T,), velocities (T, 2)."""
    speed = np.maximum(speed0 + accel * DT * np.arange(steps), 0.0)
    heading = heading0 + yaw_rate * DT * np.arange(steps)
    velocity = np.stack([speed * np.cos(heading), speed * np.sin(heading)], 1)
    position = start + np.concatenate([[[0.0, 0.0]], np.cumsum(velocity[:-1] * DT, axis=0)])
    return position, heading, velocity


def make_scenario(
    seed: int = 0,
    n_agents: int = 12,
    *,
    scenario_id: str | None = None,
    offset: tuple[float, float] = (1000.0, -500.0),
    constant_velocity: bool = False,
) -> Scenario:
    """A 91-step scenario with ``n_agents`` tracks; the first four are the tracks to predict.

    Agents drive along the lanes with random speed, acceleration and yaw rate (all zero
    acceleration and yaw rate with ``constant_velocity``); a few steps are missing at random.
    """
    rng = np.random.default_rng(seed)
    types = np.array(["VEHICLE", "PEDESTRIAN", "CYCLIST", "VEHICLE"] * ((n_agents + 3) // 4))[:n_agents]
    position = np.zeros((n_agents, STEPS, 3))
    heading = np.zeros((n_agents, STEPS))
    velocity = np.zeros((n_agents, STEPS, 2))
    size = np.zeros((n_agents, STEPS, 3))
    valid = np.ones((n_agents, STEPS), dtype=bool)
    for a in range(n_agents):
        start = np.array([rng.uniform(-60, 20), rng.choice([0.0, 3.5]) + rng.normal(0, 0.3)]) + offset
        speed = {
            "VEHICLE": rng.uniform(4, 14),
            "PEDESTRIAN": rng.uniform(0.5, 2),
            "CYCLIST": rng.uniform(3, 6),
        }[types[a]]
        accel = 0.0 if constant_velocity else rng.uniform(-0.8, 0.8)
        yaw = 0.0 if constant_velocity else rng.choice([0.0, 0.0, 0.12, -0.12])
        h0 = rng.normal(0, 0.05)
        p, h, v = unicycle(start, h0, speed, accel, yaw)
        position[a, :, :2] = p
        heading[a] = h
        velocity[a] = v
        size[a] = {"VEHICLE": (4.5, 2.0, 1.6), "PEDESTRIAN": (0.6, 0.6, 1.8), "CYCLIST": (1.8, 0.7, 1.7)}[
            types[a]
        ]
        if a >= 4:  # neighbours may miss steps; focal agents stay valid at the current step
            valid[a, rng.integers(0, STEPS, size=5)] = False
    valid[0, :3] = False  # the first focal track appears late
    position[~valid] = 0.0
    velocity[~valid] = 0.0
    tracks = Tracks(
        ids=np.array([str(100 + a) for a in range(n_agents)]),
        object_types=types,
        position=position,
        heading=heading,
        velocity=velocity,
        size=size,
        valid=valid,
    )
    return Scenario(
        scenario_id=scenario_id or f"scn{seed:04d}",
        dataset="test",
        timestamps=np.arange(STEPS) * DT,
        current_time_index=10,
        tracks=tracks,
        map=straight_map(offset=offset),
        tracks_to_predict=np.arange(min(4, n_agents), dtype=np.int64),
        tracks_to_predict_difficulty=np.zeros(min(4, n_agents), dtype=np.int64),
        sdc_index=0,
    )


def focal_keys(scenarios: list[Scenario]) -> tuple[np.ndarray, np.ndarray]:
    """(scenario_id, track_id) of every scenario's tracks to predict."""
    sids, tids = [], []
    for s in scenarios:
        ids = s.tracks.int_ids()[s.tracks_to_predict]
        sids += [s.scenario_id] * len(ids)
        tids += ids.tolist()
    return np.array(sids), np.array(tids, dtype=np.int64)
