"""Spatial index of a scenario's map: resampled lane points in a KD-tree, lane graph, devices.

Built once per scenario; every query is vectorized over focal agents (and history steps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from scipy.spatial import cKDTree

from longcomp_bench.features.config import LANE_CATEGORIES, LIGHT_CATEGORIES, FeatureConfig
from longcomp_bench.features.geometry import dot2, norm2, wrap_angle
from longcomp_bench.io.scenario import MPH_TO_MPS, Polygon, Scenario, simplify_light_state
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray, Int64Array

_LANE_CATEGORY_OF: Final = {
    "LANE_FREEWAY": LANE_CATEGORIES.index("FREEWAY"),
    "LANE_SURFACE_STREET": LANE_CATEGORIES.index("SURFACE_STREET"),
    "LANE_BIKE_LANE": LANE_CATEGORIES.index("BIKE_LANE"),
}
_UNDEFINED_LANE: Final = LANE_CATEGORIES.index("UNDEFINED")
_LIGHT_CATEGORY_OF: Final = {
    "TRAFFIC_LIGHT_UNKNOWN": LIGHT_CATEGORIES.index("UNKNOWN"),
    "TRAFFIC_LIGHT_RED": LIGHT_CATEGORIES.index("RED"),
    "TRAFFIC_LIGHT_YELLOW": LIGHT_CATEGORIES.index("YELLOW"),
    "TRAFFIC_LIGHT_GREEN": LIGHT_CATEGORIES.index("GREEN"),
}
_MIN_SEGMENT: Final = 1e-6  # consecutive lane points closer than this (m) are duplicates
_KEY_STRIDE: Final = 1e7  # > any lane length in metres: lane * stride + s orders all points globally


@dataclass(frozen=True, eq=False)
class LaneAssignment:
    """Lane of each focal agent at its final pose.

    Attributes:
        lane: (N,) lane row in the index, -1 when no lane qualifies.
        s: (N,) arc length of the projection along that lane, m.
        d: (N,) signed lateral offset (positive left of the lane direction), m.
        heading_error: (N,) agent heading minus lane heading, radians.
    """

    lane: Int64Array
    s: Float64Array
    d: Float64Array
    heading_error: Float64Array


@dataclass(frozen=True, eq=False)
class PolygonSet:
    """Padded polygons of one kind: (P, V, 2) vertices, (P, V) vertex mask, (P, 2) centroids."""

    vertices: Float64Array
    vertex_valid: BoolArray
    centroid: Float64Array

    @property
    def count(self) -> int:
        """Number of polygons."""
        return int(self.vertices.shape[0])

    @classmethod
    def build(cls, polygons: tuple[Polygon, ...]) -> PolygonSet:
        """The polygons' first two coordinates padded to (M, V_max, 2), with vertex validity."""
        shapes = [
            np.asarray(p.polygon, dtype=np.float64).reshape(-1, np.shape(p.polygon)[-1])[:, :2]
            for p in polygons
        ]
        shapes = [s for s in shapes if s.shape[0] > 0]
        if not shapes:
            return cls(np.zeros((0, 1, 2)), np.zeros((0, 1), dtype=bool), np.zeros((0, 2)))
        width = max(s.shape[0] for s in shapes)
        vertices = np.zeros((len(shapes), width, 2))
        vertex_valid = np.zeros((len(shapes), width), dtype=bool)
        for row, s in enumerate(shapes):  # loop over map polygons, not agents
            vertices[row, : s.shape[0]] = s
            vertex_valid[row, : s.shape[0]] = True
        centroid = vertices.sum(axis=1) / vertex_valid.sum(axis=1, keepdims=True)
        return cls(vertices, vertex_valid, centroid)


