"""Curve helpers of the map builder, against straightforward references."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter1d

from longcomp_bench.synth.geometry import (
    arc_length,
    frame_points,
    heading_profile,
    hermite,
    integrate_heading,
    resample_many,
    resample_ragged,
    smooth_ragged,
    wrap_angle,
)


def test_heading_profile_and_arc_length() -> None:
    theta = heading_profile(100.0, 0.5, 0.3, np.array([[20.0, 60.0, np.pi / 2]]))
    assert theta.shape == (201,)
    assert np.isclose(theta[0], 0.3) and np.isclose(theta[-1], 0.3 + np.pi / 2)
    pts = integrate_heading(np.array([5.0, -2.0]), theta, 0.5)
    assert np.allclose(pts[0], [5.0, -2.0])
    assert np.isclose(arc_length(pts)[-1], 100.0, atol=1e-3)
    # A quarter turn over 40 m of arc is a circle of radius 40 / (pi / 2).
    arc = pts[40:121]
    chord = np.linalg.norm(arc[-1] - arc[0])
    assert np.isclose(chord, np.sqrt(2) * 40 / (np.pi / 2), rtol=1e-3)


def test_frame_points_offsets_and_extrapolation() -> None:
    theta = heading_profile(50.0, 0.5, 0.0, np.zeros((0, 3)))
    ref = integrate_heading(np.zeros(2), theta, 0.5)
    pts = frame_points(ref, theta, 0.5, np.array([10.0, -5.0, 60.0]), np.array([2.0, -1.0, 0.0]))
    assert np.allclose(pts, [[10.0, 2.0], [-5.0, -1.0], [60.0, 0.0]])


def test_hermite_end_points_and_tangents() -> None:
    p0, p1 = np.array([[0.0, 0.0]]), np.array([[10.0, 10.0]])
    d0, d1 = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    curve = hermite(p0, d0, p1, d1, np.array([14.0]), 64)[0]
    assert np.allclose(curve[0], p0[0]) and np.allclose(curve[-1], p1[0])
    start = np.arctan2(*(curve[1] - curve[0])[::-1])
    end = np.arctan2(*(curve[-1] - curve[-2])[::-1])
    assert abs(wrap_angle(start)) < 0.05 and abs(wrap_angle(end - np.pi / 2)) < 0.05


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=3, max_value=60), min_size=1, max_size=6), st.integers(0, 10_000))
def test_ragged_helpers_match_per_polyline_references(lengths: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    parts = [np.cumsum(rng.normal(size=(n, 2)), axis=0) for n in lengths]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    flat = np.concatenate(parts)
    sigma = 2.0
    smooth = smooth_ragged(flat, offsets, sigma)
    radius = int(3 * sigma) + 1
    for c, part in enumerate(parts):
        ref = gaussian_filter1d(part, sigma, axis=0, mode="nearest", truncate=radius / sigma)
        assert np.allclose(smooth[offsets[c] : offsets[c + 1]], ref, atol=1e-9)
    even, new_off, cum, step = resample_ragged(flat, offsets, 0.5)
    for c, part in enumerate(parts):
        one, _ = resample_many(part[None], 0.5)
        assert np.allclose(even[new_off[c] : new_off[c + 1]], one, atol=1e-9)
        assert np.allclose(cum[offsets[c] : offsets[c + 1]], arc_length(part))
        gaps = np.linalg.norm(np.diff(one, axis=0), axis=1)
        assert gaps.max() <= step[c] + 1e-9
