"""Ego features ``v_e``: kinematics, lane, speed limit, signal state and traffic-control devices.

Everything is computed from the history window only, for all focal agents at once, in each focal
agent's final frame (origin at its current position, +x along its current heading).
"""

from __future__ import annotations

import numpy as np

from longcomp_bench.features.config import DEVICE_TYPES, FeatureConfig
from longcomp_bench.features.geometry import (
    direction,
    finite_difference,
    norm2,
    point_to_polygons,
    polygon_distance,
    rotate,
    second_difference,
    to_frame,
    wrap_angle,
)
from longcomp_bench.features.history import AgentHistory
from longcomp_bench.features.mapindex import MapIndex, PolygonSet
from longcomp_bench.features.vectors import (
    DEVICE_AHEAD,
    DEVICE_CLOSEST,
    KINEMATICS,
    LANE,
    SPEED_LIMIT,
    TRAFFIC_LIGHT_STATE,
    GroupSpec,
    assemble_groups,
)
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray, Int64Array


def ego_vectors(
    history: AgentHistory, focal: Int64Array, map_index: MapIndex, config: FeatureConfig
) -> Float64Array:
    """The ego vectors of the focal agents.

    Args:
        history: history window of every agent of the scenario.
        focal: (N,) rows of the focal agents.
        map_index: the scenario's map index.
        config: characterization constants.

    Returns:
        (N, D_e) float64 vectors in ``ego_schema()`` column order.
    """
    dt = config.step_seconds
    pos = history.position[focal]
    head = history.heading[focal]
    valid = history.valid[focal]
    vel = history.velocity[focal]
    vel_valid = history.velocity_valid[focal]
    speed = history.speed[focal]
    n = focal.shape[0]
    current_ok = valid[:, -1] if n else np.zeros(0, dtype=bool)
    origin = pos[:, -1]
    h0 = head[:, -1]
    kin_valid = current_ok & (valid.sum(axis=1) >= 2)

    # Kinematics, in the final frame.
    local = to_frame(pos, origin[:, None], h0[:, None])
    local_vel = rotate(vel, -h0[:, None])
    acc, acc_valid = second_difference(local, valid, dt)
    speed_rate, speed_rate_valid = finite_difference(speed, vel_valid, dt)
    rel_heading = wrap_angle(head - h0[:, None])
    yaw_rate, yaw_valid = finite_difference(head, valid, dt, angular=True)
    moving = speed >= config.curvature_min_speed
    curvature = np.where(moving, yaw_rate / np.where(moving, speed, 1.0), 0.0)
    steps = norm2(np.diff(pos, axis=1))
    path_length = np.where(valid[:, 1:] & valid[:, :-1], steps, 0.0).sum(axis=1)
    kinematics = {
        "x": (local[..., 0], valid),
        "y": (local[..., 1], valid),
        "vx": (local_vel[..., 0], vel_valid),
        "vy": (local_vel[..., 1], vel_valid),
        "ax": (acc[..., 0], acc_valid),
        "ay": (acc[..., 1], acc_valid),
        "speed": (speed, vel_valid),
        "speed_rate": (speed_rate, speed_rate_valid),
        "heading": (rel_heading, valid),
        "yaw_rate": (yaw_rate, yaw_valid),
        "curvature": (curvature, yaw_valid & vel_valid),
        "current_speed": speed[:, -1] if n else np.zeros(0),
        "path_length": path_length,
        "observed_duration": np.maximum(valid.sum(axis=1) - 1, 0) * dt,
        "length": history.size[focal, 0],
        "width": history.size[focal, 1],
    }
    # Every group is assembled at the end, in one call (their series are summarised together).
    pending: list[tuple[GroupSpec, dict, BoolArray]] = [(KINEMATICS, kinematics, kin_valid)]

    # Lane assignment at the final pose, Frenet coordinates of the history along the lane graph.
    assignment = map_index.assign_lanes(origin, h0)
    lane_valid = current_ok & (assignment.lane >= 0)
    lane = np.where(lane_valid, assignment.lane, 0)
    s_rel = np.zeros(pos.shape[:2])
    d_lat = np.zeros(pos.shape[:2])
    frenet_valid = np.zeros(pos.shape[:2], dtype=bool)
    rows = np.flatnonzero(lane_valid)
    if rows.size:
        s_rel[rows], d_lat[rows], frenet_valid[rows] = map_index.frenet(
            lane[rows],
            assignment.s[rows],
            pos[rows],
            valid[rows],
            np.minimum(path_length[rows] + config.frenet_margin, config.frenet_max_reach),
        )
    has_lanes = map_index.num_lanes > 0
    lane_data = {
        "lane_type": map_index.lane_category[lane] if has_lanes else np.full(n, -1),
        "interpolating": map_index.interpolating[lane] if has_lanes else np.zeros(n, dtype=bool),
        "s": (s_rel, frenet_valid),
        "d": (d_lat, frenet_valid),
        "heading_error": assignment.heading_error,
        "lateral_offset": assignment.d,
        "distance_to_lane_end": (map_index.lane_length[lane] - assignment.s) if has_lanes else np.zeros(n),
        "num_left_neighbors": map_index.num_left[lane] if has_lanes else np.zeros(n),
        "num_right_neighbors": map_index.num_right[lane] if has_lanes else np.zeros(n),
    }
    pending.append((LANE, lane_data, lane_valid))

    limit = map_index.speed_limit[lane] if has_lanes else np.full(n, np.nan)
    limit_valid = lane_valid & kin_valid & np.isfinite(limit)
    limit = np.where(limit_valid, limit, 0.0)
    compliance = speed - limit[:, None]
    pending.append(
        (
            SPEED_LIMIT,
            {
                "limit": limit,
                "compliance": (compliance, vel_valid),
                "current_compliance": compliance[:, -1] if n else np.zeros(0),
            },
            limit_valid,
        )
    )

    state = map_index.lane_light_state[lane] if has_lanes else np.full(n, -1)
    state_valid = lane_valid & (state >= 0)
    pending.append((TRAFFIC_LIGHT_STATE, {"state": state}, state_valid))

    # Device groups of one layout are stacked as (N, G) and assembled at once; the two signal
    # groups carry the signal's state as well.
    found = {
        device: _device_features(device, map_index, pos, valid, origin, h0, current_ok)
        for device in DEVICE_TYPES
    }
    groups = [(g, found[d][0]) for g, d in zip(DEVICE_CLOSEST, DEVICE_TYPES)] + [
        (g, found[d][1]) for g, d in zip(DEVICE_AHEAD, DEVICE_TYPES)
    ]
    layouts = list(dict.fromkeys(g.features for g, _ in groups))
    layout_members = []
    for layout in layouts:
        members = [(g, item) for g, item in groups if g.features == layout]
        stacked: dict[str, object] = {}
        for spec in layout:
            if spec.kind == "series":
                stacked[spec.name] = (
                    np.stack([d[spec.name][0] for _, (d, _) in members], axis=1),
                    np.stack([d[spec.name][1] for _, (d, _) in members], axis=1),
                )
            else:
                stacked[spec.name] = np.stack([d[spec.name] for _, (d, _) in members], axis=1)
        present = np.stack([v for _, (_, v) in members], axis=1)
        pending.append((members[0][0], stacked, present))
        layout_members.append(members)
    done = assemble_groups(pending, dt)
    blocks = done[: len(done) - len(layouts)]
    assembled: dict[str, Float64Array] = {}
    for block, members in zip(done[len(done) - len(layouts) :], layout_members):
        for j, (g, _) in enumerate(members):
            assembled[g.name] = block[:, j]
    blocks.extend(assembled[g.name] for g, _ in groups)
    return np.concatenate(blocks, axis=1)


