"""Hand-made scenarios for the feature tests: straight-line agents on simple maps."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from longcomp_bench.features import ego_schema, social_schema
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.io.scenario import (
    Lane,
    MapFeatures,
    Polygon,
    Scenario,
    StopSign,
    Tracks,
    TrafficLight,
)

NUM_STEPS = 91
CURRENT = 10
DT = 0.1


@dataclass
class Agent:
    """An agent moving at constant velocity; ``position`` is its place at the current step."""

    track_id: str
    position: tuple[float, float]
    velocity: tuple[float, float]
    object_type: str = "VEHICLE"
    heading: float | None = None  # default: direction of motion (0 when standing)
    valid: np.ndarray | None = None  # (NUM_STEPS,) default: all valid
    size: tuple[float, float, float] = (4.5, 2.0, 1.6)

    def states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = (np.arange(NUM_STEPS) - CURRENT) * DT
        pos = np.zeros((NUM_STEPS, 3))
        pos[:, 0] = self.position[0] + self.velocity[0] * t
        pos[:, 1] = self.position[1] + self.velocity[1] * t
        if self.heading is not None:
            heading = self.heading
        elif np.hypot(*self.velocity) > 0:
            heading = float(np.arctan2(self.velocity[1], self.velocity[0]))
        else:
            heading = 0.0
        return (
            pos,
            np.full(NUM_STEPS, heading),
            np.tile(np.array(self.velocity, dtype=np.float64), (NUM_STEPS, 1)),
        )


@dataclass
class MapSpec:
    lanes: Sequence[Lane] = ()
    stop_signs: Sequence[StopSign] = ()
    crosswalks: Sequence[Polygon] = ()
    speed_bumps: Sequence[Polygon] = ()
    lights: Sequence[TrafficLight] = ()
    extra: dict = field(default_factory=dict)


def straight_lane(
    lane_id: str,
    start: tuple[float, float],
    end: tuple[float, float],
    spacing: float = 0.5,
    lane_type: str = "LANE_SURFACE_STREET",
    speed_limit_mph: float = float("nan"),
    entry: Sequence[str] = (),
    exit: Sequence[str] = (),
) -> Lane:
    length = float(np.hypot(end[0] - start[0], end[1] - start[1]))
    n = max(2, int(round(length / spacing)) + 1)
    f = np.linspace(0.0, 1.0, n)
    pts = np.zeros((n, 3))
    pts[:, 0] = start[0] + f * (end[0] - start[0])
    pts[:, 1] = start[1] + f * (end[1] - start[1])
    return Lane(
        id=lane_id,
        lane_type=lane_type,
        polyline=pts,
        speed_limit_mph=speed_limit_mph,
        entry_lanes=tuple(entry),
        exit_lanes=tuple(exit),
    )


def square(poly_id: str, kind: str, centre: tuple[float, float], half: float) -> Polygon:
    cx, cy = centre
    pts = np.array(
        [
            [cx - half, cy - half, 0],
            [cx + half, cy - half, 0],
            [cx + half, cy + half, 0],
            [cx - half, cy + half, 0],
        ],
        dtype=np.float64,
    )
    return Polygon(id=poly_id, kind=kind, polygon=pts)


def make_scenario(
    agents: Sequence[Agent],
    map_spec: MapSpec | None = None,
    scenario_id: str = "hand",
    tracks_to_predict: Sequence[int] = (0,),
) -> Scenario:
    map_spec = map_spec or MapSpec()
    pos, head, vel = zip(*(a.states() for a in agents))
    valid = np.stack([a.valid if a.valid is not None else np.ones(NUM_STEPS, dtype=bool) for a in agents])
    size = np.stack([np.tile(np.array(a.size), (NUM_STEPS, 1)) for a in agents])
    tracks = Tracks(
        ids=np.array([a.track_id for a in agents]),
        object_types=np.array([a.object_type for a in agents]),
        position=np.stack(pos),
        heading=np.stack(head),
        velocity=np.stack(vel),
        size=size.astype(np.float64),
        valid=valid,
    )
    map_features = MapFeatures(
        lanes=tuple(map_spec.lanes),
        stop_signs=tuple(map_spec.stop_signs),
        crosswalks=tuple(map_spec.crosswalks),
        speed_bumps=tuple(map_spec.speed_bumps),
    )
    return Scenario(
        scenario_id=scenario_id,
        dataset="hand",
        timestamps=np.arange(NUM_STEPS) * DT,
        current_time_index=CURRENT,
        tracks=tracks,
        map=map_features,
        traffic_lights=tuple(map_spec.lights),
        tracks_to_predict=np.array(tracks_to_predict, dtype=np.int64),
        tracks_to_predict_difficulty=np.zeros(len(tracks_to_predict), dtype=np.int64),
    )


def light(lane_id: str, state: str, stop: tuple[float, float]) -> TrafficLight:
    return TrafficLight(
        lane_id=lane_id, stop_point=np.array([stop[0], stop[1], 0.0]), states=np.array([state] * NUM_STEPS)
    )


def stop_sign(sign_id: str, at: tuple[float, float]) -> StopSign:
    return StopSign(id=sign_id, position=np.array([at[0], at[1], 0.0]))


TOLERANCE = 1e-4  # invariance tolerance of every feature column


def scramble_future(scenario: Scenario, seed: int, keep_validity: bool) -> Scenario:
    """Every future step of every agent (and of every signal) replaced by noise."""
    rng = np.random.default_rng(seed)
    tr = scenario.tracks
    future = slice(scenario.current_time_index + 1, None)
    position, heading, velocity = tr.position.copy(), tr.heading.copy(), tr.velocity.copy()
    size, valid = tr.size.copy(), tr.valid.copy()
    position[:, future] = rng.uniform(-1e3, 1e3, position[:, future].shape)
    heading[:, future] = rng.uniform(-np.pi, np.pi, heading[:, future].shape)
    velocity[:, future] = rng.normal(0, 30, velocity[:, future].shape)
    size[:, future] = rng.uniform(0.1, 20, size[:, future].shape)
    if not keep_validity:
        valid[:, future] = rng.random(valid[:, future].shape) > 0.5
    lights = []
    for tl in scenario.traffic_lights:
        states = tl.states.copy()
        states[future] = rng.choice(["LANE_STATE_GO", "LANE_STATE_STOP", ""], size=states[future].shape)
        lights.append(replace(tl, states=states))
    tracks = replace(tr, position=position, heading=heading, velocity=velocity, size=size, valid=valid)
    return replace(scenario, tracks=tracks, traffic_lights=tuple(lights))


def assert_invariant(a, b, absolute: frozenset[str] = frozenset()):
    for axis, schema, x, y in (
        ("ego", ego_schema(), a.ego, b.ego),
        ("social", social_schema(), a.social, b.social),
    ):
        diff = np.abs(x.astype(np.float64) - y.astype(np.float64))
        keep = np.array([c.name not in absolute for c in schema.columns])
        worst = diff[:, keep].max(axis=0) if len(x) else np.zeros(keep.sum())
        bad = np.flatnonzero(worst > TOLERANCE)
        names = np.array(schema.names)[keep]
        assert bad.size == 0, (
            f"{axis} columns not invariant: {[(names[i], float(worst[i])) for i in bad[:5]]}"
        )


def check_table(table: FeatureTable) -> None:
    """Structural invariants of any feature table."""
    for schema, data in ((table.ego_schema, table.ego), (table.social_schema, table.social)):
        assert data.dtype == np.float32 and np.isfinite(data).all()
        kinds = np.array([c.kind for c in schema.columns])
        assert np.isin(data[:, kinds != "continuous"], (0.0, 1.0)).all()
        for group in schema.groups:
            block = data[:, schema.group_slice(group)]
            assert schema.columns[schema.group_slice(group).stop - 1].feature == "valid"
            absent = block[:, -1] == 0
            assert (block[absent] == 0).all(), f"{group} is not zero-filled where absent"
            features = {
                c.feature
                for c in schema.columns[schema.group_slice(group)]
                if c.kind == "onehot" and not c.statistic == "=TRUE"
            }
            for feature in features:
                cols = [i for i, c in enumerate(schema.columns) if c.group == group and c.feature == feature]
                assert (data[:, cols].sum(axis=1) <= 1.0).all()
    keys = list(zip(table.scenario_id.tolist(), table.track_id.tolist()))
    assert len(set(keys)) == len(keys)
    assert set(table.object_type.tolist()) <= {"VEHICLE", "PEDESTRIAN", "CYCLIST"}
    defined = table.kalman >= 0
    assert ((table.kalman == -1) | defined).all()
    assert (defined[:, 1] <= defined[:, 0]).all() and (defined[:, 2] <= defined[:, 1]).all()
    assert set(table.difficulty_class.tolist()) <= {"easy", "medium", "hard", "none"}


def column(table, axis: str, name: str) -> np.ndarray:
    """Values of a named column of the ego or social vectors, (N,)."""
    schema = table.ego_schema if axis == "ego" else table.social_schema
    data = table.ego if axis == "ego" else table.social
    return data[:, schema.names.index(name)]


def transform_scenario(scenario: Scenario, angle: float, shift: tuple[float, float]) -> Scenario:
    """The same scenario rotated by ``angle`` (radians, about the origin) and then translated."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    offset = np.array(shift, dtype=np.float64)

    def points(p: np.ndarray) -> np.ndarray:
        p = np.array(p, dtype=np.float64, copy=True)
        p[..., :2] = p[..., :2] @ rot.T + offset
        return p

    tracks = scenario.tracks
    new_tracks = replace(
        tracks,
        position=points(tracks.position),
        heading=tracks.heading + angle,
        velocity=tracks.velocity @ rot.T,
    )
    m = scenario.map
    new_map = replace(
        m,
        lanes=tuple(replace(lane, polyline=points(lane.polyline)) for lane in m.lanes),
        road_lines=tuple(replace(p, polyline=points(p.polyline)) for p in m.road_lines),
        road_edges=tuple(replace(p, polyline=points(p.polyline)) for p in m.road_edges),
        stop_signs=tuple(replace(p, position=points(p.position)) for p in m.stop_signs),
        crosswalks=tuple(replace(p, polygon=points(p.polygon)) for p in m.crosswalks),
        speed_bumps=tuple(replace(p, polygon=points(p.polygon)) for p in m.speed_bumps),
        driveways=tuple(replace(p, polygon=points(p.polygon)) for p in m.driveways),
    )
    lights = tuple(replace(tl, stop_point=points(tl.stop_point)) for tl in scenario.traffic_lights)
    return replace(scenario, tracks=new_tracks, map=new_map, traffic_lights=lights)


