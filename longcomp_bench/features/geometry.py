"""Vectorized geometry helpers: angles, frames, gap filling, finite differences, masked statistics.

Every function works on whole arrays of agents and steps at once; the only loops are over a
handful of statistics or polygon vertices.
"""

from __future__ import annotations

from typing import Final

import numpy as np

# Re-exported: the features stage has always offered these names.
from longcomp_bench.core.geometry import rotate as rotate
from longcomp_bench.core.geometry import to_frame as to_frame
from longcomp_bench.core.geometry import wrap_angle as wrap_angle
from longcomp_bench.typing import BoolArray, FloatArray

SERIES_STATISTICS: Final = ("mean", "std", "min", "max", "slope")


def dot2(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot product over a last axis of size 2 (explicit components: much faster than ``sum(-1)``)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def norm2(a: FloatArray) -> FloatArray:
    """Euclidean norm over a last axis of size 2."""
    return np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1])


def direction(local: FloatArray, prefix: str = "bearing") -> dict[str, FloatArray]:
    """Cosine and sine of the direction of (N, ..., 2) offsets; (1, 0) for a zero offset.

    A (cos, sin) pair has no jump at +-pi, unlike the angle itself.
    """
    norm = norm2(local)
    safe = np.where(norm > 0, norm, 1.0)
    return {
        f"{prefix}_cos": np.where(norm > 0, local[..., 0] / safe, 1.0),
        f"{prefix}_sin": np.where(norm > 0, local[..., 1] / safe, 0.0),
    }


