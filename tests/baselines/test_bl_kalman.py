"""The six-mode Kalman baseline against per-agent filterpy runs and kinematic facts."""

from __future__ import annotations

import numpy as np
import pytest
from bl_scenes import focal_keys, make_scenario
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from longcomp_bench.baselines.common import InMemoryScenarios, track_rows
from longcomp_bench.baselines.kalman import (
    KalmanBaseline,
    KalmanConfig,
    filter_states,
    kalman_forecast,
    rollout,
)
from longcomp_bench.errors import ConfigError


def _reference_filter(xy, vel, valid, config):
    """One filterpy filter per agent with a vector state, the textbook way."""
    out = []
    for a in range(len(xy)):
        steps = np.flatnonzero(valid[a])
        kf = KalmanFilter(dim_x=4, dim_z=4)
        kf.F = np.array([[1, 0, 0.1, 0], [0, 1, 0, 0.1], [0, 0, 1, 0], [0, 0, 0, 1]])
        kf.H = np.eye(4)
        r = np.array([config.position_std_m] * 2 + [config.velocity_std_mps] * 2) ** 2
        kf.R = np.diag(r)
        kf.P = np.diag(r)
        kf.Q = Q_discrete_white_noise(
            2, dt=0.1, var=config.accel_noise_mps2**2, block_size=2, order_by_dim=False
        )
        kf.x = np.concatenate([xy[a, steps[0]], vel[a, steps[0]]])
        for t in range(steps[0] + 1, xy.shape[1]):
            kf.predict()
            if valid[a, t]:
                kf.update(np.concatenate([xy[a, t], vel[a, t]]))
        out.append(kf.x.copy())
    return np.array(out)


def test_vectorized_filter_matches_per_agent_filterpy():
    rng = np.random.default_rng(0)
    n = 40
    xy = np.cumsum(rng.normal(0, 0.5, (n, 11, 2)), axis=1) + rng.uniform(-5e3, 5e3, (n, 1, 2))
    vel = rng.normal(0, 3, (n, 11, 2))
    valid = rng.random((n, 11)) > 0.3
    valid[:, 0] |= ~valid.any(axis=1)
    config = KalmanConfig()
    pos, v = filter_states(xy, vel, valid, config)
    ref = _reference_filter(xy, vel, valid, config)
    np.testing.assert_allclose(pos, ref[:, :2], atol=1e-6)
    np.testing.assert_allclose(v, ref[:, 2:], atol=1e-6)


def test_constant_velocity_mode_is_exact_on_constant_velocity_agents():
    scenarios = [make_scenario(i, constant_velocity=True) for i in range(2)]
    sid, tid = focal_keys(scenarios)
    preds = KalmanBaseline().predict(InMemoryScenarios(tuple(scenarios)), sid, tid)
    for k, (s, t) in enumerate(zip(sid, tid)):
        scenario = next(x for x in scenarios if x.scenario_id == s)
        row = int(track_rows(scenario, np.array([t]))[0])
        np.testing.assert_allclose(
            preds.trajectories[k, 0], scenario.tracks.position[row, 11:91, :2], atol=5e-3
        )
    np.testing.assert_allclose(preds.probabilities.sum(axis=1), 1.0, atol=1e-6)


def test_probabilities_decrease_with_deviation():
    config = KalmanConfig()
    modes = np.asarray(config.modes)
    deviation = np.hypot(modes[:, 0] / config.accel_scale_mps2, modes[:, 1] / config.yaw_rate_scale_radps)
    p = config.mode_probabilities()
    assert p.sum() == pytest.approx(1.0)
    order = np.argsort(deviation, kind="stable")
    assert np.all(np.diff(p[order]) <= 1e-12)
    assert np.argmax(p) == 0  # constant velocity is the most likely mode


def test_turning_mode_follows_a_circle_and_braking_stops():
    start = np.array([[10.0, -4.0]])
    velocity = np.array([[0.0, 5.0]])
    modes = np.array([[0.0, 0.25], [-2.5, 0.0]])
    traj = rollout(start, velocity, np.array([np.pi / 2]), modes)
    radius = 5.0 / 0.25
    centre = start[0] + np.array([-radius, 0.0])  # heading +y, turning left
    np.testing.assert_allclose(np.linalg.norm(traj[0, 0] - centre, axis=1), radius, rtol=1e-3)
    stop = traj[0, 1]
    np.testing.assert_allclose(stop[-1], start[0] + [0.0, 5.0**2 / (2 * 2.5)], atol=1e-6)


def test_translation_equivariance():
    scenario = make_scenario(3)
    sid, tid = focal_keys([scenario])
    from longcomp_bench.baselines.common import extract_focal

    agents = extract_focal(scenario, tid)
    shift = np.array([12345.0, -6789.0])
    a, pa = kalman_forecast(
        agents.history_xy, agents.history_velocity, agents.history_heading, agents.history_valid
    )
    b, pb = kalman_forecast(
        agents.history_xy + shift, agents.history_velocity, agents.history_heading, agents.history_valid
    )
    np.testing.assert_allclose(b - shift, a, atol=5e-3)
    np.testing.assert_array_equal(pa, pb)


def test_config_checks():
    with pytest.raises(ConfigError, match="6"):
        KalmanConfig(modes=((0.0, 0.0),))
    with pytest.raises(ConfigError):
        KalmanConfig(position_std_m=0.0)
