"""The labelling job: co-occurrence, cluster sizes, label order, and the files label_table writes."""

from __future__ import annotations

import json
import warnings
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.contexts import (
    ContextConfig,
    ContextFallbackWarning,
    ContextModel,
    cluster_sizes,
    cooccurrence,
    label_table,
    make_planted_features,
    read_contexts,
    sort_labels,
)
from longcomp_bench.contexts import model as model_module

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


def test_sort_labels_orders_by_type_then_cluster_number() -> None:
    labels = ["CYCLIST/0", "VEHICLE/10", "VEHICLE/2", "PEDESTRIAN/1", "VEHICLE/2", "OTHER/1"]
    assert sort_labels(labels) == ["VEHICLE/2", "VEHICLE/10", "PEDESTRIAN/1", "CYCLIST/0", "OTHER/1"]


def test_cooccurrence_counts_every_pair() -> None:
    rng = np.random.default_rng(0)
    c_e = np.array([f"VEHICLE/{i}" for i in rng.integers(0, 4, 300)] + ["CYCLIST/0"] * 5)
    c_s = np.array([f"VEHICLE/{i}" for i in rng.integers(0, 3, 300)] + ["CYCLIST/1"] * 5)
    matrix = cooccurrence(c_e, c_s)
    pairs = Counter(zip(c_e.tolist(), c_s.tolist()))
    for i, row in enumerate(matrix.rows):
        for j, col in enumerate(matrix.cols):
            assert matrix.counts[i, j] == pairs.get((row, col), 0)
    assert matrix.counts.sum() == c_e.size
    block = matrix.for_type("CYCLIST")
    assert block.rows == ("CYCLIST/0",) and block.cols == ("CYCLIST/1",) and block.counts.tolist() == [[5]]
    assert json.loads(json.dumps(matrix.to_dict()))["counts"] == matrix.counts.tolist()


def test_cluster_sizes() -> None:
    assert cluster_sizes(np.array(["VEHICLE/1", "VEHICLE/0", "VEHICLE/1"])) == {
        "VEHICLE/0": 1,
        "VEHICLE/1": 2,
    }


def test_label_table_writes_contexts_model_report_config(tmp_path: Path) -> None:
    planted = make_planted_features({"VEHICLE": 120, "PEDESTRIAN": 20}, n_groups=3, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        path = label_table(planted.table, tmp_path, TINY, progress=False)
    assert path == tmp_path / "contexts.parquet"
    contexts = read_contexts(path)
    np.testing.assert_array_equal(contexts.scenario_id, planted.table.scenario_id)
    np.testing.assert_array_equal(contexts.track_id, planted.table.track_id)
    model = ContextModel.load(tmp_path / "model")
    c_e, c_s = model.predict(planted.table)
    np.testing.assert_array_equal(contexts.c_e, c_e)
    np.testing.assert_array_equal(contexts.c_s, c_s)
    np.testing.assert_array_equal(contexts.z_e, model.encode(planted.table)[0])
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["n_agents"] == 140
    assert set(report["silhouettes"]) == {
        "ego/VEHICLE",
        "social/VEHICLE",
        "ego/PEDESTRIAN",
        "social/PEDESTRIAN",
    }
    assert report["methods"]["ego/PEDESTRIAN"] == "pca_fallback"
    assert sum(report["cluster_sizes"]["ego"].values()) == 140
    counts = np.array(report["cooccurrence"]["counts"])
    assert counts.sum() == 140 and counts.shape == (
        len(report["cooccurrence"]["rows"]),
        len(report["cooccurrence"]["cols"]),
    )
    assert ContextConfig.from_dict(json.loads((tmp_path / "config.json").read_text())) == TINY


def test_label_features_reads_the_features_folder(tmp_path: Path) -> None:
    store = pytest.importorskip("longcomp_bench.features.store")
    planted = make_planted_features({"VEHICLE": 120}, n_groups=3, seed=2)
    store.write_features(planted.table, tmp_path / "features")
    from longcomp_bench.contexts import label_features

    path = label_features(tmp_path / "features", tmp_path / "contexts", TINY, progress=False)
    assert len(read_contexts(path)) == 120


def test_rerunning_gives_byte_identical_outputs(tmp_path: Path) -> None:
    planted = make_planted_features({"VEHICLE": 60}, n_groups=3, seed=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        label_table(planted.table, tmp_path / "a", TINY, progress=False)
        label_table(planted.table, tmp_path / "b", TINY, progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) > 5
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_an_interrupted_job_resumes_from_its_checkpoints(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    planted = make_planted_features({"VEHICLE": 60, "PEDESTRIAN": 40}, n_groups=3, seed=5)
    label_table(planted.table, tmp_path / "fresh", TINY, progress=False)
    # Fit only the first space, as if the job had been killed after it.
    calls = []
    original = model_module._fit_space

    def fit_once(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt
        calls.append(args[:2])
        return original(*args, **kwargs)

    monkeypatch.setattr(model_module, "_fit_space", fit_once)
    with pytest.raises(KeyboardInterrupt):
        label_table(planted.table, tmp_path / "resumed", TINY, progress=False)
    assert calls == [("ego", "VEHICLE")]
    # The rerun refits the other three spaces only, and the outputs equal a fresh run's.
    refitted = []
    monkeypatch.setattr(
        model_module, "_fit_space", lambda *a, **k: refitted.append(a[:2]) or original(*a, **k)
    )
    label_table(planted.table, tmp_path / "resumed", TINY, progress=False)
    assert refitted == [("social", "VEHICLE"), ("ego", "PEDESTRIAN"), ("social", "PEDESTRIAN")]
    for name in ("contexts.parquet", "report.json", "model/spaces.json", "model/00_ego_VEHICLE/weights.npz"):
        assert (tmp_path / "fresh" / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes(), name
    # A changed config is a different job: nothing is reused.
    refitted.clear()
    label_table(planted.table, tmp_path / "resumed", replace(TINY, seed=1), progress=False)
    assert len(refitted) == 4
