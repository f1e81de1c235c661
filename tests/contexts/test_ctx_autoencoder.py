"""MLP autoencoder and its DEC training: architecture, sizes, determinism, restored torch state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from longcomp_bench.contexts.autoencoder import (
    MLPAutoencoder,
    derive_seed,
    deterministic_torch,
    train_dec_autoencoder,
)
from longcomp_bench.contexts.config import ContextConfig, autoencoder_parameters

FAST = ContextConfig(n_clusters=3, pretrain_epochs=4, dec_epochs=3, batch_size=32, patience=2, n_fits=1)


def test_layers_and_parameter_count() -> None:
    model = MLPAutoencoder(346, (512, 128), 16, 0.1)
    enc = [m for m in model.encoder if not isinstance(m, nn.ReLU)]
    assert [type(m) for m in enc] == [
        nn.Linear,
        nn.LayerNorm,
        nn.Dropout,
        nn.Linear,
        nn.LayerNorm,
        nn.Dropout,
        nn.Linear,
    ]
    assert isinstance(model.decoder[-1], nn.Linear) and model.decoder[-1].out_features == 346
    linear = (346 * 512 + 512) + (512 * 128 + 128) + (128 * 16 + 16)
    linear += (16 * 128 + 128) + (128 * 512 + 512) + (512 * 346 + 346)
    layer_norm = 2 * (512 + 128) * 2
    assert model.num_parameters() == linear + layer_norm == autoencoder_parameters(346, (512, 128), 16)


@pytest.mark.parametrize(("axis", "input_dim", "budget"), [("ego", 346, 500_000), ("social", 1443, 800_000)])
def test_full_size_defaults_are_near_the_paper(axis: str, input_dim: int, budget: int) -> None:
    hidden = ContextConfig(size="full").hidden_for(axis, 10**6, input_dim)
    model = MLPAutoencoder(input_dim, hidden, 16, 0.1)
    assert abs(model.num_parameters() - budget) < 0.05 * budget


def test_encode_array_is_float64_eval_mode_and_batch_invariant_to_rounding() -> None:
    """A latent depends on its row alone, up to float64 rounding.

    Matrix kernels pick their code path (and so their rounding) by the batch's size, the row's
    position and the CPU's vector unit, so another batch may differ by a few ulps: about 1e-16
    relative on these O(1) values. The bound 1e-12 leaves four orders of margin for that and is
    still five orders below float32 rounding, so it fails if any step ran in single precision.
    """
    torch.manual_seed(0)
    model = MLPAutoencoder(10, (8,), 4, 0.5)
    x = np.random.default_rng(0).normal(size=(600, 10)).astype(np.float32)
    whole = model.encode_array(x)
    assert whole.shape == (600, 4) and whole.dtype == np.float64
    assert model.training  # the mode is restored
    np.testing.assert_array_equal(model.encode_array(x), whole)  # no dropout at encode; same batch, same bits
    order = np.random.default_rng(1).permutation(600)
    for got, want in (
        (model.encode_array(x[123:124]), whole[123:124]),
        (model.encode_array(x[300:]), whole[300:]),
        (model.encode_array(x[order]), whole[order]),
        (model.encode_array(x, block_rows=7), whole),
    ):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    model.eval()
    with torch.no_grad():
        single = model.encoder(torch.from_numpy(x)).numpy()
    # The float32 network computes the same function, within float32 rounding.
    np.testing.assert_allclose(whole, single, rtol=1e-5, atol=1e-6)
    assert np.abs(whole - single).max() > 0  # and the latents are not the float32 ones


def test_an_encoder_only_model_encodes_but_cannot_reconstruct() -> None:
    torch.manual_seed(0)
    model = MLPAutoencoder(10, (8,), 4, 0.0)
    x = np.random.default_rng(0).normal(size=(5, 10)).astype(np.float32)
    before = model.encode_array(x)
    model.drop_decoder()
    assert not model.has_decoder
    np.testing.assert_array_equal(model.encode_array(x), before)
    with pytest.raises(RuntimeError, match="without its decoder"):
        model(torch.from_numpy(x))


def test_training_is_deterministic_and_leaves_torch_state_alone() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(120, 12)).astype(np.float32)
    torch.manual_seed(123)
    state = torch.get_rng_state()
    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    a, hist_a = train_dec_autoencoder(x[:100], x[100:], (16,), FAST, seed=7)
    b, hist_b = train_dec_autoencoder(x[:100], x[100:], (16,), FAST, seed=7)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.get_num_threads() == threads
    assert torch.are_deterministic_algorithms_enabled() == deterministic
    for (name, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), name
    assert hist_a.to_dict() == hist_b.to_dict()
    assert not a.training
    c, _ = train_dec_autoencoder(x[:100], x[100:], (16,), FAST, seed=8)
    assert not torch.equal(a.encoder[0].weight, c.encoder[0].weight)


def test_training_reduces_held_out_reconstruction_error() -> None:
    rng = np.random.default_rng(1)
    basis = rng.normal(size=(3, 20))
    x = (rng.normal(size=(400, 3)) @ basis + 0.05 * rng.normal(size=(400, 20))).astype(np.float32)
    config = ContextConfig(n_clusters=3, pretrain_epochs=30, dec_epochs=2, patience=5, dropout=0.0)
    model, history = train_dec_autoencoder(x[:350], x[350:], (32,), config, seed=0)
    assert history.pretrain_epochs >= 2
    assert history.pretrain_best_val_mse < 0.5 * history.pretrain_val_mse[0]
    assert history.target_refreshes >= history.dec_epochs


def test_early_stopping_stops_before_the_epoch_budget() -> None:
    # Pure noise, more dimensions than the latent, few rows: the model can only overfit.
    x = np.random.default_rng(2).normal(size=(60, 100)).astype(np.float32)
    config = ContextConfig(n_clusters=3, pretrain_epochs=200, dec_epochs=0, patience=3, dropout=0.0)
    _, history = train_dec_autoencoder(x[:40], x[40:], (128,), config, seed=0)
    assert history.pretrain_epochs < 200
    # The kept state is the best one, up to the relative min_delta that counts as progress.
    assert history.pretrain_best_val_mse in history.pretrain_val_mse
    assert history.pretrain_best_val_mse <= min(history.pretrain_val_mse) * (1 + config.min_delta)


def test_derive_seed_is_stable_and_distinct() -> None:
    assert derive_seed(0, "ego/VEHICLE") == derive_seed(0, "ego/VEHICLE")
    seeds = {derive_seed(s, k) for s in (0, 1) for k in ("ego/VEHICLE", "social/VEHICLE", "ego/CYCLIST")}
    assert len(seeds) == 6


def test_deterministic_torch_restores_on_error() -> None:
    before = torch.get_rng_state()
    with pytest.raises(RuntimeError, match="boom"), deterministic_torch(5, 1):
        torch.rand(3)
        raise RuntimeError("boom")
    assert torch.equal(torch.get_rng_state(), before)


def test_dec_phase_stops_on_held_out_label_convergence() -> None:
    x = np.random.default_rng(3).normal(size=(200, 8)).astype(np.float32)
    base = ContextConfig(n_clusters=3, pretrain_epochs=2, dec_epochs=6, patience=2)
    _, loose = train_dec_autoencoder(x[:150], x[150:], (16,), replace(base, dec_tol=0.99), seed=0)
    assert loose.dec_epochs == 1 and loose.dec_converged
    _, never = train_dec_autoencoder(x[:150], x[150:], (16,), replace(base, dec_tol=0.0), seed=0)
    assert never.dec_epochs == 6 and not never.dec_converged
    assert len(never.dec_label_change) == 6 and all(0.0 <= c <= 1.0 for c in never.dec_label_change)
