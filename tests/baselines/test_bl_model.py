"""MTR: parameter budget, output contract, fast paths against plain forms, batch independence, NMS, GMM NLL,
intention points."""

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
    LocalAttentionLayer,
    MTRConfig,
    PointNetPolylineEncoder,
    batch_nms,
    fit_intention_points,
    gmm_nll,
    knn_neighbors,
    mtr_loss,
    positive_query,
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
    n, q = len(dataset), model.config.num_intention_points
    assert (
        len(out.scores)
        == len(out.endpoints)
        == len(out.positive_trajectories)
        == model.config.num_decoder_layers
    )
    assert out.scores[-1].shape == (n, q) and out.endpoints[-1].shape == (n, q, 2)
    assert out.positive.shape == (n,) and out.positive_trajectories[-1].shape == (n, 80, 7)
    assert model.trajectories(out).shape == (n, q, 80, 7)
    assert model.trajectories(out, 0, torch.zeros(n, 3, dtype=torch.long)).shape == (n, 3, 80, 7)
    assert out.difficulty.shape == (n, 3)
    modes, probs = model.predict(batch)
    assert modes.shape == (n, 6, 80, 2)
    np.testing.assert_allclose(probs.sum(-1).numpy(), 1.0, atol=1e-6)
    assert torch.all(probs >= 0)
    loss = mtr_loss(out, batch, model.config)
    assert set(loss.parts) == {"reg", "vel", "cls", "aux", "total"} and math.isfinite(loss.parts["total"])
    with pytest.raises(ConfigError, match="positive"):
        mtr_loss(model(batch, with_positive=False), batch, model.config)


def test_heads_run_only_where_needed_with_the_same_values(dataset):
    # Endpoints, the positive query's trajectories and the NMS modes equal what decoding every
    # query of every layer gives.
    model = _model(dataset)
    batch = dataset[np.arange(len(dataset))]
    with torch.no_grad():
        out = model(batch)
        rows = torch.arange(len(dataset))
        for layer in range(model.config.num_decoder_layers):
            full = model.trajectories(out, layer)
            torch.testing.assert_close(out.endpoints[layer], full[:, :, -1, 0:2], rtol=0, atol=1e-4)
            torch.testing.assert_close(
                out.positive_trajectories[layer], full[rows, out.positive], rtol=0, atol=1e-5
            )
        full = model.trajectories(out)
        expected = batch_nms(full[..., 0:2], torch.softmax(out.scores[-1], -1), model.config.nms_dist_m, 6)
    modes, probs = model.predict(batch)
    torch.testing.assert_close(modes, expected[0], rtol=0, atol=1e-4)
    torch.testing.assert_close(probs, expected[1])
    # Layer i + 1 reads layer i's endpoints: the same as the last step of its decoded trajectories.
    positive, has_future = positive_query(out.intention_points, batch["future_xy"], batch["future_valid"])
    torch.testing.assert_close(positive, out.positive)
    assert torch.equal(has_future, batch["future_valid"].any(1))