def rich_scenario() -> Scenario:
    """A junction with a lane chain, devices, signals and agents of every geometry, some curving."""
    lanes = [
        straight_lane("W", (-120.0, 0.0), (-10.0, 0.0), speed_limit_mph=30.0, exit=("X",)),
        straight_lane("X", (-10.0, 0.0), (10.0, 0.0), speed_limit_mph=30.0, entry=("W",), exit=("E",)),
        straight_lane("E", (10.0, 0.0), (120.0, 0.0), speed_limit_mph=30.0, entry=("X",)),
        straight_lane("Wb", (120.0, 3.5), (-120.0, 3.5), lane_type="LANE_FREEWAY", speed_limit_mph=45.0),
        straight_lane("N", (-1.5, 120.0), (-1.5, -120.0), spacing=7.0),
        straight_lane("B", (-120.0, -3.0), (120.0, -3.0), lane_type="LANE_BIKE_LANE"),
    ]
    spec = MapSpec(
        lanes=lanes,
        stop_signs=[stop_sign("s1", (-12.0, -2.0)), stop_sign("s2", (14.0, 6.0))],
        crosswalks=[square("c1", "CROSSWALK", (-6.0, 0.0), 2.5), square("c2", "CROSSWALK", (6.0, 2.0), 2.0)],
        speed_bumps=[square("b1", "SPEED_BUMP", (-40.0, 0.0), 1.0)],
        lights=[light("W", "LANE_STATE_STOP", (-10.0, 0.0)), light("Wb", "LANE_STATE_GO", (10.0, 3.5))],
    )
    gap = np.ones(NUM_STEPS, dtype=bool)
    gap[2:5] = False
    late = np.zeros(NUM_STEPS, dtype=bool)
    late[7:] = True
    agents = [
        Agent("101", (-30.0, 0.3), (9.0, 0.1)),
        Agent("102", (-18.0, -0.2), (7.5, 0.0)),
        Agent("103", (-45.0, 0.5), (11.0, 0.0), valid=gap),
        Agent("104", (-5.0, 3.4), (-12.0, 0.0)),
        Agent("105", (-1.5, 25.0), (0.0, -8.0)),
        Agent("106", (-40.0, 6.0), (10.0, 0.2)),
        Agent("107", (-25.0, -3.0), (4.0, 0.0), object_type="CYCLIST"),
        Agent("108", (-8.0, -6.0), (0.2, 1.3), object_type="PEDESTRIAN"),
        Agent("109", (-33.0, 9.0), (-9.0, -0.5), valid=late),
        Agent("110", (-20.0, -20.0), (6.0, 6.0)),
        Agent("111", (-31.0, -8.0), (0.0, 0.0), object_type="OTHER"),
    ]
    scenario = make_scenario(agents, spec, scenario_id="rich", tracks_to_predict=(0, 1, 2, 3, 6, 7))
    # Bend two tracks so that curvature, yaw rate and Frenet offsets are not trivial.
    tracks = scenario.tracks
    t = (np.arange(NUM_STEPS) - CURRENT) * DT
    tracks.position[0, :, 1] += 0.4 * t**2
    tracks.heading[0] += np.arctan2(0.8 * t, 9.0)
    tracks.position[7, :, 0] += 0.3 * np.sin(t)
    return scenario
