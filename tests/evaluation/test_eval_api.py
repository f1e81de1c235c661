"""``evaluate`` end to end: caches, databases, Seen vs Unseen, references, JSON round trips, real data."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest
from conftest import shared_path
from eval_testdata import SHA, make_gt, make_scenario, predictions_for

from longcomp_bench.errors import ConfigError, ManifestError, SubmissionError
from longcomp_bench.evaluation.api import evaluate, resolve_ground_truth
from longcomp_bench.evaluation.constants import GAP_METRICS, METRIC_NAMES
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import build_gt_cache
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.io.scenario import track_id_to_int

# The ground truths here hold a few dozen agents per class: a class enters the headline with 10.
CONFIG = EvalConfig(n_bootstrap=200, min_class_agents=10)


@pytest.fixture(scope="module")
def gt():
    return make_gt(240)


@pytest.fixture(scope="module")
def files(gt, tmp_path_factory):
    folder = tmp_path_factory.mktemp("eval_api")
    gt_path = gt.save(folder / "gt.npz")
    seen = predictions_for(gt, "test_seen", noise=1.0, method="A").write(folder / "seen.npz")
    unseen = predictions_for(gt, "test_unseen", noise=1.6, method="A").write(folder / "unseen", shard_size=25)
    return SimpleNamespace(gt=gt_path, seen=seen, unseen=unseen, folder=folder)


def test_seen_vs_unseen_relative_changes_and_gap(files):
    result = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    seen, unseen = result.splits["test_seen"].headline, result.splits["test_unseen"].headline
    comp = result.comparison
    assert comp is not None and comp.reference == "A"
    for m in GAP_METRICS:
        assert comp.relative_seen[m] == 0.0
        assert comp.relative_unseen[m] == pytest.approx(unseen[m] / seen[m] - 1.0, rel=1e-12)
    gap = np.mean([unseen[m] / seen[m] - 1.0 for m in GAP_METRICS])
    assert comp.gap == pytest.approx(gap, rel=1e-12)
    assert comp.gap > 0.2  # noise 1.6 vs 1.0
    assert comp.gap_ci[0] < comp.gap < comp.gap_ci[1]
    for split in result.splits.values():
        for m in METRIC_NAMES[:3]:
            lo, hi = split.ci[m]
            assert lo <= split.headline[m] <= hi
    table = result.table()
    assert "Table I" in table and "generalization gap" in table and "test_unseen" in table


def test_external_reference_sets_the_seen_baseline(files, gt, tmp_path):
    reference = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    ref_path = reference.save(tmp_path / "ref.json")
    better_seen = predictions_for(gt, "test_seen", noise=0.8, method="B").write(tmp_path / "b_seen.npz")
    better_unseen = predictions_for(gt, "test_unseen", noise=1.2, method="B").write(tmp_path / "b_unseen.npz")
    result = evaluate(
        {"test_seen": better_seen, "test_unseen": better_unseen},
        gt=files.gt,
        config=CONFIG,
        reference=ref_path,
    )
    comp = result.comparison
    ref_seen = reference.splits["test_seen"].headline
    assert comp.reference == "A" and result.method == "B"
    for m in GAP_METRICS:
        assert comp.relative_seen[m] == pytest.approx(
            result.splits["test_seen"].headline[m] / ref_seen[m] - 1.0
        )
        assert comp.relative_seen[m] < 0  # less noise than the reference
    expected_gap = np.mean(
        [result.splits["test_unseen"].headline[m] / ref_seen[m] - 1.0 for m in GAP_METRICS]
    )
    assert comp.gap == pytest.approx(expected_gap, rel=1e-12)
    assert comp.gap_ci is not None
    assert "relative change vs A's Seen" in result.table()


def test_single_split_with_reference_still_reports_its_relative_change(files, tmp_path):
    reference = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    result = evaluate(files.unseen, split="test_unseen", gt=files.gt, config=CONFIG, reference=reference)
    assert result.comparison.relative_seen is None
    assert result.comparison.gap == pytest.approx(reference.comparison.gap, rel=1e-12)
    alone = evaluate(files.unseen, split="test_unseen", gt=files.gt, config=CONFIG)
    assert alone.comparison is None and set(alone.headline) == set(METRIC_NAMES)


def test_result_json_round_trip(files):
    result = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    text = result.to_json()
    data = json.loads(text)
    assert data["splits"]["test_unseen"]["by_composition"]
    again = EvalResult.from_json(text)
    assert again.to_dict() == result.to_dict()
    assert again.table() == result.table()


def test_bootstrap_is_seeded(files):
    a = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    b = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    c = evaluate(
        [files.seen, files.unseen],
        gt=files.gt,
        config=EvalConfig(n_bootstrap=200, seed=1, min_class_agents=10),
    )
    assert a.to_dict() == b.to_dict()
    assert a.comparison.gap_ci != c.comparison.gap_ci and a.comparison.gap == c.comparison.gap


def test_setting_requires_both_test_splits(files):
    with pytest.raises(SubmissionError, match="no predictions for split.*test_seen"):
        evaluate(files.unseen, setting="closed_world", gt=files.gt, manifest_sha256=SHA, config=CONFIG)


def test_ground_truth_is_required():
    with pytest.raises(ConfigError, match="needs ground truth"):
        resolve_ground_truth(["test_seen"])


def test_frozen_split_path_checks_the_cache_and_builds_from_a_database(monkeypatch, gt, files):
    """``setting=`` goes through ``longcomp_bench.splits.load_split``; a stand-in returns our manifest."""
    import longcomp_bench.splits as splits

    scenarios = [make_scenario(f"scn{i}", ["7", "107", "207"], ["VEHICLE"] * 3, seed=i) for i in range(4)]
    rows = [(s.scenario_id, t) for s in scenarios for t in ("7", "107", "207")]
    table = pa.table(
        {
            "scenario_id": [r[0] for r in rows],
            "track_id": pa.array([track_id_to_int(r[1]) for r in rows], pa.int64()),
            "object_type": ["VEHICLE"] * len(rows),
            "split": ["test_unseen"] * len(rows),
            "c_e": ["VEHICLE/1"] * len(rows),
            "c_s": ["VEHICLE/2"] * len(rows),
            "kalman_2s": [1.0] * len(rows),
            "kalman_4s": [2.0] * len(rows),
            "kalman_6s": [40.0] * len(rows),
            "kalman_mean": [2.0] * len(rows),
            "difficulty_class": ["medium"] * len(rows),
        }
    )
    calls = []

    def fake_load_split(
        setting, split, dataset="longcomp-synth", version=None, splits_dir=None, allow_shadowing=False
    ):
        calls.append((setting, split))
        return SimpleNamespace(
            manifest=table,
            sha256=SHA,
            dataset=dataset,
            version="1",
            setting=setting,
            split=split,
            shadowed=None,
        )

    monkeypatch.setattr(splits, "load_split", fake_load_split)
    truth = resolve_ground_truth(["test_unseen"], setting="closed_world", db=scenarios)
    assert calls == [("closed_world", "test_unseen")] and len(truth) == 12
    perfect = Submission.from_arrays(
        truth.scenario_id,
        truth.track_id,
        np.repeat(truth.future[:, None], 6, axis=1),
        np.full((12, 6), 1 / 6),
        dataset="longcomp-synth",
        setting="closed_world",
        split="test_unseen",
        method="oracle",
        manifest_sha256=SHA,
    )
    result = evaluate(perfect, setting="closed_world", split="test_unseen", db=scenarios, config=CONFIG)
    headline = result.splits["test_unseen"].headline
    assert headline["min_ade"] < 1e-4 and headline["min_fde"] < 1e-4 and headline["miss_rate"] == 0.0
    assert headline["brier_min_fde"] == pytest.approx((5 / 6) ** 2, abs=1e-4)
    # A cache is checked against the frozen split's hash.
    monkeypatch.setattr(
        splits, "load_split", lambda *a, **k: SimpleNamespace(sha256="cd" * 32, shadowed=None)
    )
    with pytest.raises(ManifestError, match="not from this split's manifest"):
        evaluate(files.unseen, setting="closed_world", split="test_unseen", gt=files.gt, config=CONFIG)


def test_manifest_file_with_database_path(tmp_path):
    import pyarrow.parquet as pq

    from longcomp_bench.evaluation.api import file_sha256
    from longcomp_bench.io.database import write_database

    scenarios = [make_scenario(f"s{i}", ["1", "2"], ["VEHICLE", "CYCLIST"], seed=i) for i in range(3)]
    db = write_database(scenarios, tmp_path / "db", progress=False)
    n = 6
    table = pa.table(
        {
            "scenario_id": [f"s{i // 2}" for i in range(n)],
            "track_id": pa.array([1, 2] * 3, pa.int64()),
            "object_type": ["VEHICLE", "CYCLIST"] * 3,
            "split": ["test_seen", "test_unseen"] * 3,
            "c_e": ["X/0"] * n,
            "c_s": ["Y/0"] * n,
            "kalman_2s": [1.0] * n,
            "kalman_4s": [1.0] * n,
            "kalman_6s": [10.0, 70.0] * 3,
            "kalman_mean": [1.0] * n,
            "difficulty_class": ["easy", "hard"] * 3,
        }
    )
    pq.write_table(table, tmp_path / "manifest.parquet")
    sha = file_sha256(tmp_path / "manifest.parquet")
    truth = resolve_ground_truth(["test_unseen"], db=db, manifest=tmp_path / "manifest.parquet")
    assert truth.manifest_sha256 == sha and truth.splits() == ("test_unseen",) and len(truth) == 3
    offset = np.repeat(truth.future[:, None], 6, axis=1) + np.array([3.0, 4.0])
    sub = Submission.from_arrays(
        truth.scenario_id,
        truth.track_id,
        offset,
        np.eye(6)[[0, 0, 0]],
        dataset="longcomp-synth",
        setting="",
        split="test_unseen",
        method="m",
        manifest_sha256=sha,
    )
    # Three agents: each class with one agent enters the single split's headline.
    result = evaluate(
        sub,
        split="test_unseen",
        db=db,
        manifest=tmp_path / "manifest.parquet",
        config=EvalConfig(n_bootstrap=200, min_class_agents=1),
    )
    split = result.splits["test_unseen"]
    assert split.headline["min_ade"] == pytest.approx(5.0, abs=1e-4)
    assert split.headline["brier_min_fde"] == pytest.approx(5.0, abs=1e-4)  # p = 1 on the best mode
    assert split.headline["miss_rate"] == 1.0
    assert list(split.by_difficulty) == ["hard"]


def test_real_womd_scenario(tmp_path):
    """The real WOMD sample: ground truth for its tracks_to_predict, predictions offset by 1 m."""
    from longcomp_bench.io.womd import read_womd_tfrecord

    scenario = next(iter(read_womd_tfrecord(shared_path("womd_raw", "motion_data_one_scenario.tfrecord"))))
    rows = scenario.tracks_to_predict
    ids = scenario.tracks.int_ids()[rows]
    types = scenario.tracks.object_types[rows].astype(str).tolist()
    n = len(rows)
    table = pa.table(
        {
            "scenario_id": [scenario.scenario_id] * n,
            "track_id": pa.array(ids, pa.int64()),
            "object_type": types,
            "split": ["test_seen"] * n,
            "c_e": [f"{t}/0" for t in types],
            "c_s": [f"{t}/1" for t in types],
            "kalman_2s": [1.0] * n,
            "kalman_4s": [2.0] * n,
            "kalman_6s": [3.0] * n,
            "kalman_mean": [2.0] * n,
            "difficulty_class": ["easy"] * n,
        }
    )
    truth = build_gt_cache(
        table, SHA, [scenario], setting="closed_world", dataset=scenario.dataset, progress=False
    )
    assert truth.has_future.all()
    sub = Submission.from_arrays(
        truth.scenario_id,
        truth.track_id,
        np.repeat(truth.future[:, None], 6, axis=1) + np.array([0.0, 1.0]),
        np.full((n, 6), 1 / 6),
        dataset=scenario.dataset,
        setting="closed_world",
        split="test_seen",
        method="offset",
        manifest_sha256=SHA,
    )
    # The sample has a handful of tracks to predict: every class with an agent enters the headline.
    result = evaluate(sub, gt=truth, config=EvalConfig(n_bootstrap=200, min_class_agents=1))
    headline = result.splits["test_seen"].headline
    # float32 storage of global coordinates costs at most a few millimetres.
    assert headline["min_ade"] == pytest.approx(1.0, abs=5e-3)
    assert headline["min_fde"] == pytest.approx(1.0, abs=5e-3)
    assert math.isfinite(result.splits["test_seen"].ci["min_ade"][0])


def test_result_bytes_do_not_depend_on_threads_or_batches(files):
    one = evaluate([files.seen, files.unseen], gt=files.gt, config=CONFIG)
    other = EvalConfig(n_bootstrap=200, threads=2, batch_agents=17, block_agents=5, min_class_agents=10)
    assert evaluate([files.seen, files.unseen], gt=files.gt, config=other).to_json() == one.to_json()


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
def test_result_bytes_do_not_depend_on_the_order_of_the_predictions(gt, kernel):
    """In ground-truth order (rows found by comparing keys) or shuffled (rows looked up): same bytes."""
    config = EvalConfig(n_bootstrap=200, kernel=kernel, batch_agents=37)
    in_order = predictions_for(gt, "test_seen", noise=1.0, method="A")
    shuffled = in_order.take(np.random.default_rng(4).permutation(len(in_order)))
    one = evaluate(in_order, gt=gt, split="test_seen", config=config)
    assert evaluate(shuffled, gt=gt, split="test_seen", config=config).to_json() == one.to_json()


def test_compiled_and_numpy_kernels_give_the_same_result_within_1e9(gt):
    pytest.importorskip("numba")
    sub = predictions_for(gt, "test_seen", noise=1.0, method="A")
    fast = evaluate(sub, gt=gt, split="test_seen", config=EvalConfig(n_bootstrap=0, kernel="compiled"))
    plain = evaluate(sub, gt=gt, split="test_seen", config=EvalConfig(n_bootstrap=0, kernel="numpy"))
    for group in ("headline", "overall"):
        a, b = fast.to_dict()["splits"]["test_seen"][group], plain.to_dict()["splits"]["test_seen"][group]
        for metric in METRIC_NAMES:
            assert a[metric] == pytest.approx(b[metric], abs=1e-9)


def test_a_batch_whose_keys_differ_from_the_checked_ones_is_looked_up_again(gt):
    from longcomp_bench.evaluation.evaluator import Evaluator

    sub = predictions_for(gt, "test_seen", noise=1.0, method="A")
    evaluator = Evaluator(gt, EvalConfig(n_bootstrap=0))
    wrong_rows = np.roll(np.flatnonzero(gt.split == "test_seen"), 1)  # rows that do not match the keys
    evaluator._update_rows(sub, wrong_rows, "batch")
    expected = Evaluator(gt, EvalConfig(n_bootstrap=0))
    expected.update(sub)
    np.testing.assert_array_equal(evaluator._values, expected._values)
