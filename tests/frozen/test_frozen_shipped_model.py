"""A benchmark ships the context model that labelled it, and regenerates with it on any CPU.

A small benchmark is built here the way every version from v2 on is: the context model is
fitted once and shipped beside the manifests, with each file's sha256 in the cards. Regenerating
it from its recipe with that model must reproduce the labels and splits. "Any CPU" is simulated
by the switches that make torch and MKL take other kernel paths than this machine's default
(``ATEN_CPU_CAPABILITY``, ``MKL_CBWR``) and by the torch thread count: each of them changes the
float rounding of training here, and labelling with the shipped model must not care.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.cli.main import main
from longcomp_bench.contexts import ContextConfig
from longcomp_bench.contexts.pipeline import label_features
from longcomp_bench.errors import ManifestError
from longcomp_bench.features import FeatureConfig
from longcomp_bench.features.pipeline import characterize_database
from longcomp_bench.frozen import FrozenRecipe, compare_to_frozen
from longcomp_bench.splits import load_split
from longcomp_bench.splits.build import build_settings
from longcomp_bench.splits.context_model import CONTEXT_MODEL_DIR, load_context_model
from longcomp_bench.synth import write_synthetic_database

RECIPE = FrozenRecipe(dataset="longcomp-ship", version="1", scenarios=40)
FAST = replace(ContextConfig(), size="small", pretrain_epochs=4, dec_epochs=2, n_fits=2)
# Kernel paths other than this machine's default, as another CPU would take them.
OTHER_CPUS = (
    {"ATEN_CPU_CAPABILITY": "default"},
    {"MKL_CBWR": "COMPATIBLE"},
    {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE", "OMP_NUM_THREADS": "2"},
)


pytestmark = pytest.mark.filterwarnings("ignore::longcomp_bench.contexts.ContextFallbackWarning")


@pytest.fixture(scope="module")
def benchmark(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference build: 40 synthetic scenarios, a fitted model shipped with the manifests."""
    work = tmp_path_factory.mktemp("reference")
    db = write_synthetic_database(work / "db", RECIPE.scenarios, seed=RECIPE.synth_seed)
    features = characterize_database(db, work / "features", FeatureConfig(), agents=RECIPE.agents)
    contexts = label_features(features, work / "contexts", FAST, progress=False)
    build_settings(
        features,
        contexts,
        work / "splits",
        config=RECIPE.split_config,
        dataset=RECIPE.dataset,
        version=RECIPE.version,
        db=db,
    )
    return work


def _regenerate_in_subprocess(benchmark: Path, work: Path, env: dict[str, str]) -> Path:
    """``regenerate`` with the shipped model in a fresh process whose kernels follow ``env``."""
    code = (
        "import sys, json; from longcomp_bench.frozen import FrozenRecipe, regenerate; "
        "r = FrozenRecipe(**json.loads(sys.argv[1])); "
        "regenerate(r, sys.argv[2], workers=1, progress=False, refit=False, splits_dir=sys.argv[3])"
    )
    recipe = {"dataset": RECIPE.dataset, "version": RECIPE.version, "scenarios": RECIPE.scenarios}
    subprocess.run(
        [sys.executable, "-c", code, json.dumps(recipe), str(work), str(benchmark / "splits")],
        check=True,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
    )
    return work / "splits"


