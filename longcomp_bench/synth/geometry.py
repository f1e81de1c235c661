"""Plane-curve helpers for the map builder: heading profiles, offsets, Hermite curves, resampling."""

from __future__ import annotations

import numpy as np

from longcomp_bench.core.geometry import wrap_angle as wrap_angle  # re-exported for the map builder
from longcomp_bench.typing import Float64Array, Int64Array


def unit(theta: Float64Array | float) -> Float64Array:
    """(..., 2) unit vectors of angles ``theta`` (radians)."""
    theta = np.asarray(theta, dtype=np.float64)
    out = np.empty(theta.shape + (2,))
    out[..., 0] = np.cos(theta)
    out[..., 1] = np.sin(theta)
    return out


def integrate_heading(start: Float64Array, heading: Float64Array, step: float) -> Float64Array:
    """Points of a curve whose heading is sampled every ``step`` metres of arc length.

    Args:
        start: (2,) first point, m.
        heading: (N,) tangent angle at each sample, rad.
        step: arc length between samples, m.

    Returns:
        (N, 2) points; consecutive points are ``step`` apart up to the chord error.
    """
    mid = 0.5 * (heading[1:] + heading[:-1])
    deltas = step * unit(mid)
    out = np.empty((heading.shape[0], 2))
    out[0] = start
    np.cumsum(deltas, axis=0, out=out[1:])
    out[1:] += start
    return out


def heading_profile(length: float, step: float, theta0: float, bends: Float64Array) -> Float64Array:
    """Heading samples of a road made of straight runs and constant-curvature arcs.

    Args:
        length: total arc length, m.
        step: sample spacing, m.
        theta0: initial heading, rad.
        bends: (K, 3) rows ``(start_m, end_m, total_turn_rad)``; inside each interval the heading
            changes linearly with arc length (constant curvature), outside it is constant.

    Returns:
        (N,) headings, N = round(length / step) + 1.
    """
    n = int(round(length / step)) + 1
    u = np.arange(n) * step
    theta = np.full(n, theta0, dtype=np.float64)
    if len(bends):
        b = np.asarray(bends, dtype=np.float64)
        span = np.maximum(b[:, 1] - b[:, 0], 1e-6)
        frac = np.minimum(np.maximum((u[None, :] - b[:, :1]) / span[:, None], 0.0), 1.0)
        theta = theta + (frac * b[:, 2:3]).sum(axis=0)
    return theta


def left_normal(heading: Float64Array) -> Float64Array:
    """(..., 2) unit normals pointing left of the heading."""
    heading = np.asarray(heading, dtype=np.float64)
    out = np.empty(heading.shape + (2,))
    out[..., 0] = -np.sin(heading)
    out[..., 1] = np.cos(heading)
    return out


def polyline_headings(points: Float64Array) -> Float64Array:
    """(N,) heading of each point of an (N, 2) polyline (forward difference, last repeated)."""
    diff = points[1:] - points[:-1]
    theta = np.arctan2(diff[:, 1], diff[:, 0])
    return np.concatenate([theta, theta[-1:]]) if theta.size else np.zeros(points.shape[0])


def arc_length(points: Float64Array) -> Float64Array:
    """(N,) cumulative arc length of an (N, 2) polyline, starting at 0."""
    diff = points[1:] - points[:-1]
    seg = np.hypot(diff[:, 0], diff[:, 1])
    out = np.zeros(points.shape[0])
    np.cumsum(seg, out=out[1:])
    return out


