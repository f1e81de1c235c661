"""Context figures: projections, co-occurrence heatmap, Fig. 3-style example grids, the writer."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from viz_scenes import make_scene

from longcomp_bench.contexts import ContextTable, write_contexts
from longcomp_bench.errors import MissingDependencyError
from longcomp_bench.viz import (
    VizError,
    plot_cluster_examples,
    plot_cooccurrence,
    plot_latent_projections,
    project_latents,
    select_cluster_examples,
    write_context_figures,
)
from longcomp_bench.viz import contexts as viz_contexts


def _contexts(n_per_type: int = 120, k: int = 4) -> ContextTable:
    rng = np.random.default_rng(0)
    rows = []
    for object_type in ("VEHICLE", "PEDESTRIAN"):
        g_e, g_s = rng.integers(0, k, n_per_type), rng.integers(0, k, n_per_type)
        rows.append((object_type, g_e, g_s))
    types_ = np.concatenate([[t] * n_per_type for t, _, _ in rows])
    g_e = np.concatenate([g for _, g, _ in rows])
    g_s = np.concatenate([g for _, _, g in rows])
    centres = rng.normal(size=(k, 16)) * 5
    n = types_.size
    return ContextTable(
        scenario_id=np.array([f"scn{i // 4:03d}" for i in range(n)]),
        track_id=np.array([10 + i % 4 for i in range(n)], dtype=np.int64),
        object_type=types_,
        c_e=np.char.add(np.char.add(types_, "/"), g_e.astype(str)),
        c_s=np.char.add(np.char.add(types_, "/"), g_s.astype(str)),
        z_e=(centres[g_e] + rng.normal(size=(n, 16))).astype(np.float32),
        z_s=(centres[g_s] + rng.normal(size=(n, 16))).astype(np.float32),
    )


def _scenarios(contexts: ContextTable) -> dict:
    return {
        sid: make_scene(sid, contexts.track_id[contexts.scenario_id == sid].tolist(), seed=i)
        for i, sid in enumerate(sorted(set(contexts.scenario_id.tolist())))
    }


def _assert_png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 2000
    image = mpimg.imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 100


def test_pca_projection_matches_numpy() -> None:
    z = np.random.default_rng(1).normal(size=(50, 6)) * np.array([5, 3, 1, 1, 1, 1])
    proj, method = project_latents(z, "pca")
    assert method == "pca" and proj.shape == (50, 2)
    centred = z - z.mean(axis=0)
    eigvals, eigvecs = np.linalg.eigh(np.cov(centred.T))
    top = eigvecs[:, ::-1][:, :2]
    expected = centred @ top
    np.testing.assert_allclose(np.abs(proj), np.abs(expected), rtol=1e-6, atol=1e-8)


def test_umap_is_used_when_installed_and_required_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {}

    class FakeUMAP:
        def __init__(
            self, n_components: int, n_neighbors: int, min_dist: float, random_state: int, n_jobs: int
        ):
            calls.update(n_components=n_components, random_state=random_state, n_neighbors=n_neighbors)

        def fit_transform(self, z: np.ndarray) -> np.ndarray:
            return z[:, :2] * 2.0

    monkeypatch.setitem(sys.modules, "umap", types.SimpleNamespace(UMAP=FakeUMAP))
    z = np.arange(40.0).reshape(10, 4)
    proj, method = project_latents(z, "auto", seed=3)
    assert method == "umap" and calls == {"n_components": 2, "random_state": 3, "n_neighbors": 9}
    np.testing.assert_array_equal(proj, z[:, :2] * 2.0)

    monkeypatch.setitem(sys.modules, "umap", None)  # import umap now raises ImportError
    assert project_latents(z, "auto")[1] == "pca"
    with pytest.raises(MissingDependencyError, match="umap-learn"):
        project_latents(z, "umap")


def test_latent_projection_figure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "umap", None)
    path = plot_latent_projections(_contexts(), tmp_path / "latents.png", "auto")
    _assert_png(path)


def test_cooccurrence_figure(tmp_path: Path) -> None:
    _assert_png(plot_cooccurrence(_contexts(), tmp_path / "cooc.png"))


def test_example_selection_varies_the_paired_context() -> None:
    contexts = _contexts()
    for axis in ("ego", "social"):
        groups = select_cluster_examples(contexts, axis, n_contexts=3, n_examples=4, seed=0)
        assert len(groups) == 3
        assert {g.fixed_label.split("/")[0] for g in groups} == {"VEHICLE", "PEDESTRIAN"}  # both types shown
        fixed, paired = (contexts.c_e, contexts.c_s) if axis == "ego" else (contexts.c_s, contexts.c_e)
        for group in groups:
            rows = np.array(group.rows)
            assert len(rows) == 4 and np.unique(rows).size == 4
            assert (fixed[rows] == group.fixed_label).all()
            assert np.unique(paired[rows]).size == 4  # every example has a different paired context
    assert select_cluster_examples(contexts, "ego", seed=0) == select_cluster_examples(
        contexts, "ego", seed=0
    )


def test_example_grid_figure(tmp_path: Path) -> None:
    contexts = _contexts(n_per_type=40)
    path = plot_cluster_examples(contexts, _scenarios(contexts), tmp_path / "examples.png", n_contexts=2)
    _assert_png(path)
    with pytest.raises(VizError, match="not in the scenario database"):
        plot_cluster_examples(contexts, {}, tmp_path / "missing.png", n_contexts=1)


def test_write_context_figures_from_a_parquet(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "umap", None)
    contexts = _contexts(n_per_type=40)
    write_contexts(contexts, tmp_path / "ctx")
    written = write_context_figures(tmp_path / "ctx", tmp_path / "figs", _scenarios(contexts))
    assert [p.name for p in written] == [
        viz_contexts.LATENT_FIGURE,
        viz_contexts.COOCCURRENCE_FIGURE,
        viz_contexts.EXAMPLES_FIGURE,
    ]
    for path in written:
        _assert_png(path)
    assert len(write_context_figures(contexts, tmp_path / "figs2")) == 2  # no scenarios: no example grid
