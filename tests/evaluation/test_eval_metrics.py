"""The per-agent metric kernel against hand-computed cases, a plain loop and Argoverse 2's formulas."""

from __future__ import annotations

import importlib.util
import logging
import math

import numpy as np
import pytest

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation import metrics
from longcomp_bench.evaluation.metrics import agent_metrics

HAS_NUMBA = importlib.util.find_spec("numba") is not None
KERNEL_PARAMS = [
    pytest.param("compiled", marks=pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed")),
    "numpy",
]


@pytest.fixture(params=KERNEL_PARAMS)
def kernel(request):
    """Each metric kernel in turn (the compiled one only where numba is installed)."""
    return request.param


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


def test_perfect_prediction_scores_zero(kernel):
    traj, prob, future, valid = _agent(3)
    traj = np.repeat(future[:, None], 6, axis=1)  # float64: exact
    values = agent_metrics(traj, prob, future, valid, kernel=kernel).values
    np.testing.assert_array_equal(values[:, :2], 0.0)
    np.testing.assert_allclose(values[:, 2], (1 - 1 / 6) ** 2)
    np.testing.assert_array_equal(values[:, 3], 0.0)


def test_one_exact_mode_with_p_half_gives_brier_quarter(kernel):
    traj, prob, future, valid = _agent(1)
    traj = np.repeat(future[:, None], 6, axis=1) + 50.0
    traj[0, 3] = future[0]
    prob = np.array([[0.1, 0.1, 0.1, 0.5, 0.1, 0.1]])
    values = agent_metrics(traj, prob, future, valid, kernel=kernel).values[0]
    assert values[0] == 0.0 and values[1] == 0.0
    assert values[2] == pytest.approx(0.25, abs=1e-15)
    assert values[3] == 0.0


def test_constant_offset_gives_ade_equal_fde_equal_offset(kernel):
    traj, prob, future, valid = _agent(1)
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, :, 0] += 3.0
    traj[0, :, :, 1] += 4.0  # 5 m everywhere
    traj[0, 2] += 1.0  # a worse mode does not win the min
    values = agent_metrics(traj, np.array([[0, 0, 0.2, 0.8, 0, 0]]), future, valid, kernel=kernel).values[0]
    assert values[0] == pytest.approx(5.0, abs=1e-12)
    assert values[1] == pytest.approx(5.0, abs=1e-12)
    assert values[2] == pytest.approx(5.0 + 1.0, abs=1e-12)  # first tied mode (p = 0) is the min-FDE mode
    assert values[3] == 1.0


def test_fde_uses_last_valid_step_and_ade_only_valid_steps(kernel):
    _, prob, future, valid = _agent(1)
    valid[0, 60:] = False
    valid[0, 10:20] = False
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, 59, 0] += 7.0  # the last valid step (index 59)
    traj[0, :, 70:, :] += 1000.0  # invalid steps never count
    traj[0, :, 15, 1] += 1000.0
    values = agent_metrics(traj, prob, future, valid, kernel=kernel).values[0]
    assert values[1] == pytest.approx(7.0, abs=1e-12)
    assert values[0] == pytest.approx(7.0 / 50, abs=1e-12)  # 50 valid steps, one off by 7 m


def test_miss_threshold_is_strict(kernel):
    traj, prob, future, valid = _agent(2)
    traj = np.repeat(future[:, None], 6, axis=1)
    traj[0, :, 79, 0] += 2.0
    traj[1, :, 79, 0] += 2.0 + 1e-6
    values = agent_metrics(traj, prob, future, valid, kernel=kernel).values
    assert values[0, 3] == 0.0 and values[1, 3] == 1.0


def test_agent_without_valid_future_is_nan(kernel):
    traj, prob, future, valid = _agent(2)
    valid[1] = False
    values = agent_metrics(traj, prob, future, valid, kernel=kernel).values
    assert np.isfinite(values[0]).all()
    assert np.isnan(values[1]).all()


def test_non_finite_predictions_are_flagged_even_at_invalid_steps(kernel):
    traj, prob, future, valid = _agent(4)
    valid[:, 70:] = False
    traj[1, 2, 5, 0] = np.nan
    traj[2, 0, 75, 1] = np.inf  # at an invalid step
    traj[3, 5, 0, 0] = -np.inf
    finite = agent_metrics(traj, prob, future, valid, kernel=kernel).finite
    np.testing.assert_array_equal(finite, [True, False, False, False])


def test_matches_independent_loop_on_random_agents(kernel):
    rng = np.random.default_rng(3)
    n = 40
    future = rng.uniform(-2000, 2000, size=(n, 1, 2)) + np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1)
    valid = rng.random((n, 80)) > 0.3
    valid[0] = False
    valid[1, :] = False
    valid[1, 0] = True  # a single valid step
    traj = (future[:, None] + rng.normal(0, 3, size=(n, 6, 80, 2))).astype(np.float32)
    prob = rng.dirichlet(np.ones(6), size=n)
    got = agent_metrics(traj, prob, future, valid, block_agents=7, kernel=kernel).values
    np.testing.assert_allclose(got, _loop_metrics(traj, prob, future, valid), rtol=1e-12, atol=1e-9)


