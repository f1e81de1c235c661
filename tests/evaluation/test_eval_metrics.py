"""The per-agent metric kernel against hand-computed cases, a plain loop and Argoverse 2's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from longcomp_bench.evaluation.metrics import agent_metrics


def _agent(n: int = 1, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    future = rng.uniform(-3000, 3000, size=(n, 1, 2)) + np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1)
    valid = np.ones((n, 80), dtype=bool)
    traj = np.repeat(future[:, None], 6, axis=1).astype(np.float32)
    prob = np.full((n, 6), 1 / 6)
    return traj, prob, future, valid


def _loop_metrics(traj, prob, future, valid, threshold=2.0):
    """The definitions, one agent and one mode at a time, in Python floats."""
    out = []
    for i in range(len(traj)):
        steps = [t for t in range(80) if valid[i, t]]
        if not steps:
            out.append([math.nan] * 4)
            continue
        last = steps[-1]
        ades, fdes = [], []
        for k in range(traj.shape[1]):
            d = [
                math.hypot(
                    float(traj[i, k, t, 0]) - future[i, t, 0], float(traj[i, k, t, 1]) - future[i, t, 1]
                )
                for t in steps
            ]
            ades.append(math.fsum(d) / len(d))
            fdes.append(d[-1])
            assert steps[-1] == last
        best = min(range(len(fdes)), key=lambda k: (fdes[k], k))
        min_fde = fdes[best]
        out.append(
            [min(ades), min_fde, min_fde + (1 - float(prob[i, best])) ** 2, float(min_fde > threshold)]
        )
    return np.array(out)


def test_perfect_prediction_scores_zero():
    traj, prob, future, valid = _agent(3)
    traj = np.repeat(future[:, None], 6, axis=1)  # float64: exact
    values = agent_metrics(traj, prob, future, valid).values
    np.testing.assert_array_equal(values[:, :2], 0.0)
    np.testing.assert_allclose(values[:, 2], (1 - 1 / 6) ** 2)
    np.testing.assert_array_equal(values[:, 3], 0.0)


def test_one_exact_mode_with_p_half_gives_brier_quarter():
    traj, prob, future, valid = _agent(1)
    traj = np.repeat(future[:, None], 6, axis=1) + 50.0
    traj[0, 3] = future[0]
    prob = np.array([[0.1, 0.1, 0.1, 0.5, 0.1, 0.1]])
    values = agent_metrics(traj, prob, future, valid).values[0]
    assert values[0] == 0.0 and values[1] == 0.0
    assert values[2] == pytest.approx(0.25, abs=1e-15)
    assert values[3] == 0.0


def test_constant_offset_gives_ade_equal_fde_equal_offset():
    traj, prob, future, valid = _agent(1)
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, :, 0] += 3.0
    traj[0, :, :, 1] += 4.0  # 5 m everywhere
    traj[0, 2] += 1.0  # a worse mode does not win the min
    values = agent_metrics(traj, np.array([[0, 0, 0.2, 0.8, 0, 0]]), future, valid).values[0]
    assert values[0] == pytest.approx(5.0, abs=1e-12)
    assert values[1] == pytest.approx(5.0, abs=1e-12)
    assert values[2] == pytest.approx(5.0 + 1.0, abs=1e-12)  # first tied mode (p = 0) is the min-FDE mode
    assert values[3] == 1.0


def test_fde_uses_last_valid_step_and_ade_only_valid_steps():
    _, prob, future, valid = _agent(1)
    valid[0, 60:] = False
    valid[0, 10:20] = False
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, 59, 0] += 7.0  # the last valid step (index 59)
    traj[0, :, 70:, :] += 1000.0  # invalid steps never count
    traj[0, :, 15, 1] += 1000.0
    values = agent_metrics(traj, prob, future, valid).values[0]
    assert values[1] == pytest.approx(7.0, abs=1e-12)
    assert values[0] == pytest.approx(7.0 / 50, abs=1e-12)  # 50 valid steps, one off by 7 m


def test_miss_threshold_is_strict():
    traj, prob, future, valid = _agent(2)
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, 79, 0] += 2.0
    traj[1, :, 79, 0] += 2.0 + 1e-6
    values = agent_metrics(traj, prob, future, valid).values
    assert values[0, 3] == 0.0 and values[1, 3] == 1.0


def test_agent_without_valid_future_is_nan():
    traj, prob, future, valid = _agent(2)
    valid[1] = False
    values = agent_metrics(traj, prob, future, valid).values
    assert np.isfinite(values[0]).all()
    assert np.isnan(values[1]).all()


def test_non_finite_predictions_are_flagged_even_at_invalid_steps():
    traj, prob, future, valid = _agent(4)
    valid[:, 70:] = False
    traj[1, 2, 5, 0] = np.nan
    traj[2, 0, 75, 1] = np.inf  # at an invalid step
    traj[3, 5, 0, 0] = -np.inf
    finite = agent_metrics(traj, prob, future, valid).finite
    np.testing.assert_array_equal(finite, [True, False, False, False])


def test_matches_independent_loop_on_random_agents():
    rng = np.random.default_rng(3)
    n = 40
    future = rng.uniform(-2000, 2000, size=(n, 1, 2)) + np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1)
    valid = rng.random((n, 80)) > 0.3
    valid[0] = False
    valid[1, :] = False
    valid[1, 0] = True  # a single valid step
    traj = (future[:, None] + rng.normal(0, 3, size=(n, 6, 80, 2))).astype(np.float32)
    prob = rng.dirichlet(np.ones(6), size=n)
    got = agent_metrics(traj, prob, future, valid, block_agents=7).values
    np.testing.assert_allclose(got, _loop_metrics(traj, prob, future, valid), rtol=1e-12, atol=1e-9)


def test_matches_argoverse2_formulas_on_fully_valid_agents():
    """AV2: ADE = mean_t ||x - y||, FDE = ||x_T - y_T||, brier-FDE = FDE + (1 - p)^2 of the min-FDE mode."""
    rng = np.random.default_rng(5)
    n = 25
    future = np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1) + 100.0
    valid = np.ones((n, 80), dtype=bool)
    traj = future[:, None] + rng.normal(0, 2, size=(n, 6, 80, 2))
    prob = rng.dirichlet(np.ones(6), size=n)
    errors = np.linalg.norm(traj - future[:, None], axis=-1)  # (n, 6, 80)
    ade = errors.mean(axis=-1)
    fde = errors[..., -1]
    best = fde.argmin(axis=1)
    brier_fde = fde + (1.0 - prob) ** 2
    got = agent_metrics(traj, prob, future, valid).values
    np.testing.assert_allclose(got[:, 0], ade.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], fde.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(got[:, 2], brier_fde[np.arange(n), best], rtol=1e-12)
    np.testing.assert_array_equal(got[:, 3], fde.min(axis=1) > 2.0)


def test_values_do_not_depend_on_block_size_or_threads():
    rng = np.random.default_rng(9)
    n = 301
    future = rng.uniform(-5000, 5000, size=(n, 80, 2))
    valid = rng.random((n, 80)) > 0.2
    traj = (future[:, None] + rng.normal(0, 4, size=(n, 6, 80, 2))).astype(np.float32)
    prob = rng.dirichlet(np.ones(6), size=n)
    reference = agent_metrics(traj, prob, future, valid).values
    for block, threads in ((1, 1), (64, 2), (1000, 1), (17, 3)):
        np.testing.assert_array_equal(
            agent_metrics(traj, prob, future, valid, block_agents=block, threads=threads).values, reference
        )
    # One agent alone gives the same values as inside a batch.
    np.testing.assert_array_equal(
        agent_metrics(traj[5:6], prob[5:6], future[5:6], valid[5:6]).values, reference[5:6]
    )