def test_the_encoder_attends_to_the_k_nearest_valid_tokens():
    torch.manual_seed(3)
    b, n_slots, d, k = 3, 12, 16, 4
    position = torch.randn(b, n_slots, 2) * 10
    valid = torch.rand(b, n_slots) > 0.3
    valid[2, 2:] = False  # fewer valid tokens (2) than neighbours (4)
    neighbors = knn_neighbors(position, valid, k)
    layer = LocalAttentionLayer(d, 2, 32, dropout=0.0).eval()
    x = torch.randn(int(valid.sum()), d)
    pos = torch.randn_like(x)
    got = layer(x, pos, neighbors)
    # Reference: every valid token gathers its k nearest valid tokens (numpy) and attends over them.
    rows = np.flatnonzero(valid.numpy().reshape(-1))
    where = {r: i for i, r in enumerate(rows)}
    expected = torch.zeros_like(x)
    with torch.no_grad():
        q, key, v = layer.q_proj(x + pos), layer.k_proj(x + pos), layer.v_proj(x)
        for i, r in enumerate(rows):
            s = r // n_slots
            cand = np.flatnonzero(valid[s].numpy())
            dist = np.linalg.norm(position[s, cand].numpy() - position.reshape(-1, 2)[r].numpy(), axis=1)
            near = [where[s * n_slots + c] for c in cand[np.argsort(dist, kind="stable")[:k]]]
            heads = []
            for h in range(2):
                sl = slice(8 * h, 8 * h + 8)
                w = torch.softmax(key[near, sl] @ q[i, sl] / math.sqrt(8), dim=0)
                heads.append(w @ v[near, sl])
            expected[i] = torch.cat(heads)
        expected = layer.norm1(x + layer.out_proj(expected))
        expected = layer.norm2(expected + layer.ffn(expected))
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert neighbors.mask.sum(-1)[valid].tolist() == [
        min(k, int(n)) for n in valid.sum(1).repeat_interleave(valid.sum(1)).tolist()
    ]


def _reference_pointnet(encoder, points, valid):
    """MTR's concatenated form: pre MLP, [x, max-pool] per point, post MLP, masked max-pool, output MLP."""
    token_valid = valid.any(-1)
    pv = valid[token_valid][..., None]
    x = encoder.pre(points[token_valid])
    pooled = x.masked_fill(~pv, float("-inf")).max(dim=1).values
    x = encoder.post(torch.cat([x, pooled[:, None].expand_as(x)], -1))
    y = encoder.out(x.masked_fill(~pv, float("-inf")).max(dim=1).values)
    return y.new_zeros(*token_valid.shape, y.shape[-1]).masked_scatter(token_valid[..., None], y)


@pytest.mark.parametrize("n_polylines", [7, 300])  # one block, and several (blocks of 2 ** 19 / (20 * 64))
def test_pointnet_equals_the_concatenated_form_with_gradients(n_polylines):
    torch.manual_seed(4)
    encoder = PointNetPolylineEncoder(5, 64, 5, 3, 16)
    points = torch.randn(2, n_polylines, 20, 5)
    valid = torch.rand(2, n_polylines, 20) > 0.4
    valid[0, 0] = False  # an unused polyline
    points = points * valid[..., None]
    got = encoder(points, valid)
    expected = _reference_pointnet(encoder, points, valid)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert torch.all(got[0, 0] == 0)
    weights = torch.randn_like(got)
    grads = torch.autograd.grad((got * weights).sum(), list(encoder.parameters()))
    expected_grads = torch.autograd.grad((expected * weights).sum(), list(encoder.parameters()))
    for a, e in zip(grads, expected_grads):
        torch.testing.assert_close(a, e, rtol=1e-4, atol=1e-4)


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
    params = np.concatenate(
        [rng.normal(0, 2, (3, 5, 2)), rng.uniform(-1, 1, (3, 5, 2)), rng.uniform(-0.4, 0.4, (3, 5, 1))], -1
    )
    target = rng.normal(0, 2, (3, 5, 2))
    valid = rng.random((3, 5)) > 0.3
    got = gmm_nll(
        torch.from_numpy(params),
        torch.from_numpy(target),
        torch.from_numpy(valid.astype(float)),
        (-1.609, 5.0),
        0.5,
    ).numpy()
    expected = np.zeros(3)
    for b in range(3):
        for t in np.flatnonzero(valid[b]):
            s1, s2, rho = np.exp(params[b, t, 2]), np.exp(params[b, t, 3]), params[b, t, 4]
            cov = [[s1**2, rho * s1 * s2], [rho * s1 * s2, s2**2]]
            # gmm_nll leaves out the constant log(2 pi) of the bivariate normal.
            expected[b] += -multivariate_normal(params[b, t, :2], cov).logpdf(target[b, t]) - np.log(
                2 * np.pi
            )
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_positive_query_is_nearest_to_the_endpoint(dataset):
    model = _model(dataset, "mtr")
    batch = dataset[np.arange(8)]
    out = model(batch)
    # The score cross-entropy targets the query whose intention point is nearest to the true endpoint.
    goal = batch["future_xy"][:, -1]
    dist = (out.intention_points - goal[:, None]).norm(dim=-1)
    positive = dist.argmin(-1)
    assert torch.equal(positive, out.positive)
    loss_a = mtr_loss(out, batch, model.config).parts["cls"]
    out.scores[0] = out.scores[0].clone()
    out.scores[0][torch.arange(8), positive] += 10.0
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


