"""Geometry helpers against independent computations (np.polyfit, np.gradient, matplotlib paths)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from longcomp_bench.features.geometry import (
    fill_gaps,
    finite_difference,
    point_to_polygons,
    polygon_distance,
    second_difference,
    series_stats,
    to_frame,
    wrap_angle,
)


def test_wrap_and_frame():
    np.testing.assert_allclose(
        wrap_angle(np.array([0.0, 3 * np.pi / 2, -3 * np.pi / 2, 7.0])),
        [0.0, -np.pi / 2, np.pi / 2, 7.0 - 2 * np.pi],
    )
    local = to_frame(np.array([[1.0, 1.0]]), np.array([1.0, 0.0]), np.pi / 2)
    np.testing.assert_allclose(local, [[1.0, 0.0]], atol=1e-12)


def test_fill_gaps_interpolates_inside_span_only():
    valid = np.array([[False, True, False, False, True, False]])
    pos = np.zeros((1, 6, 2))
    pos[0, 1] = [0.0, 0.0]
    pos[0, 4] = [3.0, 6.0]
    heading = np.zeros((1, 6))
    heading[0, 1] = np.pi - 0.1
    heading[0, 4] = -np.pi + 0.2  # the short way round crosses +-pi
    filled, head, span = fill_gaps(pos, heading, valid)
    assert span.tolist() == [[False, True, True, True, True, False]]
    np.testing.assert_allclose(filled[0, 1:5], [[0, 0], [1, 2], [2, 4], [3, 6]])
    np.testing.assert_allclose(wrap_angle(head[0, 2] - (np.pi - 0.1)), 0.1, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(head[0, 3] - (np.pi - 0.1)), 0.2, atol=1e-12)


def test_finite_difference_matches_gradient():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 11))
    valid = np.ones((4, 11), dtype=bool)
    valid[1, :3] = False
    valid[2, 7:] = False
    valid[3, :10] = False
    d, dv = finite_difference(x, valid, 0.1)
    for a in range(3):
        idx = np.flatnonzero(valid[a])
        np.testing.assert_allclose(d[a, idx], np.gradient(x[a, idx], 0.1), atol=1e-12)
        assert dv[a].tolist() == valid[a].tolist()
    assert not dv[3].any()  # a single valid step has no derivative


def test_finite_difference_angular_wraps():
    head = np.array([[np.pi - 0.05, -np.pi + 0.05, -np.pi + 0.15]])
    d, _ = finite_difference(head, np.ones((1, 3), dtype=bool), 0.1, angular=True)
    np.testing.assert_allclose(d, [[1.0, 1.0, 1.0]], atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_series_stats_match_numpy(seed: int):
    rng = np.random.default_rng(seed)
    values = rng.normal(size=(5, 11)) * 10
    valid = rng.random((5, 11)) > 0.3
    stats = series_stats(np.where(valid, values, np.nan), valid, 0.1)
    t = np.arange(11) * 0.1
    for a in range(5):
        v = values[a, valid[a]]
        if v.size == 0:
            np.testing.assert_array_equal(stats[a], 0.0)
            continue
        slope = np.polyfit(t[valid[a]], v, 1)[0] if v.size >= 2 else 0.0
        np.testing.assert_allclose(stats[a], [v.mean(), v.std(), v.min(), v.max(), slope], atol=1e-9)


def test_point_to_polygons_against_matplotlib():
    rng = np.random.default_rng(3)
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    quad = np.array([[10.0, 10.0], [12.0, 10.0], [12.0, 14.0], [10.0, 14.0]])
    vertices = np.zeros((2, 4, 2))
    vertices[0, :3] = tri
    vertices[1] = quad
    vertex_valid = np.array([[True, True, True, False], [True] * 4])
    points = rng.uniform(-3, 15, size=(500, 2))
    dist, closest = point_to_polygons(points, vertices, vertex_valid)
    for p, poly in enumerate((tri, quad)):
        inside = MplPath(poly).contains_points(points)
        edges = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
        for q in range(points.shape[0]):
            if inside[q]:
                assert dist[q, p] == 0.0
                np.testing.assert_allclose(closest[q, p], points[q])
                continue
            best = min(_segment_distance(points[q], a, b) for a, b in edges)
            assert abs(dist[q, p] - best) < 1e-9
            assert abs(np.linalg.norm(closest[q, p] - points[q]) - best) < 1e-9


def test_polygon_distances_alone_equal_those_with_the_closest_points():
    rng = np.random.default_rng(4)
    vertices = rng.uniform(-5, 5, size=(3, 6, 2))
    vertex_valid = np.array([[True] * 6, [True] * 4 + [False] * 2, [True] * 2 + [False] * 4])
    points = rng.uniform(-8, 8, size=(2, 40, 1, 2))  # broadcast against (3, V, 2) as the device history does
    with_points, closest = polygon_distance(points, vertices, vertex_valid)
    alone, none = polygon_distance(points, vertices, vertex_valid, closest=False)
    assert none is None and closest is not None
    np.testing.assert_array_equal(alone, with_points)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ts = np.linspace(0.0, 1.0, 20001)
    seg = a[None] + ts[:, None] * (b - a)[None]
    coarse = np.linalg.norm(seg - p, axis=1)
    # Refine exactly around the sampled minimum: distance to the infinite line, clamped.
    t = float(np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1))
    exact = float(np.linalg.norm(a + t * (b - a) - p))
    assert exact <= coarse.min() + 1e-9
    return exact


def test_second_difference_is_exact_on_quadratics():
    t = np.arange(11) * 0.1
    x = (3.0 - 2.0 * t + 1.5 * t**2)[None].repeat(3, axis=0)
    valid = np.ones((3, 11), dtype=bool)
    valid[1, :6] = False  # a run of 5 steps
    valid[2, :9] = False  # a run of 2 steps: no second derivative
    acc, ok = second_difference(x, valid, 0.1)
    np.testing.assert_allclose(acc[0], 3.0, atol=1e-9)
    np.testing.assert_allclose(acc[1, 6:], 3.0, atol=1e-9)
    assert ok[0].all() and ok[1].tolist() == valid[1].tolist() and not ok[2].any()
