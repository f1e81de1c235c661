from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from splits_testdata import make_agents, make_scenario, write_inputs

from longcomp_bench.cli.main import main
from longcomp_bench.splits import load_split


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("inputs")
    return write_inputs(make_agents(n_scenarios=60, agents_per_scenario=5, n_clusters=5), root)


def test_make_verify_and_stats(inputs, tmp_path: Path, capsys) -> None:
    feats, ctx = inputs
    out = tmp_path / "splits"
    argv = [
        "make-splits",
        "--features",
        str(feats),
        "--contexts",
        str(ctx),
        "--setting",
        "both",
        "--out",
        str(out),
        "--seed",
        "0",
        "--dataset",
        "toy",
    ]
    assert main(argv) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"wrote closed_world, open_world manifests of toy v1 to {out}"
    card = json.loads((out / "toy" / "v1" / "closed_world.card.json").read_text())
    assert card["command"].startswith("longcomp make-splits --features ")
    assert card["config"]["seed"] == 0

    assert main(["verify-splits", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"verified 2 manifests in {out}"
    assert lines[0].startswith("ok toy closed_world v1:")

    assert main(["split-stats", str(out), "--out", str(tmp_path / "report")]) == 0
    text = capsys.readouterr().out
    assert "== toy v1 closed_world" in text and "test_unseen" in text
    assert (
        text.strip().splitlines()[-1]
        == f"statistics of 2 manifests in {out}; reports in {tmp_path / 'report'}"
    )
    assert (tmp_path / "report" / "toy_v1_open_world.composition.png").is_file()

    # Same inputs again: no new version; another seed: version 2.
    assert main(argv) == 0
    assert "toy v1" in capsys.readouterr().out
    assert main([*argv[:-4], "--seed", "4", "--dataset", "toy", "--setting", "open_world"]) == 0
    assert capsys.readouterr().out.strip().endswith(f"open_world manifests of toy v2 to {out}")
    assert load_split("open_world", "train", dataset="toy", splits_dir=out).version == "2"


def test_errors_exit_with_one(inputs, tmp_path: Path, capsys) -> None:
    feats, ctx = inputs
    out = tmp_path / "splits"
    assert main(["make-splits", "--features", str(feats), "--contexts", str(ctx), "--out", str(out)]) == 1
    assert "--dataset" in capsys.readouterr().err
    assert main(["verify-splits", str(tmp_path / "empty")]) == 1
    assert "registers no manifest" in capsys.readouterr().err
    main(
        [
            "make-splits",
            "--features",
            str(feats),
            "--contexts",
            str(ctx),
            "--out",
            str(out),
            "--dataset",
            "toy",
        ]
    )
    target = out / "toy" / "v1" / "open_world.parquet"
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["verify-splits", str(out)]) == 1
    assert "was modified" in capsys.readouterr().err


def test_db_gives_dataset_and_fingerprint(inputs, tmp_path: Path, capsys) -> None:
    database = pytest.importorskip("longcomp_bench.io.database")
    feats, ctx = inputs
    ids = sorted(set(pq.read_table(ctx, columns=["scenario_id"]).column("scenario_id").to_pylist()))
    base = [
        "make-splits",
        "--features",
        str(feats),
        "--contexts",
        str(ctx),
        "--out",
        str(tmp_path / "splits"),
    ]
    partial = database.write_database(
        [make_scenario(s, [100]) for s in ids[:-3]], tmp_path / "partial", progress=False
    )
    assert main([*base, "--db", str(partial)]) == 1
    assert f"3 of {len(ids)} scenarios" in capsys.readouterr().err
    db = database.write_database([make_scenario(s, [100]) for s in ids], tmp_path / "db", progress=False)
    assert main([*base, "--db", str(db)]) == 0
    card = json.loads((tmp_path / "splits" / "toy" / "v1" / "open_world.card.json").read_text())
    assert card["source"]["database_fingerprint"] == database.database_fingerprint(db)
    assert "--db" in card["command"]
