"""fit_contexts / ContextModel: planted-structure recovery, determinism, save/load, fallback, subset."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sklearn.metrics import adjusted_rand_score

from longcomp_bench.contexts import (
    ContextConfig,
    ContextFallbackWarning,
    ContextModel,
    ContextModelError,
    PlantedFeatures,
    fit_contexts,
    make_planted_features,
)
from longcomp_bench.features.table import FeatureTable

K = 5
CONFIG = ContextConfig(
    n_clusters=K,
    pretrain_epochs=25,
    dec_epochs=8,
    patience=4,
    batch_size=64,
    n_fits=1,
    ego_hidden=(64, 16),
    social_hidden=(64, 16),
)
TINY = ContextConfig(
    n_clusters=3,
    pretrain_epochs=4,
    dec_epochs=2,
    patience=2,
    batch_size=64,
    n_fits=1,
    ego_hidden=(32, 16),
    social_hidden=(32, 16),
)


def _fit_quietly(table: FeatureTable, config: ContextConfig, subset=None) -> ContextModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        return fit_contexts(table, subset=subset, config=config)


@pytest.fixture(scope="module")
def planted() -> PlantedFeatures:
    # CYCLIST has fewer than K x 10 agents, so it takes the fallback path.
    return make_planted_features({"VEHICLE": 600, "PEDESTRIAN": 300, "CYCLIST": 40}, n_groups=K, seed=0)


@pytest.fixture(scope="module")
def model(planted: PlantedFeatures) -> ContextModel:
    return _fit_quietly(planted.table, CONFIG)


def _labels_to_int(labels: np.ndarray) -> np.ndarray:
    return np.array([int(label.rpartition("/")[2]) for label in labels])


@pytest.mark.parametrize("object_type", ["VEHICLE", "PEDESTRIAN", "CYCLIST"])
def test_planted_groups_are_recovered(
    planted: PlantedFeatures, model: ContextModel, object_type: str
) -> None:
    c_e, c_s = model.predict(planted.table)
    rows = planted.table.object_type == object_type
    assert adjusted_rand_score(planted.ego_group[rows], c_e[rows]) > 0.8
    assert adjusted_rand_score(planted.social_group[rows], c_s[rows]) > 0.8
    # The two axes are planted independently, and the labels keep them apart.
    assert adjusted_rand_score(planted.social_group[rows], c_e[rows]) < 0.2


def test_labels_name_the_type_and_a_cluster(planted: PlantedFeatures, model: ContextModel) -> None:
    c_e, c_s = model.predict(planted.table)
    for labels in (c_e, c_s):
        types = np.array([label.rpartition("/")[0] for label in labels])
        np.testing.assert_array_equal(types, planted.table.object_type)
        clusters = _labels_to_int(labels)
        assert clusters.min() >= 0 and clusters.max() < K
    z_e, z_s = model.encode(planted.table)
    assert z_e.shape == z_s.shape == (len(planted.table), CONFIG.latent_dim)
    assert z_e.dtype == np.float32 and np.isfinite(z_e).all() and np.isfinite(z_s).all()


def test_report_has_held_out_silhouettes_and_sizes(planted: PlantedFeatures, model: ContextModel) -> None:
    report = model.report
    assert set(report["spaces"]) == {
        f"{a}/{t}" for a in ("ego", "social") for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST")
    }
    for key, space in report["spaces"].items():
        assert -1.0 <= space["silhouette"] <= 1.0
        assert sum(space["cluster_sizes"]) == space["n_fit"]
        if key.endswith("CYCLIST"):
            assert space["method"] == "pca_fallback" and space["silhouette_on"] == "fit"
        else:
            assert space["method"] == "autoencoder" and space["silhouette_on"] == "heldout"
            assert space["n_heldout"] == round(space["n_fit"] * CONFIG.val_fraction)
            assert space["parameters"] > 0 and space["training"]["pretrain_epochs"] >= 1
    assert report["n_fit"] == len(planted.table)
    assert set(model.silhouettes()) == set(report["spaces"])


def test_two_fits_give_identical_latents_and_labels(planted: PlantedFeatures, model: ContextModel) -> None:
    again = _fit_quietly(planted.table, CONFIG)
    for a, b in zip(model.encode(planted.table), again.encode(planted.table)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(model.predict(planted.table), again.predict(planted.table)):
        np.testing.assert_array_equal(a, b)
    assert model.report == again.report


def test_save_load_round_trip(planted: PlantedFeatures, model: ContextModel, tmp_path: Path) -> None:
    model.save(tmp_path / "a")
    loaded = ContextModel.load(tmp_path / "a")
    for a, b in zip(model.encode(planted.table), loaded.encode(planted.table)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(model.predict(planted.table), loaded.predict(planted.table)):
        np.testing.assert_array_equal(a, b)
    assert loaded.report == model.report
    assert loaded.config == model.config
    # Saving is byte-deterministic, and so is re-saving a loaded model.
    loaded.save(tmp_path / "b")
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and files_a
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_load_rejects_a_folder_without_a_model(tmp_path: Path) -> None:
    with pytest.raises(ContextModelError, match="spaces.json"):
        ContextModel.load(tmp_path)


def test_fallback_warns_and_handles_fewer_agents_than_k() -> None:
    planted = make_planted_features({"VEHICLE": 30, "PEDESTRIAN": 2, "CYCLIST": 1}, n_groups=3, seed=1)
    with pytest.warns(ContextFallbackWarning) as record:
        model = fit_contexts(planted.table, config=ContextConfig(n_clusters=4, n_fits=1))
    messages = [str(w.message) for w in record]
    assert len(messages) == 6 and any("PEDESTRIAN" in m and "k=2" in m for m in messages)
    c_e, c_s = model.predict(planted.table)
    ped = planted.table.object_type == "PEDESTRIAN"
    assert sorted(c_e[ped]) == ["PEDESTRIAN/0", "PEDESTRIAN/1"]
    assert c_e[planted.table.object_type == "CYCLIST"].tolist() == ["CYCLIST/0"]
    assert model.space("ego", "PEDESTRIAN").n_clusters == 2
    assert np.isnan(model.silhouettes()["ego/CYCLIST"])  # undefined for one cluster
    vehicles = planted.table.object_type == "VEHICLE"
    assert len(set(c_s[vehicles])) == 4
    assert model.report["spaces"]["ego/CYCLIST"]["silhouette"] is None  # strict JSON, no NaN


def test_subset_fits_on_those_rows_only() -> None:
    table = make_planted_features({"VEHICLE": 180, "PEDESTRIAN": 60}, n_groups=3, seed=6).table
    fit_rows = np.flatnonzero(np.arange(len(table)) % 3 != 0)
    model = _fit_quietly(table, TINY, subset=fit_rows)
    assert model.n_fit == fit_rows.size
    vehicles = fit_rows[table.object_type[fit_rows] == "VEHICLE"]
    scaler = model.space("ego", "VEHICLE").scaler
    cont = table.ego_schema.scaled_mask()
    np.testing.assert_allclose(
        scaler.mean[cont], table.ego[vehicles][:, cont].astype(np.float64).mean(axis=0)
    )
    # Rows outside the subset have no influence: scramble them and the model is the same.
    scrambled = table.ego.copy()
    held = np.setdiff1d(np.arange(len(table)), fit_rows)
    scrambled[held] = np.random.default_rng(0).normal(1e3, 1e3, size=scrambled[held].shape)
    other = replace(table, ego=scrambled)
    model_b = _fit_quietly(other, TINY, subset=np.isin(np.arange(len(table)), fit_rows))
    for a, b in zip(model.encode(table), model_b.encode(table)):
        np.testing.assert_array_equal(a, b)
    # Every row gets labels, fitted or not.
    c_e, _ = model.predict(table)
    assert (np.char.find(c_e.astype(str), "/") > 0).all()


def test_errors_name_the_agent_or_type(planted: PlantedFeatures, model: ContextModel) -> None:
    table = planted.table
    only_vehicles = _fit_quietly(table, TINY, subset=np.flatnonzero(table.object_type == "VEHICLE")[:100])
    with pytest.raises(ContextModelError, match="PEDESTRIAN"):
        only_vehicles.predict(table)
    bad = table.social.copy()
    bad[5, 3] = np.nan
    with pytest.raises(ContextModelError, match=rf"{table.scenario_id[5]}, {table.track_id[5]}"):
        fit_contexts(replace(table, social=bad), config=TINY)
    with pytest.raises(ContextModelError, match="non-finite"):
        model.predict(replace(table, social=bad))
    with pytest.raises(ContextModelError, match="shape"):
        fit_contexts(table, subset=np.ones(3, dtype=bool), config=TINY)
    with pytest.raises(ContextModelError, match="row indices"):
        fit_contexts(table, subset=np.array([0, len(table)]), config=TINY)
    with pytest.raises(ContextModelError, match="empty"):
        fit_contexts(table, subset=np.zeros(len(table), dtype=bool), config=TINY)
    other = make_planted_features({"VEHICLE": 10}, n_groups=2, ego_dim=5)
    with pytest.raises(ContextModelError, match="schema"):
        model.predict(other.table)


def test_nearest_centre_matches_brute_force_and_breaks_ties_low() -> None:
    from longcomp_bench.contexts.model import nearest_centre

    rng = np.random.default_rng(0)
    z, centres = rng.normal(size=(200, 4)), rng.normal(size=(6, 4))
    brute = np.array([np.argmin([np.sum((row - c) ** 2) for c in centres]) for row in z])
    np.testing.assert_array_equal(nearest_centre(z, centres), brute)
    tie = nearest_centre(np.zeros((1, 2)), np.array([[1.0, 0.0], [-1.0, 0.0]]))
    assert tie.tolist() == [0]


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.randoms(use_true_random=False), st.integers(1, 300))
def test_labels_do_not_depend_on_row_order_or_blocks(
    planted: PlantedFeatures, model: ContextModel, rnd, block_size: int
) -> None:
    table = planted.table
    order = np.array(rnd.sample(range(len(table)), len(table)))
    z_e, z_s = model.encode(table)
    c_e, c_s = model.predict(table)
    shuffled = model.assign(table.take(order))
    np.testing.assert_array_equal(shuffled.z_e, z_e[order])
    np.testing.assert_array_equal(shuffled.c_s, c_s[order])
    blocked = ContextModel(
        replace(model.config, block_size=block_size),
        model.ego_schema,
        model.social_schema,
        model.spaces,
        model.n_fit,
    )
    np.testing.assert_array_equal(blocked.encode(table)[1], z_s)
    np.testing.assert_array_equal(blocked.predict(table)[0], c_e)