def test_the_cards_record_the_shipped_model_and_its_environment(benchmark: Path) -> None:
    split = load_split(
        "closed_world", "train", RECIPE.dataset, RECIPE.version, splits_dir=benchmark / "splits"
    )
    entry = split.card["context_model"]
    folder = Path(split.manifest_path).parent / entry["folder"]
    assert entry["folder"] == CONTEXT_MODEL_DIR and set(entry["files"]) == {
        p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()
    }
    assert entry["environment"]["software"]["torch"] and split.card["environment"]["software"]["numpy"]
    # Labelling-only: encoders without decoders, a few hundred kB here.
    weights = np.load(next(folder.rglob("weights.npz")))
    assert any(k.startswith("ae.encoder.") for k in weights.files)
    assert not any(k.startswith("ae.decoder.") for k in weights.files)
    assert entry["bytes"] == sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def test_the_shipped_model_labels_exactly_as_the_benchmark_was_labelled(
    benchmark: Path, tmp_path: Path
) -> None:
    model = load_context_model(RECIPE.dataset, RECIPE.version, splits_dir=benchmark / "splits")
    out = label_features(benchmark / "features", tmp_path / "relabelled", model=model, progress=False)
    fresh = json.loads((tmp_path / "relabelled" / "report.json").read_text())
    import pyarrow.parquet as pq

    a, b = pq.read_table(out), pq.read_table(benchmark / "contexts" / "contexts.parquet")
    for column in ("c_e", "c_s"):
        assert a.column(column).to_pylist() == b.column(column).to_pylist()
    np.testing.assert_array_equal(
        np.stack(a.column("z_e").to_numpy(zero_copy_only=False)),
        np.stack(b.column("z_e").to_numpy(zero_copy_only=False)),
    )  # same machine
    assert fresh["near_border"] == {"ego": 0, "social": 0}


def test_a_modified_shipped_model_is_refused(benchmark: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "splits"
    shutil.copytree(benchmark / "splits", copy)
    target = next((copy / RECIPE.dataset / "v1" / CONTEXT_MODEL_DIR).rglob("scaler.npz"))
    data = bytearray(target.read_bytes())
    data[-20] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(ManifestError, match="the shipped context model was modified"):
        load_context_model(RECIPE.dataset, RECIPE.version, splits_dir=copy)


@pytest.mark.parametrize("env", OTHER_CPUS, ids=lambda e: ",".join(f"{k}={v}" for k, v in e.items()))
def test_regenerating_with_the_shipped_model_reproduces_labels_and_splits_on_other_kernels(
    benchmark: Path, tmp_path: Path, env: dict[str, str]
) -> None:
    """The issue's guarantee for every frozen version: >= 99.9% of labels and >= 99.5% of split
    assignments. Labels are computed in float64, so here they match exactly."""
    regenerated = _regenerate_in_subprocess(benchmark, tmp_path / "work", env)
    report = compare_to_frozen(regenerated, RECIPE, frozen_dir=benchmark / "splits")
    for setting, result in report.items():
        assert result["same_agents"], (setting, result)
        assert result["c_e_agreement"] >= 0.999 and result["c_s_agreement"] >= 0.999, (setting, result)
        assert result["split_agreement"] >= 0.995, (setting, result)
        assert result["difficulty_class_agreement"] == 1.0
    near = json.loads((tmp_path / "work" / "contexts" / "report.json").read_text())["near_border"]
    assert near == {"ego": 0, "social": 0}


def test_label_cli_takes_a_benchmark_name_or_a_model_folder(
    benchmark: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.setenv("LONGCOMP_SPLITS", str(benchmark / "splits"))
    assert (
        main(
            [
                "label",
                str(benchmark / "features"),
                "--out",
                str(tmp_path / "a"),
                "--model",
                f"{RECIPE.dataset}/v{RECIPE.version}",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "label",
                str(benchmark / "features"),
                "--out",
                str(tmp_path / "b"),
                "--model",
                str(benchmark / "contexts" / "model"),
            ]
        )
        == 0
    )
    assert (tmp_path / "a" / "contexts.parquet").read_bytes() == (
        tmp_path / "b" / "contexts.parquet"
    ).read_bytes()
    assert (
        main(
            [
                "label",
                str(benchmark / "features"),
                "--out",
                str(tmp_path / "c"),
                "--model",
                "longcomp-synth/v1",
            ]
        )
        == 1
    )
    assert "frozen before context models were shipped" in capsys.readouterr().err
