"""The kernel's geometry against independent computation (loops, complex numbers)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.core.geometry import last_valid_index, rotate, to_frame, to_global, to_local, wrap_angle


def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_direction():
    angles = np.linspace(-20.0, 20.0, 401)
    wrapped = wrap_angle(angles)
    assert np.all(wrapped >= -np.pi) and np.all(wrapped < np.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-12)
    assert float(wrap_angle(np.pi)) == -np.pi  # pi itself maps to -pi: the interval is [-pi, pi)


def test_rotate_matches_complex_multiplication():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(7, 2))
    angle = rng.uniform(-4, 4, size=7)
    expected = (v[:, 0] + 1j * v[:, 1]) * np.exp(1j * angle)
    np.testing.assert_allclose(
        rotate(v, angle), np.stack([expected.real, expected.imag], axis=-1), atol=1e-12
    )


def test_to_frame_and_to_local_agree_and_to_global_inverts_them():
    rng = np.random.default_rng(1)
    points = rng.normal(scale=50.0, size=(5, 3, 2))
    origin = rng.normal(scale=50.0, size=(5, 2))
    heading = rng.uniform(-np.pi, np.pi, size=5)
    local = to_local(points, origin, heading)
    np.testing.assert_allclose(local, to_frame(points, origin[:, None, :], heading[:, None]), atol=1e-9)
    np.testing.assert_allclose(to_global(local, origin, heading), points, atol=1e-9)
    # A point one metre along the heading is (1, 0) in its own frame.
    ahead = origin + np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    np.testing.assert_allclose(
        to_local(ahead[:, None], origin, heading)[:, 0], np.tile([1.0, 0.0], (5, 1)), atol=1e-9
    )


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.lists(st.booleans(), min_size=1, max_size=9), min_size=1, max_size=6).filter(
        lambda rows: len({len(r) for r in rows}) == 1
    )
)
def test_last_valid_index_against_a_loop(rows):
    valid = np.array(rows, dtype=bool)
    expected = [max((i for i, v in enumerate(r) if v), default=-1) for r in rows]
    assert last_valid_index(valid).tolist() == expected
    filled = last_valid_index(valid, missing=valid.shape[1] - 1).tolist()
    assert filled == [e if e >= 0 else valid.shape[1] - 1 for e in expected]


def test_last_valid_index_of_no_steps_and_of_leading_axes():
    assert last_valid_index(np.zeros((3, 0), dtype=bool)).tolist() == [-1, -1, -1]
    valid = np.zeros((2, 2, 4), dtype=bool)
    valid[0, 1, 2] = valid[1, 0, 0] = valid[1, 0, 3] = True
    assert last_valid_index(valid).tolist() == [[-1, 2], [3, -1]]
    assert last_valid_index(valid).dtype == np.int64


def test_wrap_angle_of_a_float():
    assert math.isclose(float(wrap_angle(3 * math.pi)), -math.pi)
