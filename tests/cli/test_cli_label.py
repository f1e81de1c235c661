"""``longcomp label``: arguments, outputs, figures, the summary line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib.image as mpimg
import pytest

from longcomp_bench.cli.main import main
from longcomp_bench.contexts import make_planted_features, read_contexts


@pytest.fixture
def features_dir(tmp_path: Path) -> Path:
    store = pytest.importorskip("longcomp_bench.features.store")
    # Few agents per type: every space takes the fast PCA fallback; the CLI plumbing is what is tested.
    planted = make_planted_features({"VEHICLE": 40, "PEDESTRIAN": 12}, n_groups=3, seed=0)
    store.write_features(planted.table, tmp_path / "features")
    return tmp_path / "features"


def test_label_writes_contexts_report_model_and_figures(
    features_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "umap", None)  # PCA projections: fast, no numba compilation
    out = tmp_path / "contexts"
    rc = main(
        [
            "label",
            str(features_dir),
            "--out",
            str(out),
            "--k",
            "5",
            "--latent",
            "8",
            "--seed",
            "3",
            "--figures",
            str(tmp_path / "figs"),
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    last = captured.out.strip().splitlines()[-1]
    assert captured.err.count("longcomp label: warning:") == 4  # 2 axes x 2 types, all fallbacks
    assert "labelled 52 agents" in last and str(out / "contexts.parquet") in last and "2 figures" in last
    contexts = read_contexts(out)
    assert contexts.z_e.shape == (52, 8)
    assert {label.rpartition("/")[2] for label in contexts.c_e} <= {str(i) for i in range(5)}
    report = json.loads((out / "report.json").read_text())
    assert report["model"]["config"]["seed"] == 3 and report["model"]["config"]["n_clusters"] == 5
    assert (out / "model" / "spaces.json").is_file()
    for name in ("latent_projections.png", "cooccurrence.png"):
        assert mpimg.imread(tmp_path / "figs" / name).ndim == 3


def test_db_without_figures_is_refused(features_dir: Path, tmp_path: Path) -> None:
    assert main(["label", str(features_dir), "--out", str(tmp_path / "o"), "--db", str(tmp_path)]) == 2


def test_missing_features_folder_fails_cleanly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("longcomp_bench.features.store")
    assert main(["label", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 1
    assert "nothing" in capsys.readouterr().err