def fill_gaps(
    position: FloatArray, heading: FloatArray, valid: BoolArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Interpolate missing steps linearly inside each agent's valid span.

    Steps before an agent's first or after its last valid step stay invalid; gaps between
    valid steps are filled, headings along the shorter arc.

    Args:
        position: (A, T, 2) positions, metres; values at invalid steps are ignored.
        heading: (A, T) yaw, radians.
        valid: (A, T) validity of each step.

    Returns:
        (A, T, 2) positions, (A, T) headings and the (A, T) validity of the filled span.
    """
    num_agents, num_steps = valid.shape
    steps = np.arange(num_steps)
    prev_idx = np.maximum.accumulate(np.where(valid, steps, -1), axis=1)
    next_idx = np.flip(
        np.minimum.accumulate(np.flip(np.where(valid, steps, num_steps), axis=1), axis=1), axis=1
    )
    span = (prev_idx >= 0) & (next_idx < num_steps)
    lo = np.clip(prev_idx, 0, num_steps - 1)
    hi = np.clip(next_idx, 0, num_steps - 1)
    gap = (hi - lo).astype(np.float64)
    weight = np.where(gap > 0, (steps[None, :] - lo) / np.where(gap > 0, gap, 1.0), 0.0)
    rows = np.arange(num_agents)[:, None]
    pos_lo = position[rows, lo]
    pos_hi = position[rows, hi]
    filled_pos = pos_lo + weight[..., None] * (pos_hi - pos_lo)
    head_lo = heading[rows, lo]
    filled_head = wrap_angle(head_lo + weight * wrap_angle(heading[rows, hi] - head_lo))
    filled_pos = np.where(span[..., None], filled_pos, 0.0)
    filled_head = np.where(span, filled_head, 0.0)
    return filled_pos, filled_head, span


def finite_difference(
    values: FloatArray, valid: BoolArray, step_seconds: float, angular: bool = False
) -> tuple[FloatArray, BoolArray]:
    """Time derivative by finite differences: central inside a run, one-sided at its ends.

    Args:
        values: (A, T) or (A, T, C) series.
        valid: (A, T) validity; runs are expected contiguous (see ``fill_gaps``).
        step_seconds: sampling period, s.
        angular: wrap differences to [-pi, pi) (for headings).

    Returns:
        The derivative, same shape as ``values`` (units per second, 0 where undefined), and its
        (A, T) validity (a step needs a valid neighbour).
    """
    diff = values[:, 1:] - values[:, :-1]
    if angular:
        diff = wrap_angle(diff)
    pair_valid = valid[:, 1:] & valid[:, :-1]
    extra = values.ndim - 2
    pad_shape = (values.shape[0], 1) + values.shape[2:]
    zeros = np.zeros(pad_shape)
    fwd = np.concatenate([diff, zeros], axis=1)
    bwd = np.concatenate([zeros, diff], axis=1)
    no = np.zeros((valid.shape[0], 1), dtype=bool)
    has_fwd = np.concatenate([pair_valid, no], axis=1)
    has_bwd = np.concatenate([no, pair_valid], axis=1)
    hf = has_fwd.reshape(has_fwd.shape + (1,) * extra)
    hb = has_bwd.reshape(has_bwd.shape + (1,) * extra)
    both = hf & hb
    total = np.where(hf, fwd, 0.0) + np.where(hb, bwd, 0.0)
    derivative = np.where(both, total / (2.0 * step_seconds), total / step_seconds)
    return derivative, has_fwd | has_bwd


def second_difference(
    values: FloatArray, valid: BoolArray, step_seconds: float
) -> tuple[FloatArray, BoolArray]:
    """Second time derivative by the central stencil ``(x[t+1] - 2 x[t] + x[t-1]) / dt^2``.

    The first and last steps of a run take the stencil of their inner neighbour (a one-sided
    second-order stencil). Nesting two first differences instead would halve the value at the
    ends of every run.

    Args:
        values: (A, T) or (A, T, C) series.
        valid: (A, T) validity; runs are expected contiguous (see ``fill_gaps``).
        step_seconds: sampling period, s.

    Returns:
        The second derivative, same shape as ``values`` (units per second squared, 0 where
        undefined), and its (A, T) validity (a run needs at least three steps).
    """
    extra = values.ndim - 2
    centre = np.zeros_like(values, dtype=np.float64)
    centre[:, 1:-1] = (values[:, 2:] - 2.0 * values[:, 1:-1] + values[:, :-2]) / step_seconds**2
    has = np.zeros_like(valid)
    has[:, 1:-1] = valid[:, 2:] & valid[:, 1:-1] & valid[:, :-2]
    from_next = np.zeros_like(centre)
    from_next[:, :-1] = centre[:, 1:]
    has_next = np.zeros_like(has)
    has_next[:, :-1] = has[:, 1:]
    from_prev = np.zeros_like(centre)
    from_prev[:, 1:] = centre[:, :-1]
    has_prev = np.zeros_like(has)
    has_prev[:, 1:] = has[:, :-1]

    def expand(mask: BoolArray) -> BoolArray:
        return mask.reshape(mask.shape + (1,) * extra)

    result = np.where(
        expand(has), centre, np.where(expand(has_next), from_next, np.where(expand(has_prev), from_prev, 0.0))
    )
    ok = valid & (has | has_next | has_prev)
    return np.where(expand(ok), result, 0.0), ok


def series_stats(values: FloatArray, valid: BoolArray, step_seconds: float) -> FloatArray:
    """Mean, std, min, max and least-squares slope over time of masked series.

    Args:
        values: (..., T) series; values at invalid steps are ignored (may be NaN).
        valid: (..., T) validity.
        step_seconds: sampling period, s (the slope is per second).

    Returns:
        (..., 5) statistics in ``SERIES_STATISTICS`` order; 0 where no step is valid, and a
        slope of 0 with fewer than two valid steps.
    """
    count = valid.sum(axis=-1)
    safe = np.maximum(count, 1)
    x = np.where(valid, values, 0.0)
    mean = x.sum(axis=-1) / safe
    centred = np.where(valid, values - mean[..., None], 0.0)
    std = np.sqrt((centred**2).sum(axis=-1) / safe)
    has = count > 0
    vmin = np.where(has, np.where(valid, values, np.inf).min(axis=-1), 0.0)
    vmax = np.where(has, np.where(valid, values, -np.inf).max(axis=-1), 0.0)
    t = np.arange(values.shape[-1]) * step_seconds
    t_mean = np.where(valid, t, 0.0).sum(axis=-1) / safe
    t_centred = np.where(valid, t - t_mean[..., None], 0.0)
    denom = (t_centred**2).sum(axis=-1)
    slope = np.where(denom > 0, (t_centred * centred).sum(axis=-1) / np.where(denom > 0, denom, 1.0), 0.0)
    return np.stack([mean, std, vmin, vmax, slope], axis=-1)


def point_to_polygons(
    points: FloatArray, vertices: FloatArray, vertex_valid: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """Distance from points to filled polygons (0 inside) and the closest point of each polygon.

    Args:
        points: (Q, 2) query points, metres.
        vertices: (P, V, 2) polygon vertices, padded; each polygon is implicitly closed.
        vertex_valid: (P, V) which vertices are real; real vertices come first.

    Returns:
        (Q, P) distances in metres and (Q, P, 2) closest points (the query itself when inside).
        Polygons without vertices get an infinite distance.
    """
    dist, closest = polygon_distance(points[:, None, :], vertices[None], vertex_valid[None])
    assert closest is not None
    return dist, closest


def polygon_distance(
    points: FloatArray, vertices: FloatArray, vertex_valid: BoolArray, *, closest: bool = True
) -> tuple[FloatArray, FloatArray | None]:
    """Distance from points to filled polygons, with broadcasting over leading axes.

    Args:
        points: (..., 2) query points, metres.
        vertices: (..., V, 2) polygon vertices, padded; leading axes broadcast against ``points``.
        vertex_valid: (..., V) which vertices are real; real vertices come first.
        closest: also return the closest points (skipping them saves work when only distances count).

    Returns:
        (...) distances in metres (0 inside, infinite without vertices) and (..., 2) closest points
        (None unless ``closest``).
    """
    num_vertices = vertex_valid.sum(axis=-1)
    v_idx = np.arange(vertices.shape[-2])
    nxt = np.where(v_idx + 1 < num_vertices[..., None], v_idx + 1, 0)
    a = vertices
    b = np.take_along_axis(vertices, nxt[..., None], axis=-2)
    ab = b - a
    q = points[..., None, :]
    aq = q - a
    len2 = dot2(ab, ab)
    t = np.clip(np.where(len2 > 0, dot2(aq, ab) / np.where(len2 > 0, len2, 1.0), 0.0), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    dist = np.where(vertex_valid, norm2(q - nearest), np.inf)
    # Crossing-number test for the inside (a ray towards +x).
    qx, qy = q[..., 0], q[..., 1]
    ay, by = a[..., 1], b[..., 1]
    straddle = (ay > qy) != (by > qy)
    dy = np.where(straddle, by - ay, 1.0)
    x_cross = a[..., 0] + (qy - ay) * (b[..., 0] - a[..., 0]) / dy
    crossings = (straddle & (qx < x_cross) & vertex_valid).sum(axis=-1)
    inside = (crossings % 2 == 1) & (num_vertices >= 3)
    if not closest:
        # The smallest distance is the one at the first minimising vertex, as below.
        return np.where(inside, 0.0, dist.min(axis=-1)), None
    best = dist.argmin(axis=-1)
    min_dist = np.take_along_axis(dist, best[..., None], axis=-1)[..., 0]
    shape = np.broadcast_shapes(nearest.shape[:-1], best.shape + (1,))[:-1]
    best_point = np.take_along_axis(
        np.broadcast_to(nearest, shape + nearest.shape[-2:]),
        np.broadcast_to(best, shape)[..., None, None].repeat(2, axis=-1),
        axis=-2,
    )[..., 0, :]
    min_dist = np.where(inside, 0.0, min_dist)
    best_point = np.where(inside[..., None], np.broadcast_to(points, best_point.shape), best_point)
    return min_dist, best_point
