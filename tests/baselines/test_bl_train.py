"""Training: overfitting a few samples, CPU determinism, exact resumption, checkpoint selection, inference."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from bl_fixtures import micro_cache, micro_model
from bl_scenes import make_scenario

from longcomp_bench.baselines.common import InMemoryScenarios, to_local
from longcomp_bench.baselines.cv import ConstantVelocity
from longcomp_bench.baselines.mtr.data import AgentCentricDataset
from longcomp_bench.baselines.mtr.train import (
    TrainConfig,
    displacement_metrics,
    evaluate_cache,
    load_model,
    predict_cache,
    train_model,
)
from longcomp_bench.errors import ConfigError


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return micro_cache(tmp_path_factory.mktemp("train") / "cache", n_scenarios=8)


def _cv_min_ade(cache_path) -> float:
    ds = AgentCentricDataset(cache_path)
    scenarios = InMemoryScenarios(tuple(make_scenario(i) for i in range(8)))
    preds = ConstantVelocity().predict(scenarios, ds.scenario_id, ds.track_id)
    pose = ds.column("pose")
    local = to_local(preds.trajectories.reshape(len(ds), -1, 2), pose[:, :2], pose[:, 2]).reshape(
        len(ds), 6, 80, 2
    )
    metrics = displacement_metrics(
        local, preds.probabilities, ds.column("future_xy"), ds.column("future_valid")
    )
    return float(np.nanmean(metrics["min_ade"]))


def test_overfits_32_samples_and_beats_constant_velocity(cache, tmp_path):
    config = TrainConfig(epochs=12, batch_size=8, lr=3e-3, device="cpu")
    result = train_model(micro_model("mtr"), config, cache, None, tmp_path / "run", progress=False)
    losses = np.asarray(result.losses)
    assert len(losses) == 48
    assert losses[-4:].mean() < 0.5 * losses[:4].mean()
    mtr = evaluate_cache(result.model, AgentCentricDataset(cache))
    assert mtr["val_agents"] == 32
    assert mtr["val_min_ade"] < _cv_min_ade(cache)


def _run(cache, out, seed=0, epochs=2, **kwargs):
    config = TrainConfig(epochs=epochs, batch_size=16, lr=1e-3, seed=seed, device="cpu", **kwargs)
    return train_model(micro_model("mtr_both", dropout=0.1), config, cache, cache, out, progress=False)


def test_same_seed_same_loss_curve(cache, tmp_path):
    a = _run(cache, tmp_path / "a", max_steps=3)
    b = _run(cache, tmp_path / "b", max_steps=3)
    c = _run(cache, tmp_path / "c", seed=1, max_steps=3)
    assert a.losses == b.losses
    assert a.losses != c.losses


def test_resuming_continues_exactly(cache, tmp_path):
    straight = _run(cache, tmp_path / "straight")
    _run(cache, tmp_path / "resumed", max_steps=2)  # stops after epoch 1 of 2 (2 steps per epoch)
    assert json.loads((tmp_path / "resumed" / "history.json").read_text())[-1]["epoch"] == 0
    resumed = _run(cache, tmp_path / "resumed")
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in straight.history]
    for (name, x), (_, y) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        torch.testing.assert_close(x, y, rtol=0, atol=0, msg=name)


def test_best_checkpoint_is_the_best_validation_epoch(cache, tmp_path):
    result = _run(cache, tmp_path / "run", epochs=3)
    metrics = [h["val_brier_min_fde"] for h in result.history]
    state = torch.load(result.best_path, weights_only=False)
    assert state["epoch"] == int(np.argmin(metrics))
    model = load_model(result.best_path)
    assert model.config.variant == "mtr_both"
    assert evaluate_cache(model, AgentCentricDataset(cache))["val_brier_min_fde"] == pytest.approx(
        min(metrics)
    )


def test_predictions_are_in_the_global_frame(cache, tmp_path):
    result = _run(cache, tmp_path / "run", epochs=1)
    ds = AgentCentricDataset(cache)
    preds = predict_cache(result.model, ds, batch_size=5)
    np.testing.assert_array_equal(preds.track_id, ds.track_id)
    np.testing.assert_allclose(preds.probabilities.sum(1), 1.0, atol=1e-5)
    batch = ds[np.arange(len(ds))]
    local, _ = result.model.eval().predict(batch)
    pose = batch["pose"].numpy()
    back = to_local(preds.trajectories.reshape(len(ds), -1, 2).astype(np.float64), pose[:, :2], pose[:, 2])
    np.testing.assert_allclose(back.reshape(local.shape), local.numpy(), atol=2e-3)


def test_learning_rate_schedule_and_checks(tmp_path):
    assert TrainConfig().milestones() == (22, 24, 26, 28)
    assert TrainConfig().lr_at(21) == 1e-3 and TrainConfig().lr_at(29) == pytest.approx(1e-3 / 16)
    assert TrainConfig(epochs=3).milestones() == (2, 3)
    no_latents = micro_cache(tmp_path / "plain", n_scenarios=1, latent=False)
    with pytest.raises(ConfigError, match="latents"):
        train_model(
            micro_model("mtr_tmn"),
            TrainConfig(epochs=1, device="cpu"),
            no_latents,
            None,
            tmp_path / "r",
            progress=False,
        )
