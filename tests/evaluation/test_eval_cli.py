"""The verbs: evaluate, validate, gt-cache and export av2, through ``longcomp_bench.cli.main``."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from eval_testdata import make_gt, make_scenario, predictions_for

from longcomp_bench.cli.main import main
from longcomp_bench.evaluation.api import file_sha256
from longcomp_bench.evaluation.groundtruth import GroundTruth
from longcomp_bench.io.scenario import track_id_to_int


def test_evaluate_and_validate(tmp_path, capsys):
    gt = make_gt(60)
    gt_path = gt.save(tmp_path / "gt.npz")
    seen = predictions_for(gt, "test_seen").write(tmp_path / "seen.npz")
    unseen = predictions_for(gt, "test_unseen").write(tmp_path / "unseen.parquet")
    out = tmp_path / "results.json"
    assert (
        main(
            ["evaluate", str(seen), str(unseen), "--gt", str(gt_path), "--out", str(out), "--bootstrap", "20"]
        )
        == 0
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"wrote results of noisy on closed_world/test_seen+test_unseen (60 agents) to {out}"
    assert any("generalization gap" in line for line in lines)
    assert set(json.loads(out.read_text())["splits"]) == {"test_seen", "test_unseen"}

    assert main(["validate", str(unseen), "--gt", str(gt_path), "--split", "test_unseen"]) == 0
    assert "valid submission for closed_world/test_unseen (30 agents" in capsys.readouterr().out


def test_invalid_submission_exits_1_with_the_reason(tmp_path, capsys):
    gt = make_gt(30)
    gt_path = gt.save(tmp_path / "gt.npz")
    sub = predictions_for(gt, "test_unseen")
    path = sub.take(np.arange(1, len(sub))).write(tmp_path / "s.npz")
    code = main(
        [
            "evaluate",
            str(path),
            "--split",
            "test_unseen",
            "--gt",
            str(gt_path),
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    assert code == 1
    assert "SubmissionError" in capsys.readouterr().err and not (tmp_path / "r.json").exists()


def test_gt_cache_from_a_manifest_and_database(tmp_path, capsys):
    from longcomp_bench.io.database import write_database

    scenarios = [make_scenario(f"s{i}", ["3", "4"], ["VEHICLE", "VEHICLE"], seed=i) for i in range(3)]
    db = write_database(scenarios, tmp_path / "db", progress=False)
    n = 6
    pq.write_table(
        pa.table(
            {
                "scenario_id": [f"s{i // 2}" for i in range(n)],
                "track_id": pa.array([track_id_to_int(t) for t in ("3", "4")] * 3, pa.int64()),
                "object_type": ["VEHICLE"] * n,
                "split": ["test_seen", "test_unseen"] * 3,
                "c_e": ["V/0"] * n,
                "c_s": ["V/1"] * n,
                "kalman_2s": [0.5] * n,
                "kalman_4s": [1.0] * n,
                "kalman_6s": [2.0] * n,
                "kalman_mean": [1.0] * n,
                "difficulty_class": ["easy"] * n,
            }
        ),
        tmp_path / "m.parquet",
    )
    out = tmp_path / "gt.npz"
    args = [
        "gt-cache",
        "--setting",
        "closed_world",
        "--split",
        "test_seen",
        "test_unseen",
        "--db",
        str(db),
        "--manifest",
        str(tmp_path / "m.parquet"),
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith(f"to {out}")
    gt = GroundTruth.load(out, expected_sha256=file_sha256(tmp_path / "m.parquet"))
    assert len(gt) == 6 and gt.setting == "closed_world"
    assert not (tmp_path / "gt.npz.parts").exists()  # the resumable shards are gone once the cache is written


def test_export_av2(tmp_path, capsys):
    sub = predictions_for(make_gt(12), None).write(tmp_path / "s.npz")
    out = tmp_path / "av2.parquet"
    assert main(["export", "av2", str(sub), "--out", str(out), "--layout", "av2-0.2"]) == 0
    assert capsys.readouterr().out.strip().endswith(f"to {out}")
    assert pq.read_table(out).num_rows == 12 * 6
    # The default av2-0.3 layout holds one probability vector per scenario: these agents differ.
    assert main(["export", "av2", str(sub), "--out", str(tmp_path / "x.parquet")]) == 1
    assert "layout av2-0.2" in capsys.readouterr().err
    assert (
        main(
            [
                "export",
                "av2",
                str(sub),
                "--out",
                str(tmp_path / "x.parquet"),
                "--layout",
                "av2-0.2",
                "--horizon",
                "80",
            ]
        )
        == 1
    )
    assert "exactly 60 future steps" in capsys.readouterr().err and not (tmp_path / "x.parquet").exists()


def _manifest_file(gt: GroundTruth, path) -> str:
    """A manifest parquet of ``gt``'s agents (another file, hence another sha256 than the cache's)."""
    pq.write_table(
        pa.table(
            {
                "scenario_id": gt.scenario_id.tolist(),
                "track_id": pa.array(gt.track_id, pa.int64()),
                "object_type": gt.object_type.tolist(),
                "split": gt.split.tolist(),
                "c_e": gt.c_e.tolist(),
                "c_s": gt.c_s.tolist(),
                "kalman_2s": gt.kalman[:, 0],
                "kalman_4s": gt.kalman[:, 1],
                "kalman_6s": gt.kalman[:, 2],
                "kalman_mean": gt.kalman_mean,
                "difficulty_class": gt.difficulty_class.tolist(),
            }
        ),
        path,
    )
    return file_sha256(path)


def test_gt_with_a_manifest_is_checked_against_it_not_ignored(tmp_path, capsys):
    gt = make_gt(30)
    gt_path = gt.save(tmp_path / "gt.npz")
    sub = predictions_for(gt, "test_unseen").write(tmp_path / "s.npz")
    _manifest_file(gt, tmp_path / "m.parquet")  # not the manifest the cache was built from
    argv = [
        "evaluate",
        str(sub),
        "--split",
        "test_unseen",
        "--gt",
        str(gt_path),
        "--manifest",
        str(tmp_path / "m.parquet"),
        "--bootstrap",
        "0",
        "--out",
        str(tmp_path / "r.json"),
    ]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "ManifestError" in err and str(gt_path) in err and "not from this split's manifest" in err
    assert not (tmp_path / "r.json").exists()
    assert main(["validate", str(sub), "--split", "test_unseen", "--gt", str(gt_path)]) == 0
    # The cache of that very manifest is accepted with it.
    sha = file_sha256(tmp_path / "m.parquet")
    from dataclasses import replace

    replace(gt, manifest_sha256=sha).save(tmp_path / "gt_m.npz")
    sub_m = predictions_for(replace(gt, manifest_sha256=sha), "test_unseen").write(tmp_path / "s_m.npz")
    argv = [
        "evaluate",
        str(sub_m),
        "--split",
        "test_unseen",
        "--gt",
        str(tmp_path / "gt_m.npz"),
        "--manifest",
        str(tmp_path / "m.parquet"),
        "--bootstrap",
        "0",
        "--out",
        str(tmp_path / "r.json"),
    ]
    assert main(argv) == 0


def test_validate_with_a_split_compares_with_the_split_of_the_meta_setting(tmp_path, capsys, monkeypatch):
    """``--split S`` without ``--setting`` used to print "format only (no split given)"."""
    from types import SimpleNamespace

    import longcomp_bench.splits as splits

    gt = make_gt(30)
    sub = predictions_for(gt, "test_unseen")
    path = sub.write(tmp_path / "s.npz")
    table = pa.table(
        {
            "scenario_id": gt.scenario_id.tolist(),
            "track_id": pa.array(gt.track_id, pa.int64()),
            "object_type": gt.object_type.tolist(),
            "split": gt.split.tolist(),
            "c_e": gt.c_e.tolist(),
            "c_s": gt.c_s.tolist(),
            "kalman_2s": gt.kalman[:, 0],
            "kalman_4s": gt.kalman[:, 1],
            "kalman_6s": gt.kalman[:, 2],
            "kalman_mean": gt.kalman_mean,
            "difficulty_class": gt.difficulty_class.tolist(),
        }
    )
    asked = []

    def fake_load_split(
        setting, split, dataset="longcomp-synth", version=None, splits_dir=None, allow_shadowing=False
    ):
        asked.append((setting, split, dataset))
        part = table.filter(pa.compute.equal(table.column("split"), split))
        return SimpleNamespace(
            manifest=part, sha256=gt.manifest_sha256, dataset=dataset, version="1", shadowed=None
        )

    monkeypatch.setattr(splits, "load_split", fake_load_split)
    assert main(["validate", str(path), "--split", "test_unseen"]) == 0
    out = capsys.readouterr().out
    assert asked == [("closed_world", "test_unseen", "longcomp-synth")]
    assert "no split given" not in out
    assert "against the agents of closed_world/test_unseen of longcomp-synth v1 (setting taken from" in out
    short = sub.take(np.arange(1, len(sub))).write(tmp_path / "short.npz")
    assert main(["validate", str(short), "--split", "test_unseen"]) == 1
    assert "1 of the 15 agents of split closed_world/test_unseen are missing" in capsys.readouterr().err
    # Nothing to compare with: the report says what was (not) checked.
    assert main(["validate", str(path)]) == 0
    assert "format only: no setting, split, ground truth or manifest given" in capsys.readouterr().out
