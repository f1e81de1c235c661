"""Routes: lane sequences through the map, flattened into arrays the simulator indexes.

A route is the polyline an agent drives (or walks) along, parametrised by arc length ``s``.
All routes of a scenario are concatenated; per point we keep the lane it belongs to, the road
sample it sits on (for lane changes), the speed limit and a curvature- and bump-limited speed
profile. Per route we keep the lane sequence with its start/end ``s`` (for car following
across lane boundaries) and up to ``MAX_CONTROLS`` junction crossings with their control kind.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.io.scenario import MPH_TO_MPS
from longcomp_bench.synth.geometry import wrap_angle
from longcomp_bench.synth.maps import CTRL_PED_GAP, CTRL_PED_SIGNAL, PedPath, SynthMap
from longcomp_bench.typing import Float64Array, Int64Array

MAX_CONTROLS: Final = 2  # junctions crossed by one route at most (corridor layout)
EXTENSION_M: Final = 250.0  # straight run appended past a route's end, so agents leave the map
REFERENCE_LATERAL_ACCEL: Final = 2.5  # m/s^2, lateral acceleration of the stored speed profile
PROFILE_DECEL: Final = 1.5  # m/s^2, deceleration used to look ahead at curves and bumps
_MIN_CURVATURE: Final = 1e-4  # 1/m, curvature treated as straight
_OFF_LANE_LIMIT: Final = 15.0  # m/s, speed limit on route parts outside the lane graph
ROUTE_KEY_M: Final = 1.0e5  # m, separates routes in a flat search key (routes are shorter)


@dataclass
class RouteSpec:
    """How to build one route: a lane sequence, or an explicit polyline (pedestrians, U-turns).

    Attributes:
        lanes: lane indices in driving order (empty for pure polylines).
        points: (N, 2) explicit polyline, used when ``lanes`` is empty.
        point_lane: (N,) lane of each explicit point (-1 off the lane graph), or None.
        wait_index: explicit polylines: point where a pedestrian may wait (-1 none).
        walk: (S,) walk permission at ``wait_index``, None = always.
    """

    lanes: tuple[int, ...] = ()
    points: Float64Array | None = None
    point_lane: Int64Array | None = None
    wait_index: int = -1
    walk: np.ndarray | None = None
    speed_limit_mps: float = _OFF_LANE_LIMIT


@dataclass
class RouteTable:
    """All routes of one scenario, concatenated (``R`` routes, ``P`` points, ``M`` lane entries).

    Attributes:
        offsets: (R + 1,) point offsets of each route.
        xy: (P, 2) points, m. s: (P,) arc length within the route, m.
        heading: (P,) tangent at each point (vertex-centred), rad.
        seg_len: (P,) length of the segment starting at each point (last of a route: 1), m.
        lane: (P,) lane index of the segment starting at each point (-1 off the lane graph).
        lanepos: (P,) position of that lane in the route's lane sequence (-1 off the graph).
        road / sample: (P,) road index and road sample index (-1 on connectors and off-graph).
        vlim: (P,) speed limit, m/s. vallow: (P,) curve/bump speed at REFERENCE_LATERAL_ACCEL, m/s.
        lane_off: (R + 1,) offsets into the lane-sequence arrays.
        lane_seq / lane_s0 / lane_s1: (M,) lane index and its start / end ``s`` on the route.
        ctrl_s / ctrl_end: (R, K) ``s`` of each junction entry (stop line) and exit, m (inf none).
        ctrl_kind: (R, K) control code (``CTRL_*``). ctrl_signal: (R, K) signal index or -1.
        ctrl_conn: (R, K) scenario connector index or -1.
        length: (R,) route length without the extension, m.
    """

    offsets: Int64Array
    xy: Float64Array
    s: Float64Array
    heading: Float64Array
    seg_len: Float64Array
    lane: Int64Array
    lanepos: Int64Array
    road: Int64Array
    sample: Int64Array
    vlim: Float64Array
    vallow: Float64Array
    lane_off: Int64Array
    lane_seq: Int64Array
    lane_s0: Float64Array
    lane_s1: Float64Array
    ctrl_s: Float64Array
    ctrl_end: Float64Array
    ctrl_kind: Int64Array
    ctrl_signal: Int64Array
    ctrl_conn: Int64Array
    length: Float64Array

    @property
    def num_routes(self) -> int:
        """Number of routes."""
        return int(self.offsets.shape[0] - 1)

    @functools.cached_property
    def search_key(self) -> Float64Array:
        """(P,) ``route * ROUTE_KEY_M + s``: sorted, so ``searchsorted`` finds a point of any route."""
        return np.repeat(np.arange(self.num_routes), np.diff(self.offsets)) * ROUTE_KEY_M + self.s


def enumerate_paths(
    smap: SynthMap, turn_weights: tuple[float, float, float]
) -> list[tuple[tuple[int, ...], float]]:
    """Every lane path from a source lane (no entries) to a sink (no exits), with its probability.

    At a lane with several exits the next lane is chosen with probability proportional to
    ``turn_weights[movement]``; a path's probability is the product of its choices.
    """
    lanes = smap.lanes
    out: list[tuple[tuple[int, ...], float]] = []
    stack: list[tuple[tuple[int, ...], float]] = [
        ((k,), 1.0) for k, rec in enumerate(lanes) if not rec.entries and rec.junction < 0
    ]
    while stack:
        path, prob = stack.pop()
        exits = lanes[path[-1]].exits
        if not exits:
            out.append((path, prob))
            continue
        # Plain floats: the same sums and quotients as numpy's for these few terms, far cheaper.
        weights = [turn_weights[lanes[e].movement] if lanes[e].movement >= 0 else 1.0 for e in exits]
        total = sum(weights)
        for e, w in zip(exits, weights):
            stack.append((path + (e,), prob * (w / total)))
    out.sort(key=lambda item: item[0])
    return out


def connector_index(smap: SynthMap) -> dict[int, int]:
    """Scenario-wide connector numbering: lane index -> position in the junctions' lists."""
    out: dict[int, int] = {}
    for junction in smap.junctions:
        for lane in junction.connectors:
            out[lane] = len(out)
    return out


