"""Several seeded fits per space: the most agreeing one is kept and the agreement is reported."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from longcomp_bench.contexts import ContextConfig, ContextFallbackWarning, fit_contexts, make_planted_features
from longcomp_bench.contexts import model as model_module
from longcomp_bench.contexts.autoencoder import anchor_partition, kmeans_centres
from longcomp_bench.contexts.model import _fit_seed, _fit_space, pairwise_ari
from longcomp_bench.errors import ConfigError
from longcomp_bench.parallel import ProcessExecutor

K = 4
BASE = ContextConfig(
    n_clusters=K,
    pretrain_epochs=6,
    dec_epochs=3,
    patience=3,
    batch_size=64,
    n_fits=1,
    dec_init="kmeans",
    ego_hidden=(32, 16),
    social_hidden=(32, 16),
)


@pytest.fixture(scope="module")
def planted():
    # CYCLIST (30 agents) takes the deterministic PCA fallback.
    return make_planted_features({"VEHICLE": 300, "CYCLIST": 30}, n_groups=K, seed=3, separation=3.0)


def _fit(table, config, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        return fit_contexts(table, config=config, **kwargs)


def _vehicle_ego(planted):
    rows = planted.table.object_type == "VEHICLE"
    return planted.table.ego[rows], planted.table.ego_schema.scaled_mask()


def test_pairwise_ari_matches_sklearn() -> None:
    rng = np.random.default_rng(0)
    labelings = [rng.integers(0, 3, 50) for _ in range(3)]
    got = pairwise_ari(labelings)
    assert np.allclose(np.diag(got), 1.0) and np.allclose(got, got.T)
    assert got[0, 2] == pytest.approx(adjusted_rand_score(labelings[0], labelings[2]))


def test_the_kept_fit_is_the_one_agreeing_most_with_the_others(planted) -> None:
    config = replace(BASE, n_fits=3)
    model = _fit(planted.table, config)
    stability = model.spaces["ego/VEHICLE"].report["stability"]
    # Independently: fit the three seeded fits one by one and compare their labels.
    x, scaled = _vehicle_ego(planted)
    labels = []
    for j in range(3):
        space = _fit_space(
            "ego", "VEHICLE", x, scaled, config, seed=_fit_seed(config, "ego/VEHICLE", ("seed", j))
        )
        labels.append(space.assign(space.encode(x)))
    ari = np.array([[adjusted_rand_score(a, b) for b in labels] for a in labels])
    mean_to_others = (ari.sum(axis=1) - 1) / 2
    assert stability["chosen_fit"] == int(np.argmax(mean_to_others))
    assert stability["n_fits"] == 3 and stability["n_agents"] == x.shape[0]
    pairs = ari[np.triu_indices(3, 1)]
    assert stability["ari_between_fits"]["mean"] == pytest.approx(pairs.mean())
    assert stability["ari_between_fits"]["min"] == pytest.approx(pairs.min())
    chosen = labels[stability["chosen_fit"]]
    c_e, _ = model.predict(planted.table)
    rows = planted.table.object_type == "VEHICLE"
    assert np.array_equal(np.char.add("VEHICLE/", chosen.astype(str)), c_e[rows])
    # The deterministic fallback is fitted once.
    cyclist = model.spaces["ego/CYCLIST"].report["stability"]
    assert cyclist["deterministic"] and cyclist["n_fits"] == 1


def test_one_fit_is_the_single_fit_procedure(planted) -> None:
    model = _fit(planted.table, BASE)
    x, scaled = _vehicle_ego(planted)
    alone = _fit_space("ego", "VEHICLE", x, scaled, BASE)
    np.testing.assert_array_equal(model.spaces["ego/VEHICLE"].centres, alone.centres)
    assert model.spaces["ego/VEHICLE"].report["stability"]["ari_between_fits"] is None


def test_fits_do_not_depend_on_the_executor_and_resume_from_checkpoints(
    planted, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = replace(BASE, n_fits=2, stability_bootstraps=1)
    here = _fit(planted.table, config, checkpoint_dir=tmp_path / "ck")
    pooled = _fit(planted.table, config, executor=ProcessExecutor(workers=2, progress=False))
    assert np.array_equal(here.predict(planted.table)[0], pooled.predict(planted.table)[0])
    assert here.report == pooled.report
    monkeypatch.setattr(
        model_module, "_fit_space", lambda *a, **k: pytest.fail("refitted a checkpointed fit")
    )
    again = _fit(planted.table, config, checkpoint_dir=tmp_path / "ck")
    assert again.report == here.report
    boot = here.spaces["social/VEHICLE"].report["stability"]
    assert boot["bootstrap_fits"] == 1 and -1.0 <= boot["ari_bootstrap_vs_chosen"]["mean"] <= 1.0


def test_a_capped_fitting_sample_still_labels_every_agent(planted) -> None:
    config = replace(BASE, max_fit_agents=120)
    model = _fit(planted.table, config)
    assert model.spaces["ego/VEHICLE"].report["n_fit"] == 120
    assert model.spaces["ego/CYCLIST"].report["n_fit"] == 30  # below the cap: all of them
    c_e, c_s = model.predict(planted.table)
    assert len(c_e) == len(planted.table) and all(label.startswith(("VEHICLE/", "CYCLIST/")) for label in c_e)
    with pytest.raises(ConfigError, match="max_fit_agents"):
        replace(BASE, max_fit_agents=10)


def test_the_anchor_is_deterministic_and_k_means_starts_from_it(planted) -> None:
    x, scaled = _vehicle_ego(planted)
    from longcomp_bench.contexts.scaler import Standardizer

    x_std = Standardizer.fit(x, scaled).transform(x, dtype=np.float64)
    a = anchor_partition(x_std, K, 8, seed=0, n_init=10)
    assert np.array_equal(a, anchor_partition(x_std, K, 8, seed=0, n_init=10)) and set(a) == set(range(K))
    # Started from the anchor's own means on the same points, Lloyd is already at a fixed point
    # when the anchor is a k-means solution there.
    centred = x_std - x_std.mean(axis=0)
    scores = centred @ np.linalg.svd(centred, full_matrices=False)[2][:8].T
    centres = kmeans_centres(scores, K, seed=0, n_init=1, anchor=a)
    means = np.stack([scores[a == k].mean(axis=0) for k in range(K)])
    np.testing.assert_allclose(centres, means, atol=1e-9)
    # On well separated planted groups, an anchored fit recovers them as far as the restarts do
    # (0.79 for both with six pretraining epochs; far above chance).
    separated = make_planted_features({"VEHICLE": 300}, n_groups=K, seed=4)
    recovered = {
        init: adjusted_rand_score(
            separated.ego_group,
            _fit(separated.table, replace(BASE, dec_init=init)).predict(separated.table)[0],
        )
        for init in ("kmeans", "anchor")
    }
    assert recovered["anchor"] > 0.7 and recovered["anchor"] >= recovered["kmeans"] - 0.05, recovered
    with pytest.raises(ConfigError, match="dec_init"):
        replace(BASE, dec_init="random")