def test_score_prior_is_the_constant_velocity_endpoint_gaussian(dataset):
    """Every layer's scores = head logits + ``-|p_q - v T|^2 / (2 s^2)``, checked against numpy."""
    model = _model(dataset, "mtr")
    batch = dataset[np.arange(len(dataset))]
    out = model(batch, with_positive=False)
    focal = batch["agent_features"][:, 0, -1].numpy().astype(np.float64)
    endpoint = focal[:, 2:4] * batch["agent_valid"][:, 0, -1, None].numpy() * 8.0  # 80 steps of 0.1 s
    points = model.intention_points.numpy()[batch["focal_type"].numpy()]
    scale = 10.0  # MTRConfig.score_prior_scale_m, untrained
    expected = -0.5 * ((points - endpoint[:, None]) ** 2).sum(-1) / scale**2
    features = out.features[-1]
    head = model.cls_heads[-1](features).squeeze(-1).detach().numpy()
    np.testing.assert_allclose(out.scores[-1].detach().numpy() - head, expected, rtol=1e-4, atol=1e-4)
    # The scale is learned: the loss reaches it.
    train = _model(dataset, "mtr").train()
    loss = mtr_loss(train(batch), batch, train.config).total
    loss.backward()
    assert train.score_prior_log_scale.grad is not None and torch.any(train.score_prior_log_scale.grad != 0)


def test_without_the_score_prior_scores_are_the_heads_alone(dataset):
    torch.manual_seed(0)
    endpoints, types = dataset.endpoints()
    config = micro_model("mtr", score_prior_scale_m=None)
    model = MTR(config, fit_intention_points(endpoints, types, config.num_intention_points)).eval()
    assert model.score_prior_log_scale is None
    batch = dataset[np.arange(len(dataset))]
    out = model(batch, with_positive=False)
    np.testing.assert_array_equal(
        out.scores[-1].detach().numpy(), model.cls_heads[-1](out.features[-1]).squeeze(-1).detach().numpy()
    )
    with_prior = _model(dataset, "mtr")
    assert with_prior.num_parameters() == model.num_parameters() + len(with_prior.score_prior_log_scale)


def test_intention_points_fit_on_each_samples_last_valid_step():
    """A future that ends early contributes its last valid step, like its positive query."""
    from longcomp_bench.baselines.mtr.data import AgentCentricDataset as Dataset

    future = np.zeros((3, 80, 2), np.float32)
    future[:, :, 0] = np.arange(1, 81)[None] * np.array([1.0, 2.0, 3.0], np.float32)[:, None]
    valid = np.ones((3, 80), bool)
    valid[1, 30:] = False  # ends at step 29
    valid[2] = False  # no future at all: left out

    class Columns:
        def column(self, name):
            return {"future_xy": future, "future_valid": valid, "focal_type": np.array([0, 1, 2])}[name]

    endpoints, types = Dataset.endpoints(Columns())
    np.testing.assert_array_equal(endpoints, [[80.0, 0.0], [60.0, 0.0]])
    np.testing.assert_array_equal(types, [0, 1])
    _, has_future = positive_query(torch.zeros(3, 1, 2), torch.from_numpy(future), torch.from_numpy(valid))
    assert has_future.tolist() == [True, True, False]
    with pytest.raises(ConfigError, match="no training sample"):
        fit_intention_points(np.zeros((0, 2)), np.zeros(0, np.int64), 4)
