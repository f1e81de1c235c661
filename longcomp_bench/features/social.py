"""Social features ``v_s``: density around the focal agent and its closest partner of each geometry type.

For every focal agent ``i`` and every other agent ``k`` that is valid at the current step,
non-stationary and within the social radius, the geometry of the pair at the current step in
``i``'s final frame is one of ``GEOMETRY_TYPES``; the closest ``k`` of each type is kept and
described by its relative kinematics over the history, its conflict point and its type. All of it
is vectorized over focal agents, candidate partners and history steps.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from longcomp_bench.features.config import AGENT_CATEGORIES, GEOMETRY_TYPES, FeatureConfig
from longcomp_bench.features.geometry import direction, dot2, norm2, rotate, to_frame, wrap_angle
from longcomp_bench.features.history import AgentHistory
from longcomp_bench.features.vectors import GEOMETRY_GROUPS, GLOBAL, assemble_group
from longcomp_bench.typing import Float64Array, FloatArray, Int64Array

HECTARE: Final = 1e4  # m^2
CONFLICT_TIE: Final = 1e-6  # m: separations this close to the minimum are ties (earliest time wins)
_TYPE_INDEX: Final = {name: i for i, name in enumerate(GEOMETRY_TYPES)}


def geometry_types(
    rel_x: FloatArray, rel_y: FloatArray, rel_heading: FloatArray, config: FeatureConfig
) -> Int64Array:
    """Geometry type of agent pairs from the other agent's pose in the focal agent's frame.

    Args:
        rel_x: longitudinal offset of the other agent, m (any shape).
        rel_y: lateral offset of the other agent, m (same shape).
        rel_heading: other heading minus focal heading, radians (same shape).
        config: thresholds (heading tolerance, collinear lateral half-width).

    Returns:
        Index into ``GEOMETRY_TYPES`` of every pair (same shape).
    """
    tol = np.deg2rad(config.geometry_heading_deg)
    dh = np.abs(wrap_angle(rel_heading))
    same = dh < tol
    opposite = (np.pi - dh) < tol
    lateral_ok = np.abs(rel_y) < config.geometry_lateral
    left = rel_y > 0
    t = _TYPE_INDEX
    return np.select(
        [
            same & lateral_ok & (rel_x >= 0),
            same & lateral_ok,
            opposite & lateral_ok,
            same & left,
            same,
            opposite & left,
            opposite,
            left,
        ],
        [
            t["leading"],
            t["trailing"],
            t["head_on"],
            t["parallel_left"],
            t["parallel_right"],
            t["opposite_left"],
            t["opposite_right"],
            t["crossing_left"],
        ],
        default=t["crossing_right"],
    ).astype(np.int64)


def conflict_points(
    p_i: FloatArray, v_i: FloatArray, p_k: FloatArray, v_k: FloatArray, config: FeatureConfig
) -> dict[str, FloatArray]:
    """Closest approach of two constant-velocity extrapolations, on the configured time grid.

    The separation ``|r + dv t|`` is a convex function of ``t``; on the grid
    ``0, step, ..., horizon`` its minimum is at one of the two grid times around the continuous
    minimiser. Separations within ``CONFLICT_TIE`` of that minimum count as ties and the earliest
    such grid time is taken, so that (near-)parallel motion, whose separation barely changes, gets
    a well-defined time (and one that rounding noise from a rotation cannot move).

    Args:
        p_i: (..., 2) position of the focal agent, m.
        v_i: (..., 2) velocity of the focal agent, m/s.
        p_k: (..., 2) position of the other agent, m.
        v_k: (..., 2) velocity of the other agent, m/s.
        config: horizon, grid step and speed floor.

    Returns:
        ``separation`` (m), ``time`` (s), ``point`` (..., 2) the midpoint of the two positions at
        that time (m, same frame as the inputs), and ``delta_ttcp`` (s): the absolute difference of
        the times each agent needs to reach the point at its own speed (floored at ``ttcp_min_speed``).
    """
    step = config.conflict_step
    r = p_k - p_i
    dv = v_k - v_i
    a = dot2(dv, dv)
    b = 2.0 * dot2(r, dv)
    c = dot2(r, r)
    n_grid = int(round(config.conflict_horizon / step))
    t_star = np.where(a > 0, -b / np.where(a > 0, 2.0 * a, 1.0), 0.0)
    j0 = np.clip(np.floor(t_star / step), 0, n_grid)
    j1 = np.minimum(j0 + 1, n_grid)

    def sep2(j: Float64Array) -> Float64Array:
        t = j * step
        return np.maximum(c + b * t + a * t * t, 0.0)

    s0, s1 = sep2(j0), sep2(j1)
    j_min = np.where(s1 < s0, j1, j0)
    bound = (np.sqrt(np.minimum(s0, s1)) + CONFLICT_TIE) ** 2
    # Earliest t with sep^2(t) <= bound: the lower root of a t^2 + b t + (c - bound), in the
    # cancellation-free form 2 (c - bound) / (-b + sqrt(disc)).
    disc = np.maximum(b * b - 4.0 * a * (c - bound), 0.0)
    denom = -b + np.sqrt(disc)
    t_low = np.where((c > bound) & (denom > 0), 2.0 * (c - bound) / np.where(denom > 0, denom, 1.0), 0.0)
    j_early = np.clip(np.ceil(t_low / step - 1e-9), 0, j_min)
    j = np.where(sep2(j_early) <= bound, j_early, j_min)
    time = j * step
    separation = norm2(r + dv * time[..., None])
    point = 0.5 * ((p_i + v_i * time[..., None]) + (p_k + v_k * time[..., None]))
    floor = config.ttcp_min_speed
    t_i = norm2(point - p_i) / np.maximum(norm2(v_i), floor)
    t_k = norm2(point - p_k) / np.maximum(norm2(v_k), floor)
    return {"separation": separation, "time": time, "point": point, "delta_ttcp": np.abs(t_i - t_k)}


def social_vectors(history: AgentHistory, focal: Int64Array, config: FeatureConfig) -> Float64Array:
    """The social vectors of the focal agents.

    Args:
        history: history window of every agent of the scenario.
        focal: (N,) rows of the focal agents.
        config: characterization constants.

    Returns:
        (N, D_s) float64 vectors in ``social_schema()`` column order.
    """
    dt = config.step_seconds
    n = focal.shape[0]
    num_agents = history.valid.shape[0]
    cur = history.num_steps - 1
    pos_now = history.position[:, cur]
    head_now = history.heading[:, cur]
    valid_now = history.valid[:, cur]
    focal_ok = valid_now[focal]
    origin = pos_now[focal]
    h0 = head_now[focal]

    rel = to_frame(pos_now[None], origin[:, None], h0[:, None])
    dist = norm2(rel)
    others = valid_now[None, :] & (np.arange(num_agents)[None, :] != focal[:, None]) & focal_ok[:, None]
    near = others & (dist <= config.social_radius)
    category = history.category
    counts = np.stack(
        [(near & (category[None, :] == c)).sum(axis=1) for c in range(len(AGENT_CATEGORIES))], axis=1
    )
    mean_speed = np.where(history.velocity_valid, history.speed, 0.0).sum(axis=1) / np.maximum(
        history.velocity_valid.sum(axis=1), 1
    )
    moving = history.velocity_valid[:, cur] & (mean_speed > config.stationary_speed)
    candidate = near & moving[None, :]
    area_ha = np.pi * config.social_radius**2 / HECTARE
    blocks = [
        assemble_group(
            GLOBAL,
            {
                "count_vehicle": counts[:, 0],
                "count_pedestrian": counts[:, 1],
                "count_cyclist": counts[:, 2],
                "count_other": counts[:, 3],
                "count_moving": candidate.sum(axis=1),
                "density": near.sum(axis=1) / area_ha,
                "scene_agents": others.sum(axis=1),
            },
            focal_ok,
            dt,
        )
    ]

    # Closest candidate of each geometry type; the focal agent needs a velocity for the conflict point.
    rel_heading = wrap_angle(head_now[None, :] - h0[:, None])
    types = geometry_types(rel[..., 0], rel[..., 1], rel_heading, config)
    candidate &= history.velocity_valid[focal, cur][:, None]
    scores = np.where(
        candidate[:, None, :] & (types[:, None, :] == np.arange(len(GEOMETRY_TYPES))[None, :, None]),
        dist[:, None, :],
        np.inf,
    )
    partner = scores.argmin(axis=2)
    present = np.isfinite(np.take_along_axis(scores, partner[..., None], axis=2)[..., 0])
    # Only the (focal agent, geometry type) pairs that have a partner are computed (about half of
    # them); an absent group is all zeros, as assemble_group would make it. Every feature of a
    # pair depends on that pair alone, so its values are the same as in a full (N, G) pass.
    pair_row, pair_type = np.nonzero(present)
    data = _pair_features(history, focal[pair_row], partner[pair_row, pair_type], config)
    pair_block = assemble_group(GEOMETRY_GROUPS[0], data, np.ones(pair_row.size, dtype=bool), dt)
    # The geometry groups share one layout, so the (N, G, D) block is G consecutive groups.
    block = np.zeros((n, len(GEOMETRY_TYPES), pair_block.shape[-1]))
    block[pair_row, pair_type] = pair_block
    blocks.append(block.reshape(n, -1))
    return np.concatenate(blocks, axis=1)


def _pair_features(
    history: AgentHistory, focal: Int64Array, partner: Int64Array, config: FeatureConfig
) -> dict[str, object]:
    """Features of (focal agent, partner) pairs, shaped (P,) or (P, T).

    Args:
        history: history window of every agent.
        focal: (P,) focal row of each pair.
        partner: (P,) partner row of each pair.
        config: characterization constants.
    """
    cur = history.num_steps - 1
    p_i = history.position[focal]
    v_i = history.velocity[focal]
    h_i = history.heading[focal]
    p_k = history.position[partner]
    v_k = history.velocity[partner]
    h_k = history.heading[partner]
    both = history.valid[focal] & history.valid[partner]
    both_vel = history.velocity_valid[focal] & history.velocity_valid[partner]
    h0 = h_i[..., cur : cur + 1]
    r = p_k - p_i
    dv = v_k - v_i
    r_final = rotate(r, -h0)
    dv_final = rotate(dv, -h0)
    r_local = rotate(r, -h_i)
    dv_local = rotate(dv, -h_i)
    dh = wrap_angle(h_k - h_i)
    distance = norm2(r)
    closing = np.where(distance > 0, -dot2(r, dv) / np.where(distance > 0, distance, 1.0), 0.0)
    conflict = conflict_points(p_i, v_i, p_k, v_k, config)
    point_now = to_frame(conflict["point"][..., cur, :], p_i[..., cur, :], h0[..., 0])
    mttcp = np.where(both_vel, conflict["delta_ttcp"], np.inf).min(axis=-1)
    return {
        "x": (r_final[..., 0], both),
        "y": (r_final[..., 1], both),
        "vx": (dv_final[..., 0], both_vel),
        "vy": (dv_final[..., 1], both_vel),
        "x_local": (r_local[..., 0], both),
        "y_local": (r_local[..., 1], both),
        "vx_local": (dv_local[..., 0], both_vel),
        "vy_local": (dv_local[..., 1], both_vel),
        "heading_cos": (np.cos(dh), both),
        "heading_sin": (np.sin(dh), both),
        "distance": (distance, both),
        "closing_speed": (closing, both_vel),
        "current_distance": distance[..., cur],
        "current_x": r_final[..., cur, 0],
        "current_y": r_final[..., cur, 1],
        "current_heading_cos": np.cos(dh[..., cur]),
        "current_heading_sin": np.sin(dh[..., cur]),
        "current_speed": history.speed[partner][..., cur],
        "current_closing_speed": closing[..., cur],
        "conflict_separation": conflict["separation"][..., cur],
        "conflict_time": conflict["time"][..., cur],
        "conflict_x": point_now[..., 0],
        "conflict_y": point_now[..., 1],
        **direction(point_now, "conflict_bearing"),
        "delta_ttcp": conflict["delta_ttcp"][..., cur],
        "mttcp": np.where(np.isfinite(mttcp), mttcp, 0.0),
        "other_type": history.category[partner],
    }