def _device_features(
    device: str,
    map_index: MapIndex,
    pos: FloatArray,
    valid: BoolArray,
    origin: FloatArray,
    h0: FloatArray,
    current_ok: BoolArray,
) -> tuple[tuple[dict, BoolArray], tuple[dict, BoolArray]]:
    """Closest and closest-ahead instance of one device type, for every focal agent.

    Args:
        device: one of ``DEVICE_TYPES``.
        map_index: the scenario's map index.
        pos: (N, T, 2) history positions, m.
        valid: (N, T) validity of each history step.
        origin: (N, 2) final positions, m.
        h0: (N,) final headings, rad.
        current_ok: (N,) whether the final pose exists.

    Returns:
        ``(data, valid)`` of the closest instance and of the closest instance ahead.
    """
    n, num_steps = valid.shape
    polygons: PolygonSet | None = None
    if device == "stop_sign":
        points = map_index.stop_signs
    elif device == "traffic_light":
        points = map_index.light_points
    else:
        polygons = map_index.crosswalks if device == "crosswalk" else map_index.speed_bumps
        points = polygons.centroid
    count = points.shape[0]
    if count == 0 or n == 0:
        empty = _empty_device(n, num_steps)
        return empty, empty
    dist: FloatArray
    nearest: FloatArray
    if polygons is None:
        nearest = np.broadcast_to(points[None], (n, count, 2))
        dist = norm2(nearest - origin[:, None])
    else:
        dist, nearest = point_to_polygons(origin, polygons.vertices, polygons.vertex_valid)
    centre_x = to_frame(points[None], origin[:, None], h0[:, None])[..., 0]
    ranked = np.where(np.isfinite(dist), dist, np.inf)
    rows = np.arange(n)
    # The closest instance and the closest ahead, side by side on a leading axis of 2: one pass
    # of array operations for both (every value is computed exactly as it would be alone).
    score = np.where(np.stack([np.ones((n, count), dtype=bool), centre_x > 0]), ranked[None], np.inf)
    choice = score.argmin(axis=2)  # (2, N)
    present = current_ok[None] & np.isfinite(np.take_along_axis(score, choice[..., None], axis=2)[..., 0])
    local = to_frame(nearest[rows, choice], origin, h0)  # (2, N, 2)
    # The history series follows the instance chosen at the current step.
    if polygons is None:
        history_dist = norm2(pos[None] - points[choice][:, :, None])
    else:
        history_dist, _ = polygon_distance(
            pos[None],
            polygons.vertices[choice][:, :, None],
            polygons.vertex_valid[choice][:, :, None],
            closest=False,
        )
    history_dist = np.where(valid[None], history_dist, 0.0)
    bearing = direction(local)
    results = []
    for k in range(2):
        data = {
            "distance": dist[rows, choice[k]],
            **{name: value[k] for name, value in bearing.items()},
            **({"state": map_index.light_state[choice[k]]} if device == "traffic_light" else {}),
            "x": local[k, :, 0],
            "y": local[k, :, 1],
            "distance_history": (history_dist[k], valid),
        }
        results.append((data, present[k]))
    return results[0], results[1]


def _empty_device(n: int, num_steps: int) -> tuple[dict, BoolArray]:
    zeros = np.zeros(n)
    return (
        {
            "distance": zeros,
            "bearing_cos": zeros,
            "bearing_sin": zeros,
            "x": zeros,
            "y": zeros,
            "state": np.full(n, -1),
            "distance_history": (np.zeros((n, num_steps)), np.zeros((n, num_steps), dtype=bool)),
        },
        np.zeros(n, dtype=bool),
    )
