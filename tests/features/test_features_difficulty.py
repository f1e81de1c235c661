"""Kalman difficulty: vectorized filter vs a per-agent loop and filterpy; -1 rules; classes."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.features.difficulty import difficulty_class, kalman_difficulty, kalman_mean

Q = 1e-5
R = 1e-4
HORIZONS = (20, 40, 60)


def reference_loop(history, history_valid, future, future_valid):
    """The algorithm as written in the reference sheet, one agent and one axis at a time."""
    out = np.full((history.shape[0], 3), -1.0)
    for a in range(history.shape[0]):
        run = []
        for t in range(history.shape[1] - 1, -1, -1):
            if not history_valid[a, t]:
                break
            run.append(t)
        run = run[::-1]
        if len(run) < 2:
            continue
        pts = history[a, run]
        v = np.mean(np.diff(pts, axis=0), axis=0)
        state = []
        for axis in range(2):
            x, p, pv = pts[0, axis], 1.0, 1.0
            for z in pts[1:, axis]:
                x += v[axis]
                p = p + pv + Q
                pv = pv + Q
                k = p / (p + R)
                x += k * (z - x)
                p -= k * p
                kv = pv / (pv + R)
                pv -= kv * pv
            state.append(x)
        valid_idx = np.flatnonzero(future_valid[a])
        last = valid_idx[-1] if valid_idx.size else -1
        for j, h in enumerate(HORIZONS):
            if last < h - 1 or not future_valid[a, h - 1]:
                break
            forecast = np.array(state) + v * h
            out[a, j] = np.linalg.norm(forecast - future[a, h - 1])
    return out


def filterpy_forecast(points: np.ndarray, horizon: int) -> np.ndarray:
    """The same filter expressed with filterpy: per axis, a 1-D state, control input v, Q = Pv + Q."""
    v = np.mean(np.diff(points, axis=0), axis=0)
    result = []
    for axis in range(2):
        kf = KalmanFilter(dim_x=1, dim_z=1)
        kf.x = np.array([[points[0, axis]]])
        kf.P = np.array([[1.0]])
        kf.F = np.array([[1.0]])
        kf.B = np.array([[1.0]])
        kf.H = np.array([[1.0]])
        kf.R = np.array([[R]])
        pv = 1.0
        for z in points[1:, axis]:
            kf.Q = np.array([[pv + Q]])
            kf.predict(u=np.array([[v[axis]]]))
            kf.update(np.array([[z]]))
            pv = pv + Q
            pv -= pv / (pv + R) * pv
        result.append(kf.x[0, 0] + v[axis] * horizon)
    return np.array(result)


def random_agents(
    rng: np.random.Generator, n: int, t_hist: int = 11, t_fut: int = 80, p_invalid: float = 0.1
):
    start = rng.uniform(-5000, 5000, size=(n, 1, 2))
    vel = rng.normal(0, 8, size=(n, 1, 2))
    acc = rng.normal(0, 1, size=(n, 1, 2))
    t = (np.arange(t_hist + t_fut) * 0.1)[None, :, None]
    traj = start + vel * t + 0.5 * acc * t**2 + rng.normal(0, 0.05, size=(n, t_hist + t_fut, 2))
    valid = rng.random((n, t_hist + t_fut)) > p_invalid
    return traj[:, :t_hist], valid[:, :t_hist], traj[:, t_hist:], valid[:, t_hist:]


def test_matches_per_agent_loop():
    rng = np.random.default_rng(0)
    hist, hv, fut, fv = random_agents(rng, 400)
    got = kalman_difficulty(hist, hv, fut, fv)
    want = reference_loop(hist, hv, fut, fv)
    assert got.shape == (400, 3)
    np.testing.assert_array_equal(got < 0, want < 0)
    np.testing.assert_allclose(got, want, atol=1e-3, rtol=0)
    assert (got >= 0).sum() > 200  # the random masks leave plenty of defined values


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), p_invalid=st.floats(0.0, 0.6))
def test_matches_loop_property(seed: int, p_invalid: float):
    rng = np.random.default_rng(seed)
    hist, hv, fut, fv = random_agents(rng, 16, p_invalid=p_invalid)
    np.testing.assert_allclose(
        kalman_difficulty(hist, hv, fut, fv), reference_loop(hist, hv, fut, fv), atol=1e-3, rtol=0
    )


def test_matches_filterpy():
    rng = np.random.default_rng(1)
    hist, _, fut, _ = random_agents(rng, 20, p_invalid=0.0)
    hv = np.ones(hist.shape[:2], dtype=bool)
    hv[:, :3] = False  # trailing run of 8 steps
    fv = np.ones(fut.shape[:2], dtype=bool)
    got = kalman_difficulty(hist, hv, fut, fv)
    for a in range(20):
        for j, h in enumerate(HORIZONS):
            forecast = filterpy_forecast(hist[a, 3:], h)
            assert got[a, j] == pytest.approx(np.linalg.norm(forecast - fut[a, h - 1]), abs=1e-3)


def test_constant_velocity_is_exact():
    t = np.arange(91) * 0.1
    traj = np.stack([3.0 + 12.0 * t, -2.0 + 1.5 * t], axis=-1)[None]
    got = kalman_difficulty(traj[:, :11], np.ones((1, 11), bool), traj[:, 11:], np.ones((1, 80), bool))
    np.testing.assert_allclose(got, 0.0, atol=1e-6)


def test_undefined_cases_are_minus_one_and_nested():
    t = np.arange(91) * 0.1
    traj = np.stack([10.0 * t, 0 * t], axis=-1)
    hist = np.repeat(traj[None, :11], 5, axis=0)
    fut = np.repeat(traj[None, 11:], 5, axis=0)
    hv = np.ones((5, 11), dtype=bool)
    fv = np.ones((5, 80), dtype=bool)
    hv[0, 9] = True
    hv[0, :10] = False  # run of 1 step -> all undefined
    fv[1, 30:] = False  # last valid future index 29 -> only 2 s
    fv[2, 19] = False  # no ground truth at 2 s -> nothing (nested), although 4 s and 6 s exist
    fv[3, 59] = False  # no 6 s
    hv[4, 10] = False  # not valid now: the trailing run is empty
    got = kalman_difficulty(hist, hv, fut, fv)
    np.testing.assert_array_equal(got[0], [-1, -1, -1])
    assert got[1, 0] >= 0 and got[1, 1] == -1 and got[1, 2] == -1
    np.testing.assert_array_equal(got[2], [-1, -1, -1])
    assert (got[3, :2] >= 0).all() and got[3, 2] == -1
    np.testing.assert_array_equal(got[4], [-1, -1, -1])


def test_short_future_and_empty_inputs():
    hist = np.zeros((2, 11, 2))
    hist[:, :, 0] = np.arange(11)
    got = kalman_difficulty(hist, np.ones((2, 11), bool), np.zeros((2, 30, 2)), np.ones((2, 30), bool))
    assert (got[:, 0] >= 0).all() and (got[:, 1:] == -1).all()
    assert kalman_difficulty(
        np.zeros((0, 11, 2)), np.zeros((0, 11), bool), np.zeros((0, 80, 2)), np.zeros((0, 80), bool)
    ).shape == (0, 3)
    assert (
        kalman_difficulty(
            np.zeros((3, 0, 2)), np.zeros((3, 0), bool), np.zeros((3, 80, 2)), np.ones((3, 80), bool)
        )
        == -1
    ).all()
    assert (
        kalman_difficulty(hist, np.ones((2, 11), bool), np.zeros((2, 0, 2)), np.zeros((2, 0), bool)) == -1
    ).all()


def test_translation_invariant():
    rng = np.random.default_rng(2)
    hist, hv, fut, fv = random_agents(rng, 50)
    shift = np.array([1234.5, -987.25])
    np.testing.assert_allclose(
        kalman_difficulty(hist + shift, hv, fut + shift, fv), kalman_difficulty(hist, hv, fut, fv), atol=1e-6
    )


def test_mean_and_class():
    kalman = np.array(
        [[1.0, 2.0, 3.0], [10.0, -1, -1], [-1, -1, -1], [20, 40, 59.999], [20, 40, 60.0], [5, 10, 30.0]]
    )
    np.testing.assert_allclose(kalman_mean(kalman), [2.0, 10.0, -1.0, (20 + 40 + 59.999) / 3, 40.0, 15.0])
    assert difficulty_class(kalman).tolist() == ["easy", "none", "none", "medium", "hard", "medium"]
