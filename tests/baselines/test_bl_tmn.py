"""TMN-inspired refinement and auxiliary head: uniform start, latent dependence, masking, size."""

from __future__ import annotations

import torch

from longcomp_bench.baselines.aux_head import AuxConfig, AuxDifficultyHead, masked_mse
from longcomp_bench.baselines.tmn import GatingNetwork, TMNConfig, TMNRefiner, count_parameters


def test_gating_starts_uniform_for_any_latent():
    torch.manual_seed(0)
    gate = GatingNetwork(TMNConfig())
    between, final = gate(torch.randn(5, 32) * 10)
    assert len(between) == 2
    for w in between:
        assert w.shape == (5, 12, 12)
        torch.testing.assert_close(w, torch.full_like(w, 1 / 12))
    torch.testing.assert_close(final, torch.full_like(final, 1 / 12))


def test_gating_output_changes_with_the_latents_once_trained():
    torch.manual_seed(0)
    refiner = TMNRefiner(96)
    h = torch.randn(8, 96)
    z = torch.randn(8, 32)
    before = refiner(h, z).detach()
    # At initialisation the latents cannot matter (uniform gating) ...
    torch.testing.assert_close(refiner(h, z + 3.0), before)
    # ... one optimisation step moves the zero-initialised layer, and then they do.
    optimizer = torch.optim.SGD(refiner.parameters(), lr=0.1)
    target = torch.randn(8, 96)
    ((refiner(h, z) - target) ** 2).mean().backward()
    optimizer.step()
    assert refiner.gate.out.weight.abs().sum() > 0
    between_a, final_a = refiner.gate(z)
    between_b, final_b = refiner.gate(z + 3.0)
    assert not torch.allclose(final_a, final_b)
    assert not torch.allclose(between_a[0], between_b[0])
    assert not torch.allclose(refiner(h, z), refiner(h, z + 3.0))
    for w in between_a:
        torch.testing.assert_close(w.sum(-1), torch.ones(8, 12))


def test_modules_are_independent_and_layer_one_reads_h():
    torch.manual_seed(1)
    refiner = TMNRefiner(16, TMNConfig(num_layers=1, num_modules=3, module_dim=4, gate_hidden=8))
    h = torch.randn(2, 16)
    y = torch.relu(torch.einsum("bi,mio->bmo", h, refiner.layers[0].weight) + refiner.layers[0].bias)
    expected = h + refiner.head(y.mean(1))  # uniform final weights at initialisation
    torch.testing.assert_close(refiner(h, torch.zeros(2, 32)), expected)


def test_added_parameters_stay_under_100k():
    added = count_parameters(TMNRefiner(96)) + count_parameters(AuxDifficultyHead(96))
    assert added < 100_000


def test_masked_mse_ignores_undefined_horizons():
    pred = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 9.0]])
    kalman = torch.tensor([[11.0, 20.0, -1.0], [-1.0, -1.0, -1.0]])
    head = AuxDifficultyHead(4, AuxConfig(target_scale_m=10.0))
    loss = head.loss(pred, kalman)
    torch.testing.assert_close(loss, torch.tensor(((1.0 - 1.1) ** 2 + 0.0) / 2))
    assert masked_mse(pred, kalman, torch.zeros_like(kalman, dtype=torch.bool)) == 0
    pred.requires_grad_(True)
    head.loss(pred, kalman).backward()
    assert pred.grad[1].abs().sum() == 0 and pred.grad[0, 2] == 0
