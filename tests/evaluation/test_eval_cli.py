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
    assert main(["export", "av2", str(sub), "--out", str(tmp_path / "x.parquet"), "--layout", "av2-0.2",
                 "--horizon", "80"]) == 1
    assert "exactly 60 future steps" in capsys.readouterr().err and not (tmp_path / "x.parquet").exists()