class MapIndex:
    """Lane points (resampled, KD-tree), lane graph and traffic-control devices of a scenario.

    Args:
        scenario: the scenario whose map is indexed.
        config: characterization constants (resampling spacing, lane-assignment thresholds).
        history_start: first history step used; traffic lights count as present only when they
            have a state at some step in ``history_start..current``.
    """

    def __init__(self, scenario: Scenario, config: FeatureConfig, history_start: int) -> None:
        self.config = config
        current = scenario.current_time_index
        lanes = [lane for lane in scenario.map.lanes if np.shape(lane.polyline)[0] >= 2]
        self._build_lanes(lanes)
        self.stop_signs = _points([s.position for s in scenario.map.stop_signs])
        self.crosswalks = PolygonSet.build(scenario.map.crosswalks)
        self.speed_bumps = PolygonSet.build(scenario.map.speed_bumps)
        lights = [
            tl
            for tl in scenario.traffic_lights
            if (np.asarray(tl.states[history_start : current + 1]).astype(str) != "").any()
        ]
        self.light_points = _points([tl.stop_point for tl in lights])
        # State of each such signal at the current step; no entry then counts as unknown.
        self.light_state = np.array(
            [
                _LIGHT_CATEGORY_OF[
                    simplify_light_state(str(tl.states[current]) if current < len(tl.states) else "")
                ]
                for tl in lights
            ],
            dtype=np.int64,
        )
        # State per lane row at the current step: -1 where the lane has no signal entry then.
        self.lane_light_state = np.full(self.num_lanes, -1, dtype=np.int64)
        for tl in lights:  # loop over signal-controlled lanes (a few dozen), not agents
            row = self._row_of.get(tl.lane_id)
            raw = str(tl.states[current]) if current < len(tl.states) else ""
            if row is not None and raw != "":
                self.lane_light_state[row] = _LIGHT_CATEGORY_OF[simplify_light_state(raw)]

    # ------------------------------------------------------------------ lanes
    def _build_lanes(self, lanes: list) -> None:
        self.num_lanes = len(lanes)
        self._row_of = row_of = {lane.id: row for row, lane in enumerate(lanes)}
        # One pass over the lanes (a hundred or so) collects every per-lane attribute.
        category, limit_mph, interpolating, num_left, num_right, successor, predecessor, counts_list = (
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
        )
        for lane in lanes:
            category.append(_LANE_CATEGORY_OF.get(lane.lane_type, _UNDEFINED_LANE))
            limit_mph.append(lane.speed_limit_mph)
            interpolating.append(bool(lane.interpolating))
            num_left.append(len(lane.left_neighbors))
            num_right.append(len(lane.right_neighbors))
            successor.append(_first_known(lane.exit_lanes, row_of))
            predecessor.append(_first_known(lane.entry_lanes, row_of))
            counts_list.append(len(lane.polyline))
        self.lane_category = np.array(category, dtype=np.int64)
        limit = np.array(limit_mph, dtype=np.float64) * MPH_TO_MPS
        self.speed_limit = np.where(np.isfinite(limit) & (limit > 0), limit, np.nan)
        self.interpolating = np.array(interpolating, dtype=bool)
        self.num_left = np.array(num_left, dtype=np.int64)
        self.num_right = np.array(num_right, dtype=np.int64)
        self.successor = np.array(successor, dtype=np.int64)
        self.predecessor = np.array(predecessor, dtype=np.int64)
        if not lanes:
            self.points = np.zeros((0, 2))
            self.lane_of_point = np.zeros(0, dtype=np.int64)
            self.s_of_point = np.zeros(0)
            self.heading_of_point = np.zeros(0)
            self.lane_start = np.zeros(0, dtype=np.int64)
            self.lane_count = np.zeros(0, dtype=np.int64)
            self.lane_length = np.zeros(0)
            self.key = np.zeros(0)
            self.tree = None
            return
        polylines = [lane.polyline for lane in lanes]
        if all(
            type(p) is np.ndarray and p.ndim == 2 and p.shape[1] == polylines[0].shape[1] for p in polylines
        ):
            raw = np.concatenate(polylines)[:, :2].astype(
                np.float64
            )  # one concatenation, then the x/y columns
        else:
            raw = np.concatenate([np.asarray(p, dtype=np.float64)[:, :2] for p in polylines])
        counts = np.array(counts_list, dtype=np.int64)
        lane_of = np.repeat(np.arange(len(lanes)), counts)
        # Drop repeated points so that every segment has a direction.
        step = norm2(np.diff(raw, axis=0))
        first = np.concatenate([[True], lane_of[1:] != lane_of[:-1]])
        keep = first | np.concatenate([[False], step >= _MIN_SEGMENT])
        raw, lane_of = raw[keep], lane_of[keep]
        points, lane_of = _resample(raw, lane_of, self.config.lane_max_spacing)
        counts = np.bincount(lane_of, minlength=len(lanes))
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        seg = np.diff(points, axis=0)
        seg_len = norm2(seg)
        same = lane_of[1:] == lane_of[:-1]
        seg_len = np.where(same, seg_len, 0.0)
        cum = np.r_[0.0, np.cumsum(seg_len)]
        s_of_point = cum - cum[start][lane_of]
        heading = np.arctan2(seg[:, 1], seg[:, 0])
        # A lane's last point takes the heading of its last segment.
        is_last = np.r_[~same, True]
        heading_of_point = np.r_[heading, 0.0]
        heading_of_point[is_last] = np.r_[0.0, heading_of_point[:-1]][is_last]
        lengths = s_of_point[start + counts - 1] if len(counts) else np.zeros(0)
        # Lanes that collapsed to a single point have no direction: drop them from the graph.
        degenerate = counts < 2
        self.successor = np.where(np.isin(self.successor, np.flatnonzero(degenerate)), -1, self.successor)
        self.predecessor = np.where(
            np.isin(self.predecessor, np.flatnonzero(degenerate)), -1, self.predecessor
        )
        self.points = points
        self.lane_of_point = lane_of
        self.s_of_point = s_of_point
        self.heading_of_point = heading_of_point
        self.lane_start = start.astype(np.int64)
        self.lane_count = counts.astype(np.int64)
        self.lane_length = lengths
        self.key = lane_of * _KEY_STRIDE + s_of_point
        usable = ~degenerate[lane_of]
        self._usable_point = usable
        # Few queries per scenario: a quick build (no balancing, larger leaves) beats a faster query.
        self.tree = cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)

    def assign_lanes(self, position: FloatArray, heading: FloatArray) -> LaneAssignment:
        """Nearest lane with heading difference and distance under the configured thresholds.

        Args:
            position: (N, 2) final positions, m.
            heading: (N,) final headings, radians.

        Returns:
            The assignment of every agent (lane -1 where none qualifies).
        """
        n = position.shape[0]
        none = LaneAssignment(np.full(n, -1, dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(n))
        if self.tree is None or n == 0:
            return none
        cfg = self.config
        k = min(cfg.lane_candidates, self.points.shape[0])
        radius = float(np.hypot(cfg.lane_max_lateral, cfg.lane_max_spacing / 2.0)) + 1e-6
        _, idx = self.tree.query(position, k=k, distance_upper_bound=radius)
        idx = idx.reshape(n, k)
        found = idx < self.points.shape[0]
        idx = np.where(found, idx, 0)
        # Each candidate point stands for the segments that start and end at it.
        seg_start = np.concatenate([idx, idx - 1], axis=1)
        seg_ok = np.concatenate([found, found], axis=1)
        in_range = (seg_start >= 0) & (seg_start + 1 < self.points.shape[0])
        seg_start = np.clip(seg_start, 0, max(self.points.shape[0] - 2, 0))
        same_lane = (
            self.lane_of_point[seg_start]
            == self.lane_of_point[np.minimum(seg_start + 1, self.points.shape[0] - 1)]
        )
        seg_ok &= in_range & same_lane & self._usable_point[seg_start]
        a = self.points[seg_start]
        b = self.points[np.minimum(seg_start + 1, self.points.shape[0] - 1)]
        t, dist, cross = _project(position[:, None, :], a, b)
        seg_heading = self.heading_of_point[seg_start]
        heading_error = wrap_angle(heading[:, None] - seg_heading)
        ok = (
            seg_ok
            & (np.abs(heading_error) < np.deg2rad(cfg.lane_max_heading_deg))
            & (dist < cfg.lane_max_lateral)
        )
        score = np.where(ok, dist, np.inf)
        best = score.argmin(axis=1)
        rows = np.arange(n)
        has = np.isfinite(score[rows, best])
        if not has.any():
            return none
        chosen = seg_start[rows, best]
        seg_len = self.s_of_point[np.minimum(chosen + 1, self.points.shape[0] - 1)] - self.s_of_point[chosen]
        s = self.s_of_point[chosen] + t[rows, best] * seg_len
        d = np.where(cross[rows, best] >= 0, 1.0, -1.0) * dist[rows, best]
        return LaneAssignment(
            lane=np.where(has, self.lane_of_point[chosen], -1),
            s=np.where(has, s, 0.0),
            d=np.where(has, d, 0.0),
            heading_error=np.where(has, heading_error[rows, best], 0.0),
        )

    def frenet(
        self,
        lane: Int64Array,
        s_current: Float64Array,
        points: FloatArray,
        points_valid: BoolArray,
        reach_back: Float64Array,
    ) -> tuple[Float64Array, Float64Array, BoolArray]:
        """Frenet coordinates of history points along each agent's lane and its neighbours in the graph.

        The path is the assigned lane chained with up to ``frenet_predecessors`` entry lanes and
        ``frenet_successors`` exit lanes (the first listed of each), cut to the arc-length window
        ``[s_current - reach_back, s_current + frenet_margin]``; the two end segments of the path
        are extended as straight lines.

        Args:
            lane: (N,) assigned lane rows (>= 0).
            s_current: (N,) arc length of the final position along ``lane``, m.
            points: (N, T, 2) history positions, m.
            points_valid: (N, T) validity.
            reach_back: (N,) arc length needed behind the final position, m.

        Returns:
            (N, T) arc length relative to the final position (negative behind), (N, T) signed lateral
            offset (positive left), both in metres, and their (N, T) validity.
        """
        cfg = self.config
        n = lane.shape[0]
        chain, offset = self._chain(lane)
        lo = s_current - reach_back
        hi = s_current + cfg.frenet_margin
        present = chain >= 0
        c = np.where(present, chain, 0)
        local_lo = lo[:, None] - offset
        local_hi = hi[:, None] - offset
        overlaps = present & (local_hi >= 0) & (local_lo <= self.lane_length[c])
        start = self.lane_start[c]
        end = start + self.lane_count[c]
        a = np.searchsorted(self.key, c * _KEY_STRIDE + np.maximum(local_lo, 0.0), side="left") - 1
        b = (
            np.searchsorted(
                self.key, c * _KEY_STRIDE + np.minimum(local_hi, self.lane_length[c]), side="right"
            )
            + 1
        )
        a = np.clip(a, start, end)
        b = np.clip(b, start, end)
        count = np.where(overlaps, b - a, 0)
        total = count.sum(axis=1)
        width = int(total.max()) if n else 0
        num_steps = points.shape[1]
        if width < 2:
            return np.zeros((n, num_steps)), np.zeros((n, num_steps)), np.zeros((n, num_steps), dtype=bool)
        cum = np.cumsum(count, axis=1)
        w = np.arange(width)
        slot = (w[None, :, None] >= cum[:, None, :]).sum(axis=-1)
        slot = np.minimum(slot, chain.shape[1] - 1)
        rows = np.arange(n)[:, None]
        before = cum[rows, slot] - count[rows, slot]
        point_idx = np.clip(a[rows, slot] + (w[None, :] - before), 0, self.points.shape[0] - 1)
        path_valid = w[None, :] < total[:, None]
        path = self.points[point_idx]
        path_s = offset[rows, slot] + self.s_of_point[point_idx]
        seg_a = path[:, :-1]
        seg_b = path[:, 1:]
        seg_valid = path_valid[:, 1:]
        last_seg = total - 2
        # Only the parameter is needed here: the distance is taken below, to the clamped foot point.
        t_raw, _, _ = _segment_parameter(points[:, :, None, :], seg_a[:, None], seg_b[:, None])
        seg_index = np.arange(width - 1)
        t_lo = np.where(seg_index[None, :] == 0, -np.inf, 0.0)
        t_hi = np.where(seg_index[None, :] == last_seg[:, None], np.inf, 1.0)
        t = np.clip(t_raw, t_lo[:, None, :], t_hi[:, None, :])
        ab = seg_b - seg_a
        foot = seg_a[:, None] + t[..., None] * ab[:, None]
        diff = points[:, :, None, :] - foot
        dist = norm2(diff)
        dist = np.where(seg_valid[:, None, :], dist, np.inf)
        best = dist.argmin(axis=-1)
        best_dist = np.take_along_axis(dist, best[..., None], axis=-1)[..., 0]
        best_t = np.take_along_axis(t, best[..., None], axis=-1)[..., 0]
        ab_best = np.take_along_axis(ab, best[..., None].repeat(2, axis=-1), axis=1)
        a_best = np.take_along_axis(seg_a, best[..., None].repeat(2, axis=-1), axis=1)
        rel = points - a_best
        cross = ab_best[..., 0] * rel[..., 1] - ab_best[..., 1] * rel[..., 0]
        s_a = np.take_along_axis(path_s[:, :-1], best, axis=1)
        s_b = np.take_along_axis(path_s[:, 1:], best, axis=1)
        seg_len = norm2(ab_best)
        ds = np.where(s_b - s_a > _MIN_SEGMENT, s_b - s_a, seg_len)
        s = s_a + best_t * ds
        d = np.where(cross >= 0, 1.0, -1.0) * best_dist
        ok = points_valid & np.isfinite(best_dist)
        return np.where(ok, s - s_current[:, None], 0.0), np.where(ok, d, 0.0), ok

    def _chain(self, lane: Int64Array) -> tuple[Int64Array, Float64Array]:
        """(N, C) lane rows of each agent's path (-1 = none) and (N, C) their start arc length, m.

        Column ``frenet_predecessors`` holds the assigned lane; a lane already on the path ends
        the chain in that direction (loops in the lane graph).
        """
        cfg = self.config
        n_pred, n_succ = cfg.frenet_predecessors, cfg.frenet_successors
        n = lane.shape[0]
        chain = np.full((n, n_pred + 1 + n_succ), -1, dtype=np.int64)
        offset = np.zeros((n, n_pred + 1 + n_succ))
        chain[:, n_pred] = lane
        pred_ext = np.r_[self.predecessor, -1]
        succ_ext = np.r_[self.successor, -1]
        length_ext = np.r_[self.lane_length, 0.0]
        cur = lane.copy()
        off = np.zeros(n)
        for j in range(n_pred):  # loop over chain depth (a constant), vectorized over agents
            nxt = pred_ext[np.where(cur >= 0, cur, -1)]
            nxt = np.where((chain == nxt[:, None]).any(axis=1), -1, nxt)
            off = off - length_ext[nxt]
            col = n_pred - 1 - j
            chain[:, col] = nxt
            offset[:, col] = off
            cur = nxt
        cur = lane.copy()
        off = np.zeros(n)
        for j in range(n_succ):
            nxt = succ_ext[np.where(cur >= 0, cur, -1)]
            nxt = np.where((chain == nxt[:, None]).any(axis=1), -1, nxt)
            off = off + length_ext[np.where(cur >= 0, cur, -1)]
            col = n_pred + 1 + j
            chain[:, col] = nxt
            offset[:, col] = off
            cur = nxt
        return chain, offset


def _first_known(ids: tuple[str, ...], row_of: dict[str, int]) -> int:
    for lane_id in ids:
        row = row_of.get(str(lane_id))
        if row is not None:
            return row
    return -1


def _points(positions: list) -> Float64Array:
    if not positions:
        return np.zeros((0, 2))
    return np.stack([np.asarray(p, dtype=np.float64).reshape(-1)[:2] for p in positions])


def _resample(points: Float64Array, lane_of: Int64Array, spacing: float) -> tuple[Float64Array, Int64Array]:
    """Insert points on segments longer than ``spacing`` so that no gap exceeds it.

    Args:
        points: (M, 2) concatenated lane points, lanes contiguous.
        lane_of: (M,) lane row of each point.
        spacing: largest allowed distance between consecutive points of a lane, m.

    Returns:
        (M', 2) points and (M',) lane rows, original points kept.
    """
    seg = np.diff(points, axis=0)
    seg_len = norm2(seg)
    same = lane_of[1:] == lane_of[:-1]
    pieces = np.where(same, np.maximum(np.ceil(seg_len / spacing), 1), 1).astype(np.int64)
    if not (pieces > 1).any():
        return points, lane_of
    pieces = np.r_[pieces, 1]
    origin = np.repeat(np.arange(points.shape[0]), pieces)
    first = np.r_[0, np.cumsum(pieces)[:-1]]
    frac = (np.arange(origin.shape[0]) - first[origin]) / pieces[origin]
    seg_ext = np.r_[seg, np.zeros((1, 2))]
    return points[origin] + frac[:, None] * seg_ext[origin], lane_of[origin]


def _segment_parameter(
    p: FloatArray, a: Float64Array, b: Float64Array
) -> tuple[Float64Array, Float64Array, Float64Array]:
    """Unclamped parameter ``t`` of the projection of points on the lines ``a -> b`` (0 for a point segment).

    Returns:
        ``t``, ``b - a`` and ``p - a`` (broadcast shapes ``(..., 2)``).
    """
    ab = b - a
    ap = p - a
    len2 = dot2(ab, ab)
    t = np.where(len2 > 0, dot2(ap, ab) / np.where(len2 > 0, len2, 1.0), 0.0)
    return t, ab, ap


def _project(
    p: FloatArray, a: Float64Array, b: Float64Array, clamp: bool = True
) -> tuple[Float64Array, FloatArray, Float64Array]:
    """Project points on segments ``a -> b`` (broadcast shapes ``(..., 2)``).

    Returns:
        Segment parameter ``t`` (clamped to [0, 1] when ``clamp``), distance to the (clamped) foot
        point and the cross product ``(b - a) x (p - a)`` (positive when ``p`` is on the left).
    """
    t, ab, ap = _segment_parameter(p, a, b)
    if clamp:
        t = np.clip(t, 0.0, 1.0)
    foot = a + t[..., None] * ab
    dist = norm2(p - foot)
    cross = ab[..., 0] * ap[..., 1] - ab[..., 1] * ap[..., 0]
    return t, dist, cross
