"""Planar geometry every stage shares: angle wrapping, frame transforms, last valid step.

numpy only. Each function works on whole arrays of agents and steps at once.
"""

from __future__ import annotations

import numpy as np

from longcomp_bench.typing import BoolArray, Float64Array, FloatArray, Int64Array


def wrap_angle(angle: FloatArray | float) -> Float64Array:
    """Angles wrapped to [-pi, pi), radians, any shape."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rotate(vectors: FloatArray, angle: FloatArray | float) -> FloatArray:
    """Rotate 2-D vectors counter-clockwise by ``angle``.

    Args:
        vectors: (..., 2) vectors.
        angle: angles in radians, broadcastable to ``vectors.shape[:-1]``.

    Returns:
        (..., 2) rotated vectors.
    """
    c = np.cos(angle)
    s = np.sin(angle)
    x = vectors[..., 0]
    y = vectors[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def to_frame(points: FloatArray, origin: FloatArray, heading: FloatArray | float) -> FloatArray:
    """Express points in the frame at ``origin`` whose +x axis points along ``heading`` (broadcasting).

    Args:
        points: (..., 2) positions in metres.
        origin: (..., 2) frame origins, broadcastable to ``points``.
        heading: frame headings in radians, broadcastable to ``points.shape[:-1]``.

    Returns:
        (..., 2) longitudinal and lateral coordinates (lateral positive to the left), metres.
    """
    return rotate(points - origin, -np.asarray(heading))


def to_local(xy: FloatArray, origin: FloatArray, heading: FloatArray) -> Float64Array:
    """Express global points in one frame per row, centred at ``origin`` with x along ``heading``.

    Unlike ``to_frame``, the frame of row ``i`` applies to every point of ``xy[i]`` whatever the
    number of middle axes.

    Args:
        xy: (N, ..., 2) global points in metres.
        origin: (N, 2) frame origins in metres.
        heading: (N,) frame headings in radians.

    Returns:
        (N, ..., 2) local coordinates in metres (float64).
    """
    xy = np.asarray(xy, dtype=np.float64)
    extra = (1,) * (xy.ndim - 2)
    d = xy - np.asarray(origin, np.float64).reshape(len(origin), *extra, 2)
    c = np.cos(heading).reshape(len(heading), *extra)
    s = np.sin(heading).reshape(len(heading), *extra)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_global(xy: FloatArray, origin: FloatArray, heading: FloatArray) -> Float64Array:
    """Inverse of ``to_local``: (N, ..., 2) local points -> (N, ..., 2) global points in metres."""
    xy = np.asarray(xy, dtype=np.float64)
    extra = (1,) * (xy.ndim - 2)
    c = np.cos(heading).reshape(len(heading), *extra)
    s = np.sin(heading).reshape(len(heading), *extra)
    rotated = np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)
    return rotated + np.asarray(origin, np.float64).reshape(len(origin), *extra, 2)


def last_valid_index(valid: BoolArray, missing: int = -1) -> Int64Array:
    """Index of the last True along the last axis of ``valid``, for every row at once.

    Args:
        valid: (..., T) validity of each step.
        missing: the index given to rows without any valid step.

    Returns:
        (...,) int64 indices in [0, T), ``missing`` where a row has no valid step.
    """
    valid = np.asarray(valid, dtype=bool)
    num_steps = valid.shape[-1]
    if num_steps == 0:
        return np.full(valid.shape[:-1], missing, dtype=np.int64)
    rev = np.argmax(valid[..., ::-1], axis=-1)
    return np.where(valid.any(axis=-1), num_steps - 1 - rev, missing).astype(np.int64)
