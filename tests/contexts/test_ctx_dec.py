"""DEC pieces against an independent numpy computation of the formulas."""

from __future__ import annotations

import numpy as np
import torch

from longcomp_bench.contexts.dec import (
    ClusteringLayer,
    kl_divergence,
    student_t_assignment,
    target_distribution,
)


def _numpy_q(z: np.ndarray, mu: np.ndarray) -> np.ndarray:
    q = np.empty((z.shape[0], mu.shape[0]))
    for i in range(z.shape[0]):
        for j in range(mu.shape[0]):
            q[i, j] = 1.0 / (1.0 + np.sum((z[i] - mu[j]) ** 2))
    return q / q.sum(axis=1, keepdims=True)


def test_student_t_assignment_matches_the_formula() -> None:
    rng = np.random.default_rng(0)
    z, mu = rng.normal(size=(7, 3)), rng.normal(size=(4, 3))
    q = student_t_assignment(torch.from_numpy(z), torch.from_numpy(mu), alpha=1.0).numpy()
    np.testing.assert_allclose(q, _numpy_q(z, mu), rtol=1e-12)
    np.testing.assert_allclose(q.sum(axis=1), 1.0)


def test_general_alpha_kernel() -> None:
    z, mu = (
        torch.tensor([[0.0, 0.0]], dtype=torch.float64),
        torch.tensor([[1.0, 0.0], [0.0, 2.0]], dtype=torch.float64),
    )
    q = student_t_assignment(z, mu, alpha=2.0).numpy()[0]
    kernel = np.array([(1 + 1 / 2) ** -1.5, (1 + 4 / 2) ** -1.5])
    np.testing.assert_allclose(q, kernel / kernel.sum())


def test_target_distribution_sharpens_and_normalises() -> None:
    rng = np.random.default_rng(1)
    q = rng.dirichlet(np.ones(5), size=20)
    p = target_distribution(torch.from_numpy(q)).numpy()
    weight = q**2 / q.sum(axis=0)
    np.testing.assert_allclose(p, weight / weight.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    # With equal cluster frequencies, P is Q squared and renormalised: strictly sharper.
    q2 = np.array([[0.7, 0.3], [0.3, 0.7]])
    p2 = target_distribution(torch.from_numpy(q2)).numpy()
    np.testing.assert_allclose(p2[0], [0.49 / 0.58, 0.09 / 0.58])
    assert (p2.max(axis=1) > q2.max(axis=1)).all()


def test_kl_divergence_matches_numpy_and_vanishes_on_equal_inputs() -> None:
    rng = np.random.default_rng(2)
    p, q = rng.dirichlet(np.ones(4), size=6), rng.dirichlet(np.ones(4), size=6)
    expected = np.mean(np.sum(p * np.log(p / q), axis=1))
    assert abs(float(kl_divergence(torch.from_numpy(p), torch.from_numpy(q))) - expected) < 1e-9
    assert abs(float(kl_divergence(torch.from_numpy(p), torch.from_numpy(p)))) < 1e-12
    with_zero = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    assert torch.isfinite(kl_divergence(with_zero, torch.tensor([[0.5, 0.5]], dtype=torch.float64)))


def test_clustering_layer_gradients_reach_the_centres() -> None:
    layer = ClusteringLayer(3, 2)
    with torch.no_grad():
        layer.centres.copy_(torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]))
    z = torch.tensor([[0.5, 0.1], [2.5, 0.2]], requires_grad=True)
    q = layer(z)
    kl_divergence(target_distribution(q), q).backward()
    assert layer.centres.grad is not None and torch.any(layer.centres.grad != 0)
    assert z.grad is not None