def hermite(
    p0: Float64Array, d0: Float64Array, p1: Float64Array, d1: Float64Array, scale: Float64Array, samples: int
) -> Float64Array:
    """Cubic Hermite curves, many at once.

    Args:
        p0: (C, 2) start points, m.
        p1: (C, 2) end points, m.
        d0: (C, 2) unit tangents at the start.
        d1: (C, 2) unit tangents at the end.
        scale: (C,) tangent magnitudes, m (about the chord length for a quarter circle).
        samples: number of parameter samples per curve.

    Returns:
        (C, samples, 2) points, uniform in the curve parameter (not in arc length).
    """
    t = np.linspace(0.0, 1.0, samples)[None, :, None]
    t2, t3 = t * t, t * t * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    m0 = (d0 * scale[:, None])[:, None, :]
    m1 = (d1 * scale[:, None])[:, None, :]
    return h00 * p0[:, None, :] + h10 * m0 + h01 * p1[:, None, :] + h11 * m1


def resample_many(
    curves: Float64Array, spacing: float, min_points: int = 2
) -> tuple[Float64Array, Int64Array]:
    """Resample many dense curves to (nearly) uniform arc-length spacing, vectorised.

    Args:
        curves: (C, K, 2) dense curves (e.g. from ``hermite``).
        spacing: target point spacing, m.
        min_points: fewest points per output curve.

    Returns:
        ``(points, offsets)``: (P, 2) concatenated points and (C + 1,) start offsets, so curve
        ``c`` is ``points[offsets[c]:offsets[c + 1]]``. Each curve keeps both end points.
    """
    num, k = curves.shape[:2]
    seg = np.hypot(*np.diff(curves, axis=1).transpose(2, 0, 1))  # (C, K-1)
    cum = np.zeros((num, k))
    np.cumsum(seg, axis=1, out=cum[:, 1:])
    total = cum[:, -1]
    counts = np.maximum(np.ceil(total / spacing).astype(np.int64) + 1, min_points)
    offsets = np.zeros(num + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    owner = np.repeat(np.arange(num), counts)
    local = np.arange(offsets[-1]) - offsets[owner]
    target = local / (counts[owner] - 1) * total[owner]
    # Rank each target inside its own curve's cumulative lengths; curves are disjoint in the key.
    key_base = np.cumsum(np.concatenate([[0.0], total[:-1] + 1.0]))
    keys = (cum + key_base[:, None]).ravel()
    query = target + key_base[owner]
    pos = np.clip(np.searchsorted(keys, query, side="right") - 1, 0, num * k - 2)
    pos = np.minimum(pos, owner * k + k - 2)
    pos = np.maximum(pos, owner * k)
    flat = curves.reshape(-1, 2)
    s0 = cum.ravel()[pos]
    s1 = cum.ravel()[pos + 1]
    w = np.minimum(np.maximum((target - s0) / np.maximum(s1 - s0, 1e-12), 0.0), 1.0)
    points = flat[pos] * (1.0 - w)[:, None] + flat[pos + 1] * w[:, None]
    return points, offsets


def smooth_ragged(points: Float64Array, offsets: Int64Array, sigma: float) -> Float64Array:
    """Gaussian smoothing of many polylines at once, each padded with its own end points.

    Args:
        points: (P, 2) concatenated polylines; polyline ``c`` is ``points[offsets[c]:offsets[c+1]]``.
        offsets: (C + 1,) start offsets.
        sigma: kernel standard deviation, in samples.

    Returns:
        (P, 2) smoothed points (end points pulled in by the smoothing, as with edge padding).
    """
    radius = int(3.0 * sigma) + 1
    x = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= kernel.sum()
    counts = np.diff(offsets)
    # Padded blocks: radius copies of the first point, the polyline, radius copies of the last.
    block = counts + 2 * radius
    local = np.arange(block.sum()) - np.repeat(block.cumsum() - block, block)
    owner = np.repeat(np.arange(counts.size), block)
    src = offsets[owner] + np.minimum(np.maximum(local - radius, 0), counts[owner] - 1)
    padded = points[src]
    out = np.empty_like(points)
    starts = block.cumsum() - block  # output k of a "valid" convolution covers padded[k : k + 2r + 1]
    take = np.repeat(starts, counts) + (np.arange(points.shape[0]) - np.repeat(offsets[:-1], counts))
    for axis in range(points.shape[1]):
        out[:, axis] = np.convolve(padded[:, axis], kernel[::-1], mode="valid")[take]
    return out


def resample_ragged(
    points: Float64Array, offsets: Int64Array, spacing: float
) -> tuple[Float64Array, Int64Array, Float64Array, Float64Array]:
    """Resample many polylines of different lengths to (nearly) uniform spacing, vectorised.

    Returns:
        ``(new_points, new_offsets, cum, step)``: the resampled (Q, 2) points and (C + 1,)
        offsets, the (P,) arc length of every input point along its own polyline, and the (C,)
        actual spacing of each output polyline (so input arc length ``a`` maps to output point
        ``round(a / step)``).
    """
    counts = np.diff(offsets)
    owner = np.repeat(np.arange(counts.size), counts)
    seg = np.zeros(points.shape[0])
    seg[1:] = np.sqrt((np.diff(points, axis=0) ** 2).sum(axis=1))
    seg[offsets[:-1]] = 0.0
    cum = seg.cumsum()
    cum -= cum[offsets[:-1]][owner]
    total = cum[offsets[1:] - 1]
    n_new = np.maximum(np.ceil(total / spacing).astype(np.int64) + 1, 2)
    new_off = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(n_new, out=new_off[1:])
    new_owner = np.repeat(np.arange(counts.size), n_new)
    step = total / (n_new - 1)
    target = (np.arange(new_off[-1]) - new_off[:-1][new_owner]) * step[new_owner]
    base = np.cumsum(np.concatenate([[0.0], total[:-1] + 1.0]))
    pos = np.searchsorted(cum + base[owner], target + base[new_owner], side="right") - 1
    pos = np.minimum(np.maximum(pos, offsets[:-1][new_owner]), offsets[1:][new_owner] - 2)
    s0, s1 = cum[pos], cum[pos + 1]
    w = np.minimum(np.maximum((target - s0) / np.maximum(s1 - s0, 1e-12), 0.0), 1.0)
    new_points = points[pos] * (1.0 - w)[:, None] + points[pos + 1] * w[:, None]
    return new_points, new_off, cum, step


def frame_points(
    ref: Float64Array, ref_heading: Float64Array, step: float, u: Float64Array, offset: Float64Array
) -> Float64Array:
    """Points given by arc length ``u`` along a reference curve and a left ``offset``.

    Beyond either end the reference is extended along its end tangent, so junction features
    can be placed just past a road's end.

    Args:
        ref: (N, 2) reference points sampled every ``step`` metres.
        ref_heading: (N,) reference headings, rad.
        step: sample spacing of ``ref``, m.
        u: (M,) arc-length positions, m (may be negative or past the end).
        offset: (M,) signed offsets, m (positive = left of the reference direction).

    Returns:
        (M, 2) points.
    """
    n = ref.shape[0]
    x = np.asarray(u, dtype=np.float64) / step
    i = np.minimum(np.maximum(np.floor(x).astype(np.int64), 0), n - 2)
    w = x - i
    base = ref[i] * (1.0 - w)[:, None] + ref[i + 1] * w[:, None]
    h0, h1 = ref_heading[i], ref_heading[i + 1]
    theta = h0 + w * wrap_angle(h1 - h0)
    theta[x < 0] = ref_heading[0]
    theta[x > n - 1] = ref_heading[-1]
    return base + left_normal(theta) * np.asarray(offset, dtype=np.float64)[:, None]


def rectangle(center: Float64Array, heading: float, length: float, width: float) -> Float64Array:
    """(4, 2) corners of an oriented rectangle, counter-clockwise."""
    ax = unit(heading) * (0.5 * length)
    ay = left_normal(np.float64(heading)) * (0.5 * width)
    return np.stack([center - ax - ay, center + ax - ay, center + ax + ay, center - ax + ay])