def test_matches_argoverse2_formulas_on_fully_valid_agents(kernel):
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
    got = agent_metrics(traj, prob, future, valid, kernel=kernel).values
    np.testing.assert_allclose(got[:, 0], ade.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], fde.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(got[:, 2], brier_fde[np.arange(n), best], rtol=1e-12)
    np.testing.assert_array_equal(got[:, 3], fde.min(axis=1) > 2.0)


def test_values_do_not_depend_on_block_size_or_threads(kernel):
    rng = np.random.default_rng(9)
    n = 301
    future = rng.uniform(-5000, 5000, size=(n, 80, 2))
    valid = rng.random((n, 80)) > 0.2
    traj = (future[:, None] + rng.normal(0, 4, size=(n, 6, 80, 2))).astype(np.float32)
    prob = rng.dirichlet(np.ones(6), size=n)
    reference = agent_metrics(traj, prob, future, valid, kernel=kernel).values
    for block, threads in ((1, 1), (64, 2), (1000, 1), (17, 3)):
        np.testing.assert_array_equal(
            agent_metrics(
                traj, prob, future, valid, block_agents=block, threads=threads, kernel=kernel
            ).values,
            reference,
        )
    # One agent alone gives the same values as inside a batch.
    np.testing.assert_array_equal(
        agent_metrics(traj[5:6], prob[5:6], future[5:6], valid[5:6], kernel=kernel).values, reference[5:6]
    )


def _realistic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Agents far from the origin, with gaps, truncated futures and a few without any valid step."""
    rng = np.random.default_rng(seed)
    future = rng.uniform(-8000, 8000, size=(n, 1, 2)) + np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1)
    valid = rng.random((n, 80)) > 0.1
    valid &= np.arange(80)[None, :] < rng.integers(1, 81, size=(n, 1))  # truncated futures
    valid[rng.random(n) < 0.05] = False
    future = np.where(valid[..., None], future, 0.0)
    traj = (future[:, None] + rng.normal(0, 3, size=(n, 6, 80, 2))).astype(np.float32)
    prob = rng.dirichlet(np.ones(6), size=n).astype(np.float32)
    return traj, prob, future, valid


@pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("traj_dtype", [np.float32, np.float64])
@pytest.mark.parametrize("prob_dtype", [np.float32, np.float64])
def test_compiled_kernel_matches_the_float64_numpy_kernel(traj_dtype, prob_dtype):
    traj, prob, future, valid = _realistic(500, seed=11)
    traj, prob = traj.astype(traj_dtype), prob.astype(prob_dtype)
    fast = agent_metrics(traj, prob, future, valid, kernel="compiled")
    plain = agent_metrics(traj, prob, future, valid, kernel="numpy")
    np.testing.assert_array_equal(np.isnan(fast.values), np.isnan(plain.values))
    ok = ~np.isnan(plain.values)
    # The stated tolerance: 1e-9 m (the sums differ only in the order of their 80 terms).
    np.testing.assert_allclose(fast.values[ok], plain.values[ok], rtol=1e-13, atol=1e-9)
    np.testing.assert_array_equal(fast.finite, plain.finite)
    np.testing.assert_array_equal(fast.values[:, 3], plain.values[:, 3])  # misses are decided alike


def test_rows_read_the_ground_truth_in_place(kernel):
    traj, prob, future, valid = _realistic(200, seed=12)
    order = np.random.default_rng(0).permutation(200)
    gathered = agent_metrics(traj[order], prob[order], future, valid, rows=order, kernel=kernel)
    copied = agent_metrics(traj[order], prob[order], future[order], valid[order], kernel=kernel)
    np.testing.assert_array_equal(gathered.values, copied.values)
    np.testing.assert_array_equal(gathered.finite, copied.finite)


def test_values_do_not_depend_on_order_or_batching_with_truncated_futures(kernel):
    traj, prob, future, valid = _realistic(3000, seed=13)
    whole = agent_metrics(traj, prob, future, valid, kernel=kernel, threads=2).values
    order = np.random.default_rng(1).permutation(3000)
    shuffled = agent_metrics(traj[order], prob[order], future, valid, rows=order, kernel=kernel).values
    np.testing.assert_array_equal(shuffled, whole[order])
    pieces = [
        agent_metrics(traj[a:b], prob[a:b], future[a:b], valid[a:b], kernel=kernel).values
        for a, b in ((0, 1), (1, 999), (999, 2050), (2050, 3000))
    ]
    np.testing.assert_array_equal(np.concatenate(pieces), whole)


def test_unknown_kernel_is_a_config_error():
    traj, prob, future, valid = _agent(1)
    with pytest.raises(ConfigError, match="metric kernel must be one of"):
        agent_metrics(traj, prob, future, valid, kernel="cuda")


def test_without_numba_auto_falls_back_to_numpy_with_a_message(monkeypatch, caplog):
    probe = metrics._compiled.__wrapped__
    monkeypatch.setattr(metrics.importlib.util, "find_spec", lambda name: None)
    with caplog.at_level(logging.WARNING, logger=metrics.__name__):
        assert probe() is None
    assert "numba is not installed" in caplog.text
    monkeypatch.setattr(metrics, "_compiled", lambda: None)
    assert metrics.resolve_kernel("auto") == "numpy"
    with pytest.raises(ConfigError, match="needs numba"):
        metrics.resolve_kernel("compiled")
