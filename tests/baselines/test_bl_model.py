"""MTR: parameter budget, output contract, batch independence, NMS, GMM NLL, intention points."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from bl_fixtures import micro_cache, micro_model

from longcomp_bench.baselines.mtr.data import AgentCentricDataset
from longcomp_bench.baselines.mtr.model import (
    MTR,
    TARGET_PARAMETERS,
    MTRConfig,
    batch_nms,
    fit_intention_points,
    gmm_nll,
    mtr_loss,
)
from longcomp_bench.baselines.names import VARIANTS
from longcomp_bench.errors import ConfigError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return AgentCentricDataset(micro_cache(tmp_path_factory.mktemp("model") / "cache", n_scenarios=4))


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_default_size_is_the_papers_and_modules_stay_under_100k():
    counts = {v: MTR(MTRConfig(variant=v)).num_parameters() for v in VARIANTS}
    assert abs(counts["mtr"] - TARGET_PARAMETERS) <= 0.1 * TARGET_PARAMETERS
    added = counts["mtr_both"] - counts["mtr"]
    assert 0 < added < 100_000
    assert counts["mtr_tmn"] - counts["mtr"] + counts["mtr_aux"] - counts["mtr"] == added
    assert counts["mtr_aux"] - counts["mtr"] == 96 * 3 + 3  # Linear(h' -> 3)


def _model(dataset, variant="mtr_both"):
    torch.manual_seed(0)
    endpoints, types = dataset.endpoints()
    config = micro_model(variant)
    return MTR(config, fit_intention_points(endpoints, types, config.num_intention_points)).eval()


def test_outputs_follow_the_contract(dataset):
    model = _model(dataset)
    batch = dataset[np.arange(len(dataset))]
    out = model(batch)
    assert len(out.layers) == model.config.num_decoder_layers
    scores, traj = out.layers[-1]
    assert scores.shape == (len(dataset), 8) and traj.shape == (len(dataset), 8, 80, 7)
    assert out.difficulty.shape == (len(dataset), 3)
    modes, probs = model.predict(batch)
    assert modes.shape == (len(dataset), 6, 80, 2)
    np.testing.assert_allclose(probs.sum(-1).numpy(), 1.0, atol=1e-6)
    assert torch.all(probs >= 0)
    loss = mtr_loss(out, batch, model.config)
    assert set(loss.parts) == {"reg", "vel", "cls", "aux", "total"} and math.isfinite(loss.parts["total"])


def test_a_sample_does_not_depend_on_its_batch(dataset):
    model = _model(dataset)
    full = model.predict(dataset[np.arange(len(dataset))])
    for i in (0, 5, 13):
        alone = model.predict(dataset[[i]])
        np.testing.assert_allclose(alone[0][0].numpy(), full[0][i].numpy(), atol=1e-4)
        np.testing.assert_allclose(alone[1][0].numpy(), full[1][i].numpy(), atol=1e-6)


def _brute_nms(traj, scores, thresh, k):
    out = []
    for b in range(len(scores)):
        order = np.argsort(-scores[b], kind="stable")
        chosen = []
        for q in order:
            end = traj[b, q, -1]
            if all(np.linalg.norm(end - traj[b, c, -1]) >= thresh for c in chosen):
                chosen.append(q)
            if len(chosen) == k:
                break
        rest = [q for q in order if q not in chosen]
        chosen += rest[: k - len(chosen)]
        p = scores[b, chosen]
        out.append((chosen, p / p.sum()))
    return out


def test_nms_matches_a_brute_force_greedy_selection():
    rng = np.random.default_rng(0)
    traj = rng.normal(0, 3, (20, 16, 80, 2)).astype(np.float32)
    traj[:, :8] *= 0.2  # clustered endpoints so suppression happens
    scores = rng.dirichlet(np.ones(16), 20).astype(np.float32)
    modes, probs = batch_nms(torch.from_numpy(traj), torch.from_numpy(scores), 2.5, 6)
    for b, (chosen, p) in enumerate(_brute_nms(traj, scores, 2.5, 6)):
        np.testing.assert_allclose(modes[b].numpy(), traj[b, chosen])
        np.testing.assert_allclose(probs[b].numpy(), p, rtol=1e-5)


def test_gmm_nll_matches_scipy():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(1)
    params = np.concatenate([rng.normal(0, 2, (3, 5, 2)), rng.uniform(-1, 1, (3, 5, 2)),
                             rng.uniform(-0.4, 0.4, (3, 5, 1))], -1)
    target = rng.normal(0, 2, (3, 5, 2))
    valid = rng.random((3, 5)) > 0.3
    got = gmm_nll(torch.from_numpy(params), torch.from_numpy(target), torch.from_numpy(valid.astype(float)),
                  (-1.609, 5.0), 0.5).numpy()
    expected = np.zeros(3)
    for b in range(3):
        for t in np.flatnonzero(valid[b]):
            s1, s2, rho = np.exp(params[b, t, 2]), np.exp(params[b, t, 3]), params[b, t, 4]
            cov = [[s1**2, rho * s1 * s2], [rho * s1 * s2, s2**2]]
            # gmm_nll leaves out the constant log(2 pi) of the bivariate normal.
            expected[b] += -multivariate_normal(params[b, t, :2], cov).logpdf(target[b, t]) - np.log(2 * np.pi)
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_positive_query_is_nearest_to_the_endpoint(dataset):
    model = _model(dataset, "mtr")
    batch = dataset[np.arange(8)]
    out = model(batch)
    scores, traj = out.layers[0]
    # The score cross-entropy targets the query whose intention point is nearest to the true endpoint.
    goal = batch["future_xy"][:, -1]
    dist = (out.intention_points - goal[:, None]).norm(dim=-1)
    positive = dist.argmin(-1)
    loss_a = mtr_loss(out, batch, model.config).parts["cls"]
    boosted = scores.clone()
    boosted[torch.arange(8), positive] += 10.0
    out.layers[0] = (boosted, traj)
    assert mtr_loss(out, batch, model.config).parts["cls"] < loss_a


def test_intention_points_cover_every_type_and_repeat():
    rng = np.random.default_rng(0)
    endpoints = rng.normal(0, 20, (300, 2))
    types = rng.choice(3, 300, p=[0.8, 0.15, 0.05])
    a = fit_intention_points(endpoints, types, 64, seed=0)
    b = fit_intention_points(endpoints, types, 64, seed=0)
    assert a.shape == (3, 64, 2)
    np.testing.assert_array_equal(a, b)
    for t in range(3):
        assert len(np.unique(a[t], axis=0)) == 64
    few = fit_intention_points(endpoints[:10], types[:10], 16, seed=0)
    assert all(len(np.unique(few[t], axis=0)) == 16 for t in range(3))
    with pytest.raises(ConfigError):
        fit_intention_points(np.zeros((0, 2)), np.zeros(0, int))


def test_config_round_trip_and_checks():
    config = micro_model("mtr_tmn")
    assert MTRConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match="variant"):
        MTRConfig(variant="mtr_plus")
    with pytest.raises(ConfigError):
        MTR(config, np.zeros((3, 5, 2)))