def build_routes(
    smap: SynthMap, specs: list[RouteSpec], num_sim_steps: int
) -> tuple[RouteTable, np.ndarray, np.ndarray]:
    """Flatten routes and attach speed profiles and controls.

    Args:
        smap: the map.
        specs: one spec per route.
        num_sim_steps: simulated steps (for pedestrian walk signals).

    Returns:
        ``(table, ped_code, ped_index)``: the route table; (W, S) int8 walk codes of pedestrian
        crossings (3 walk, 1 wait) appended after the map's signals; and (R,) index of each
        route's walk signal row in ``ped_code`` (-1 none).
    """
    lanes = smap.lanes
    conn_of = connector_index(smap)
    pts_list: list[Float64Array] = []
    lane_list: list[Int64Array] = []
    ped_rows: list[np.ndarray] = []
    ped_index = np.full(len(specs), -1, dtype=np.int64)
    wait_idx = np.full(len(specs), -1, dtype=np.int64)
    limits = np.full(len(specs), _OFF_LANE_LIMIT)
    for r, spec in enumerate(specs):
        if spec.lanes:
            polys = [lanes[k].polyline for k in spec.lanes]
            lane_points = [p.shape[0] - (1 if i else 0) for i, p in enumerate(polys)]
            pts = np.concatenate([p if i == 0 else p[1:] for i, p in enumerate(polys)])
            lane_of = np.repeat(np.asarray(spec.lanes, dtype=np.int64), lane_points)
            # A shared end point belongs to the following lane's first segment.
            bounds = np.cumsum(lane_points)[:-1]
            lane_of[bounds - 1] = np.asarray(spec.lanes[1:], dtype=np.int64)
            lane_of[-1] = spec.lanes[-1]
        else:
            assert spec.points is not None
            pts = spec.points
            lane_of = (
                spec.point_lane if spec.point_lane is not None else np.full(pts.shape[0], -1, dtype=np.int64)
            )
            wait_idx[r] = spec.wait_index
            limits[r] = spec.speed_limit_mps
            if spec.walk is not None:
                ped_index[r] = len(ped_rows)
                ped_rows.append(np.where(spec.walk, 3, 1).astype(np.int8))
        # Straight extension past the end.
        tail_dir = pts[-1] - pts[-2]
        tail_dir = tail_dir / max(float(np.hypot(*tail_dir)), 1e-9)
        ext = pts[-1] + np.outer(np.arange(1, 6) * (EXTENSION_M / 5.0), tail_dir)
        pts_list.append(np.concatenate([pts, ext]))
        lane_list.append(np.concatenate([lane_of, np.full(5, -1, dtype=np.int64)]))
    counts = np.array([p.shape[0] for p in pts_list], dtype=np.int64)
    offsets = np.zeros(len(specs) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    xy = np.concatenate(pts_list)
    lane = np.concatenate(lane_list)
    owner = np.repeat(np.arange(len(specs)), counts)
    first = offsets[:-1][owner] == np.arange(xy.shape[0])
    last = offsets[1:][owner] - 1 == np.arange(xy.shape[0])

    seg = np.zeros(xy.shape[0])
    seg[:-1] = np.hypot(*np.diff(xy, axis=0).T)
    seg[last] = 1.0
    seg = np.maximum(seg, 1e-6)
    s = np.cumsum(np.where(last, 0.0, seg))
    s = np.concatenate([[0.0], s[:-1]])
    s = s - s[offsets[:-1]][owner]
    seg_heading = np.zeros(xy.shape[0])
    d = np.diff(xy, axis=0)
    seg_heading[:-1] = np.arctan2(d[:, 1], d[:, 0])
    seg_heading[last] = seg_heading[np.maximum(np.flatnonzero(last) - 1, 0)]
    prev = np.where(first, seg_heading, np.roll(seg_heading, 1))
    heading = wrap_angle(prev + 0.5 * wrap_angle(seg_heading - prev))

    # Curvature over a few metres, then the speed profile (curves, bumps), looked ahead.
    window = 4
    idx = np.arange(xy.shape[0])
    lo = np.maximum(idx - window, offsets[:-1][owner])
    hi = np.minimum(idx + window, offsets[1:][owner] - 1)
    dtheta = wrap_angle(heading[hi] - heading[lo])
    ds = np.maximum(s[hi] - s[lo], 1e-3)
    curvature = np.abs(dtheta) / ds
    v_curve = np.sqrt(REFERENCE_LATERAL_ACCEL / np.maximum(curvature, _MIN_CURVATURE))
    v_cap = np.minimum(v_curve, 40.0)
    road = np.full(xy.shape[0], -1, dtype=np.int64)
    sample = np.full(xy.shape[0], -1, dtype=np.int64)
    on = lane >= 0
    lane_road = np.array([rec.road for rec in lanes], dtype=np.int64)
    lane_dir = np.array([rec.direction for rec in lanes], dtype=np.int64)
    lane_start = np.array([rec.sample_start for rec in lanes], dtype=np.int64)
    road[on] = lane_road[lane[on]]
    road_pts = on & (road >= 0)
    # Road sample index of each point: the lane's start sample plus the point's rank in the lane.
    if road_pts.any():
        change = np.ones(xy.shape[0], dtype=bool)
        change[1:] = (lane[1:] != lane[:-1]) | first[1:]
        run_start = np.maximum.accumulate(np.where(change, idx, 0))
        rank = idx - run_start
        # Points after a shared boundary start the next lane at its rank 0.
        sample[road_pts] = lane_start[lane[road_pts]] + lane_dir[lane[road_pts]] * rank[road_pts]
    for road_index, u_b, depth, _ in smap.speed_bumps:
        rec = smap.roads[road_index]
        near = (road == road_index) & (np.abs(sample * rec.step - u_b) < 0.5 * depth + 2.0)
        v_cap = np.where(near, np.minimum(v_cap, 3.5), v_cap)
    # v_allow(s)^2 = min over s' >= s of v_cap(s')^2 + 2 b (s' - s), per route: a reversed
    # running minimum, kept inside each route by a large per-route offset.
    big = 1e7
    key = v_cap**2 + 2 * PROFILE_DECEL * s + big * owner
    run = np.minimum.accumulate(key[::-1])[::-1]
    vallow = np.sqrt(np.maximum(run - big * owner - 2 * PROFILE_DECEL * s, 0.0))

    lane_limit = np.array([rec.speed_limit_mph * MPH_TO_MPS for rec in lanes])
    vlim = np.where(on, lane_limit[np.maximum(lane, 0)], limits[owner])

    # Lane sequences with their s-range on each route (the runs of equal on-graph lane inside
    # each route, in order); per-point position in the sequence.
    change = np.ones(xy.shape[0], dtype=bool)
    change[1:] = (lane[1:] != lane[:-1]) | first[1:]
    run_lane = lane[change]
    run_route = owner[change]
    keep = run_lane >= 0
    lane_off = np.zeros(len(specs) + 1, dtype=np.int64)
    np.cumsum(np.bincount(run_route[keep], minlength=len(specs)), out=lane_off[1:])
    lane_seq = run_lane[keep].astype(np.int64)
    lane_s0 = np.zeros(lane_seq.shape[0])
    lane_s1 = np.zeros(lane_seq.shape[0])
    lanepos = np.full(xy.shape[0], -1, dtype=np.int64)
    ctrl_s = np.full((len(specs), MAX_CONTROLS), np.inf)
    ctrl_end = np.full((len(specs), MAX_CONTROLS), np.inf)
    ctrl_kind = np.zeros((len(specs), MAX_CONTROLS), dtype=np.int64)
    ctrl_signal = np.full((len(specs), MAX_CONTROLS), -1, dtype=np.int64)
    ctrl_conn = np.full((len(specs), MAX_CONTROLS), -1, dtype=np.int64)
    if on.any():
        run_id = change.cumsum() - 1
        run_first = np.flatnonzero(change)
        run_last = np.concatenate([run_first[1:] - 1, [xy.shape[0] - 1]])
        lane_s0[:] = s[run_first[keep]]
        end_pt = np.minimum(run_last[keep] + 1, offsets[1:][run_route[keep]] - 1)
        lane_s1[:] = s[end_pt]
        seq_pos = np.full(run_lane.shape[0], -1, dtype=np.int64)
        seq_pos[keep] = np.arange(keep.sum()) - lane_off[run_route[keep]]
        lanepos = seq_pos[run_id]
        # Junction controls: connector entries along each route.
        conn_lanes = np.array([rec.junction >= 0 for rec in lanes])
        entry = np.flatnonzero(keep & conn_lanes[np.maximum(run_lane, 0)])
        if entry.size:
            routes_e = run_route[entry]
            rank = np.arange(entry.size) - np.searchsorted(routes_e, routes_e, side="left")
            ok = rank < MAX_CONTROLS
            entry, routes_e, rank = entry[ok], routes_e[ok], rank[ok]
            lane_e = run_lane[entry]
            ctrl_s[routes_e, rank] = s[run_first[entry]]
            ctrl_end[routes_e, rank] = s[np.minimum(run_last[entry] + 1, offsets[1:][routes_e] - 1)]
            ctrl_kind[routes_e, rank] = np.array([lanes[k].control for k in lane_e], dtype=np.int64)
            ctrl_signal[routes_e, rank] = np.array([lanes[k].signal for k in lane_e], dtype=np.int64)
            ctrl_conn[routes_e, rank] = np.array([conn_of[k] for k in lane_e], dtype=np.int64)
    # Pedestrian waiting points become a control at the curb.
    ped_routes = np.flatnonzero(wait_idx >= 0)
    if ped_routes.size:
        at = offsets[ped_routes] + wait_idx[ped_routes]
        ctrl_s[ped_routes, 0] = s[at]
        ctrl_end[ped_routes, 0] = s[at] + 12.0
        has_walk = ped_index[ped_routes] >= 0
        ctrl_kind[ped_routes, 0] = np.where(has_walk, CTRL_PED_SIGNAL, CTRL_PED_GAP)
        ctrl_signal[ped_routes, 0] = np.where(has_walk, len(smap.signals) + ped_index[ped_routes], -1)
    length = s[offsets[1:] - 1] - EXTENSION_M
    ped_code = np.stack(ped_rows) if ped_rows else np.zeros((0, num_sim_steps), dtype=np.int8)
    table = RouteTable(
        offsets=offsets,
        xy=xy,
        s=s,
        heading=heading,
        seg_len=seg,
        lane=lane,
        lanepos=lanepos,
        road=road,
        sample=sample,
        vlim=vlim,
        vallow=vallow,
        lane_off=lane_off,
        lane_seq=lane_seq,
        lane_s0=lane_s0,
        lane_s1=lane_s1,
        ctrl_s=ctrl_s,
        ctrl_end=ctrl_end,
        ctrl_kind=ctrl_kind,
        ctrl_signal=ctrl_signal,
        ctrl_conn=ctrl_conn,
        length=length,
    )
    return table, ped_code, ped_index


def ped_route_spec(path: PedPath, start: int = 0) -> RouteSpec:
    """Route spec of a pedestrian path, optionally starting at point ``start``."""
    pts = path.points[start:]
    wait = path.wait_index - start if path.wait_index >= start else -1
    return RouteSpec(
        points=pts,
        wait_index=wait if wait > 0 else -1,
        walk=path.walk if wait > 0 else None,
        speed_limit_mps=3.0,
    )
