"""The frozen longcomp-synth v1 manifests: shipped, verified on load, and regenerable."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench import load_split
from longcomp_bench.frozen import recipe
from longcomp_bench.resources import splits_dir
from longcomp_bench.splits.invariants import check_manifest_invariants

SETTINGS = ("closed_world", "open_world")
SPLITS = ("train", "val", "test_seen", "test_unseen")
REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("setting", SETTINGS)
def test_frozen_manifests_load_and_partition_the_agents(setting: str) -> None:
    parts = {name: load_split(setting, name, version="1") for name in SPLITS}
    card = parts["train"].card
    assert card["dataset"] == "longcomp-synth" and str(card["version"]) == "1"
    sizes = {name: len(split) for name, split in parts.items()}
    assert sizes == {name: card["counts"][name] for name in SPLITS}
    keys = np.concatenate(
        [
            np.char.add(
                np.char.add(p.manifest.column("scenario_id").to_numpy(zero_copy_only=False).astype(str), "/"),
                p.manifest.column("track_id").to_numpy().astype(str),
            )
            for p in parts.values()
        ]
    )
    assert len(np.unique(keys)) == len(keys) == card["source"]["agents"]
    assert check_manifest_invariants(_whole(parts), setting)
    assert sum(sizes.values()) >= 5000  # several thousand focal agents, as the benchmark promises
    seen_pairs = {
        (e, s)
        for name in ("train", "val", "test_seen")
        for e, s in zip(
            parts[name].manifest.column("c_e").to_pylist(), parts[name].manifest.column("c_s").to_pylist()
        )
    }
    unseen = parts["test_unseen"].manifest
    unseen_pairs = set(zip(unseen.column("c_e").to_pylist(), unseen.column("c_s").to_pylist()))
    assert unseen_pairs and not unseen_pairs & seen_pairs
    train = parts["train"].manifest
    train_e, train_s = set(train.column("c_e").to_pylist()), set(train.column("c_s").to_pylist())
    if setting == "closed_world":
        assert all(e in train_e and s in train_s for e, s in unseen_pairs)
    else:
        assert all(e not in train_e or s not in train_s for e, s in unseen_pairs)


def _whole(parts: dict) -> object:
    import pyarrow as pa

    return pa.concat_tables([p.manifest for p in parts.values()])


def test_registry_lists_the_frozen_manifests_with_their_hashes() -> None:
    registry = json.loads((splits_dir() / "registry.json").read_text())
    text = json.dumps(registry)
    for setting in SETTINGS:
        assert load_split(setting, "val", version="1").sha256 in text


def test_wheel_ships_the_manifests_and_load_split_works_installed(tmp_path: Path) -> None:
    """Build a wheel, install it into an isolated target, and load a split from outside the repo."""
    pytest.importorskip("hatchling")
    wheel_dir = tmp_path / "wheel"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(REPO),
        ],
        check=True,
    )
    wheel = next(wheel_dir.glob("longcomp_bench-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "longcomp_bench/_data/splits/registry.json" in names
    assert any(n.endswith("longcomp-synth/v1/closed_world.parquet") for n in names)
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
    )
    code = (
        "import longcomp_bench, sys; from longcomp_bench import load_split; "
        "s = load_split('closed_world', 'test_unseen', version='1'); "
        "assert '_data' in str(longcomp_bench.resources.splits_dir()), longcomp_bench.resources.splits_dir(); "
        "print(len(s), s.sha256)"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    done = subprocess.run(
        [sys.executable, "-c", "import longcomp_bench.resources;" + code],
        cwd=tmp_path,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    n, sha = done.stdout.split()
    assert int(n) == len(load_split("closed_world", "test_unseen", version="1"))
    assert sha == load_split("closed_world", "test_unseen", version="1").sha256


@pytest.fixture(scope="module")
def regenerated_v1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """v1's database and features from the generator seed, run once for the tests below (about
    2 minutes). v1 predates shipped context models, so its labels cannot be recomputed here; what
    is checked is what the chain computes exactly or up to float64 rounding."""
    from longcomp_bench.features import FeatureConfig
    from longcomp_bench.features.pipeline import characterize_database
    from longcomp_bench.frozen import materialize
    from longcomp_bench.parallel import get_executor

    frozen = recipe("longcomp-synth", "1")
    work = tmp_path_factory.mktemp("v1")
    materialize(frozen, work / "db", workers=2, progress=False)
    characterize_database(
        work / "db",
        work / "features",
        FeatureConfig(),
        agents=frozen.agents,
        executor=get_executor("process", workers=2, progress=False),
    )
    return work


@pytest.mark.slow
def test_regenerating_v1_reproduces_its_agents_and_their_difficulty(regenerated_v1: Path) -> None:
    """The generator and the characterization from the seed: the same focal agents, their Kalman
    difficulty within 1e-6 m (the generator's float64 trigonometry comes from the CPU's vector math
    library, which rounds differently on AVX-512 than on AVX2) and the same difficulty classes.
    The labels need the context model that produced them, which v1 does not ship: refitting it on
    another CPU gives other labels (docs/regenerating_splits.md measures how far)."""
    import pyarrow as pa

    from longcomp_bench.features.store import read_features

    features = read_features(regenerated_v1 / "features")
    frozen = pa.concat_tables([load_split("closed_world", name, version="1").manifest for name in SPLITS])
    mine = {(s, int(t)): row for row, (s, t) in enumerate(zip(features.scenario_id, features.track_id))}
    keys = list(zip(frozen.column("scenario_id").to_pylist(), frozen.column("track_id").to_pylist()))
    assert set(mine) == set(keys)
    rows = np.array([mine[k] for k in keys])
    for i, horizon in enumerate(("kalman_2s", "kalman_4s", "kalman_6s")):
        np.testing.assert_allclose(
            features.kalman[rows, i], frozen.column(horizon).to_numpy(), rtol=0, atol=1e-6
        )
    assert features.difficulty_class[rows].tolist() == frozen.column("difficulty_class").to_pylist()


@pytest.mark.slow
def test_briefly_trained_default_mtr_beats_constant_velocity_on_test_seen(
    regenerated_v1: Path, tmp_path: Path
) -> None:
    """The default ~2.5M-parameter MTR (cpu preset), trained 120 steps of batch 32 (about two
    minutes on two cores), against constant velocity on the frozen closed-world test_seen."""
    from dataclasses import replace

    from longcomp_bench.baselines.mtr.model import TARGET_PARAMETERS
    from longcomp_bench.baselines.runner import preset, run_baseline

    db = regenerated_v1 / "db"
    headline, record = {}, {}
    for method in ("constant_velocity", "mtr"):
        config = preset("cpu", method, "closed_world", version="1")
        config = replace(config, train=replace(config.train, epochs=1, max_steps=120, device="cpu"))
        run_json = run_baseline(config, tmp_path / method, db, progress=False)
        record[method] = json.loads(run_json.read_text())
        headline[method] = record[method]["headline"]["test_seen"]
    assert abs(record["mtr"]["num_parameters"] - TARGET_PARAMETERS) <= 0.1 * TARGET_PARAMETERS
    assert record["mtr"]["history"][0]["steps"] == 120
    print({m: {k: round(v, 3) for k, v in h.items() if v is not None} for m, h in headline.items()})
    for metric in ("min_ade", "min_fde", "brier_min_fde"):
        assert headline["mtr"][metric] < headline["constant_velocity"][metric], metric


@pytest.mark.slow
def test_materialize_v1_checks_the_regenerated_database_against_the_cards(
    regenerated_v1: Path, capsys
) -> None:
    """`longcomp materialize longcomp-synth/v1` on the chain's database: every shard is already there,
    so it only checks. On a CPU whose vector math rounds the generator as v1's did, the fingerprint
    matches; elsewhere (AVX2 against v1's AVX-512) every manifest agent's difficulty is recomputed
    and must match up to rounding, and the command says the database is not byte-identical."""
    from longcomp_bench.cli.main import main
    from longcomp_bench.frozen import card_fingerprint, materialize
    from longcomp_bench.io.database import database_fingerprint

    frozen = recipe("longcomp-synth", "1")
    expected, actual = card_fingerprint(frozen), database_fingerprint(regenerated_v1 / "db")
    done = materialize(frozen, regenerated_v1 / "db", progress=False)
    assert done.exact == (actual == expected) and done.fingerprint == actual
    assert main(["materialize", "longcomp-synth/v1", "--out", str(regenerated_v1 / "db")]) == 0
    out = capsys.readouterr().out.strip()
    if done.exact:
        assert out.endswith(f"(fingerprint {expected[:16]}..., as its split cards record: byte-identical)")
    else:
        assert done.content is not None and done.content.ok and done.content.agents == 11509
        assert done.content.kalman_max_abs_diff_m <= 1e-6 and "difficulty classes identical" in out
        print(
            f"v1 database reproduced up to rounding: Kalman within {done.content.kalman_max_abs_diff_m:.2e} m"
        )
