"""Hand-built WOMD ``Scenario`` protos and a slow reference decoder for the WOMD tests.

``make_scenario_proto`` fills every decoded field, including the awkward cases of real files:
invalid states that carry only ``center_z`` and ``valid``, a lane without a speed limit, a lane
listed twice in one step of the signal states, a one-point lane.

``reference_decode`` reads the full message tree one Python attribute at a time; the fast
column-wise decoder must agree with it exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from longcomp_bench.io.scenario import (
    LANE_TYPES,
    OBJECT_TYPES,
    ROAD_EDGE_TYPES,
    ROAD_LINE_TYPES,
    SIGNAL_STATES,
)
from longcomp_bench.io.womd_proto import SCENARIO_CLASS


def _set_point(point: Any, xyz: tuple[float, float, float]) -> None:
    point.x, point.y, point.z = xyz


def make_scenario_proto(scenario_id: str, seed: int = 0, *, num_tracks: int = 4, steps: int = 11) -> Any:
    """A small but complete ``waymo.open_dataset.Scenario`` message (``num_tracks >= 3``)."""
    rng = np.random.default_rng(seed)
    msg = SCENARIO_CLASS()
    msg.scenario_id = scenario_id
    msg.timestamps_seconds.extend((np.arange(steps) * 0.1 + rng.uniform(0, 1e-3, steps)).tolist())
    msg.current_time_index = steps // 2
    msg.sdc_track_index = 0
    for i in range(num_tracks):
        track = msg.tracks.add()
        track.id = 100 + i
        track.object_type = 1 + i % 4
        for t in range(steps):
            state = track.states.add()
            state.center_z = float(rng.uniform(-0.05, 0.0))
            valid = (t + i) % 5 != 4
            state.valid = valid
            if valid:
                x, y = rng.uniform(-8000.0, 8000.0, 2)
                state.center_x, state.center_y = float(x), float(y)
                state.center_z = float(rng.uniform(-200, 200))
                # float fields are float32 on the wire: draw float32 values so they round-trip.
                size = rng.uniform(0.5, 6.0, 3).astype(np.float32)
                state.length, state.width, state.height = (float(v) for v in size)
                state.heading = float(np.float32(rng.uniform(-np.pi, np.pi)))
                vx, vy = rng.uniform(-20, 20, 2).astype(np.float32)
                state.velocity_x, state.velocity_y = float(vx), float(vy)
    for index, difficulty in ((1, 1), (min(2, num_tracks - 1), 2)):
        required = msg.tracks_to_predict.add()
        required.track_index = index
        required.difficulty = difficulty
    msg.objects_of_interest.extend([100, 101])

    def polyline(count: int) -> list[tuple[float, float, float]]:
        return [tuple(float(v) for v in rng.uniform(-100, 100, 3)) for _ in range(count)]

    lane = msg.map_features.add()
    lane.id = 1
    lane.lane.speed_limit_mph = 25.0
    lane.lane.type = 2
    for xyz in polyline(6):
        _set_point(lane.lane.polyline.add(), xyz)
    lane.lane.exit_lanes.extend([2, 11])
    neighbor = lane.lane.left_neighbors.add()
    neighbor.feature_id = 2
    neighbor.self_start_index, neighbor.self_end_index = 0, 5
    neighbor.neighbor_start_index, neighbor.neighbor_end_index = 1, 3
    for start, end, kind in ((0, 2, 1), (2, 5, 6)):
        seg = neighbor.boundaries.add()
        seg.lane_start_index, seg.lane_end_index = start, end
        seg.boundary_feature_id = 3
        seg.boundary_type = kind
    seg = lane.lane.right_boundaries.add()
    seg.lane_start_index, seg.lane_end_index, seg.boundary_feature_id = 0, 5, 4

    lane2 = msg.map_features.add()
    lane2.id = 2
    lane2.lane.type = 3  # no speed limit on the wire
    lane2.lane.interpolating = True
    for xyz in polyline(4):
        _set_point(lane2.lane.polyline.add(), xyz)
    lane2.lane.entry_lanes.append(1)
    right = lane2.lane.right_neighbors.add()
    right.feature_id = 1
    right.self_end_index = 3
    right.neighbor_end_index = 5

    lane3 = msg.map_features.add()
    lane3.id = 11
    lane3.lane.type = 1
    lane3.lane.speed_limit_mph = 65.0
    _set_point(lane3.lane.polyline.add(), polyline(1)[0])  # a one-point lane, as seen in real files

    line = msg.map_features.add()
    line.id = 3
    line.road_line.type = 2
    for xyz in polyline(5):
        _set_point(line.road_line.polyline.add(), xyz)
    edge = msg.map_features.add()
    edge.id = 4
    edge.road_edge.type = 1
    for xyz in polyline(7):
        _set_point(edge.road_edge.polyline.add(), xyz)
    sign = msg.map_features.add()
    sign.id = 5
    sign.stop_sign.lane.extend([1, 2])
    _set_point(sign.stop_sign.position, (1.5, -2.5, 0.25))
    for fid, kind in ((6, "crosswalk"), (7, "speed_bump"), (8, "driveway")):
        feature = msg.map_features.add()
        feature.id = fid
        for xyz in polyline(4):
            _set_point(getattr(feature, kind).polygon.add(), xyz)

    for t in range(steps):
        step = msg.dynamic_map_states.add()
        if t == 0:
            first = step.lane_states.add()  # superseded by the second entry of lane 1 below
            first.lane = 1
            first.state = 6
            _set_point(first.stop_point, (9.0, 9.0, 9.0))
        entry = step.lane_states.add()
        entry.lane = 1
        entry.state = [1, 4, 5, 6][t % 4]
        _set_point(entry.stop_point, (10.0 + t, 20.0, 0.5))
        if t % 2 == 0:
            other = step.lane_states.add()
            other.lane = 2
            other.state = 3
            _set_point(other.stop_point, (30.0, 40.0 + t, 1.0))
    return msg


def reference_decode(msg: Any) -> dict[str, Any]:
    """Expected decoded values, read field by field from the full message tree."""
    steps = len(msg.timestamps_seconds)
    tracks = list(msg.tracks)
    out: dict[str, Any] = {
        "scenario_id": msg.scenario_id,
        "timestamps": np.array(list(msg.timestamps_seconds)),
        "ids": [str(t.id) for t in tracks],
        "types": [OBJECT_TYPES[t.object_type] for t in tracks],
        "position": np.array(
            [[[s.center_x, s.center_y, s.center_z] for s in t.states] for t in tracks]
        ).reshape(len(tracks), steps, 3),
        "size": np.array([[[s.length, s.width, s.height] for s in t.states] for t in tracks]).reshape(
            len(tracks), steps, 3
        ),
        "heading": np.array([[s.heading for s in t.states] for t in tracks]).reshape(len(tracks), steps),
        "velocity": np.array([[[s.velocity_x, s.velocity_y] for s in t.states] for t in tracks]).reshape(
            len(tracks), steps, 2
        ),
        "valid": np.array([[s.valid for s in t.states] for t in tracks], dtype=bool).reshape(
            len(tracks), steps
        ),
        "sdc": msg.sdc_track_index if msg.HasField("sdc_track_index") else -1,
        "ttp": [p.track_index for p in msg.tracks_to_predict],
        "difficulty": [p.difficulty for p in msg.tracks_to_predict],
        "ooi": [str(i) for i in msg.objects_of_interest],
    }

    def boundary(b: Any) -> tuple:
        return (
            b.lane_start_index,
            b.lane_end_index,
            ROAD_LINE_TYPES[b.boundary_type],
            str(b.boundary_feature_id),
        )

    def neighbor(n: Any) -> tuple:
        return (
            str(n.feature_id),
            n.self_start_index,
            n.self_end_index,
            n.neighbor_start_index,
            n.neighbor_end_index,
            tuple(boundary(b) for b in n.boundaries),
        )

    def points(pts: Any) -> np.ndarray:
        return np.array([[p.x, p.y, p.z] for p in pts], dtype=np.float64).reshape(-1, 3)

    lanes, lines, edges, signs, polygons = [], [], [], [], []
    for f in msg.map_features:
        kind = f.WhichOneof("feature_data")
        if kind == "lane":
            la = f.lane
            lanes.append(
                {
                    "id": str(f.id),
                    "type": LANE_TYPES[la.type],
                    "polyline": points(la.polyline),
                    "speed": la.speed_limit_mph if la.HasField("speed_limit_mph") else None,
                    "entry": tuple(str(i) for i in la.entry_lanes),
                    "exit": tuple(str(i) for i in la.exit_lanes),
                    "left_neighbors": tuple(neighbor(n) for n in la.left_neighbors),
                    "right_neighbors": tuple(neighbor(n) for n in la.right_neighbors),
                    "left_boundaries": tuple(boundary(b) for b in la.left_boundaries),
                    "right_boundaries": tuple(boundary(b) for b in la.right_boundaries),
                    "interpolating": la.interpolating,
                }
            )
        elif kind == "road_line":
            lines.append((str(f.id), ROAD_LINE_TYPES[f.road_line.type], points(f.road_line.polyline)))
        elif kind == "road_edge":
            edges.append((str(f.id), ROAD_EDGE_TYPES[f.road_edge.type], points(f.road_edge.polyline)))
        elif kind == "stop_sign":
            p = f.stop_sign.position
            signs.append((str(f.id), np.array([p.x, p.y, p.z]), tuple(str(i) for i in f.stop_sign.lane)))
        elif kind in ("crosswalk", "speed_bump", "driveway"):
            polygons.append((str(f.id), kind.upper(), points(getattr(f, kind).polygon)))
    out.update(lanes=lanes, lines=lines, edges=edges, signs=signs, polygons=polygons)

    lights: dict[str, dict[str, Any]] = {}
    for t, step in enumerate(msg.dynamic_map_states):
        for entry in step.lane_states:
            light = lights.setdefault(str(entry.lane), {"states": [""] * steps, "stop": None})
            light["states"][t] = SIGNAL_STATES[entry.state]
            p = entry.stop_point
            light["stop"] = np.array([p.x, p.y, p.z])
    out["lights"] = lights
    return out
