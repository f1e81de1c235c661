"""One test per bad-input case: each is rejected as a whole, with a message naming the agents at fault."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from eval_testdata import SHA, make_gt, predictions_for

from longcomp_bench.errors import SubmissionError
from longcomp_bench.evaluation.api import evaluate, validate_submission
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.submission import Submission, SubmissionMeta

CONFIG = EvalConfig(n_bootstrap=0)
SPLIT = "test_unseen"


@pytest.fixture(scope="module")
def gt():
    return make_gt(60)


@pytest.fixture
def good(gt) -> Submission:
    return predictions_for(gt, SPLIT)


def _raw_npz(path: Path, sub: Submission, **override) -> Path:
    """Write arrays as given, bypassing the writer's checks (as a foreign tool might)."""
    arrays = {
        "scenario_id": sub.scenario_id,
        "track_id": sub.track_id,
        "trajectories": sub.trajectories,
        "probabilities": sub.probabilities,
        "meta": np.array(sub.meta.to_json()),
    }
    arrays.update(override)
    np.savez(path, **arrays)
    return path


def _key(sub: Submission, i: int) -> str:
    return re.escape(f"({sub.scenario_id[i]}, {sub.track_id[i]})")


def _rejects(path, gt, match: str) -> None:
    with pytest.raises(SubmissionError, match=match):
        evaluate(path, split=SPLIT, gt=gt, config=CONFIG)


def test_valid_submission_is_scored(tmp_path, gt, good):
    result = evaluate(good.write(tmp_path / "ok.npz"), split=SPLIT, gt=gt, config=CONFIG)
    assert result.splits[SPLIT].n_agents == 30
    [report] = validate_submission(tmp_path / "ok.npz", split=SPLIT, gt=gt)
    assert report.keys_checked and report.n_agents == 30


def test_wrong_trajectory_shape(tmp_path, gt, good):
    path = _raw_npz(tmp_path / "s.npz", good, trajectories=good.trajectories[:, :, :60])
    _rejects(path, gt, r"trajectories has shape \(30, 6, 60, 2\), expected \(30, 6, 80, 2\)")


def test_wrong_trajectory_dtype(tmp_path, gt, good):
    path = _raw_npz(tmp_path / "s.npz", good, trajectories=good.trajectories.astype(np.float64))
    _rejects(path, gt, "trajectories has dtype float64, expected float32")


def test_wrong_track_id_dtype(tmp_path, gt, good):
    path = _raw_npz(tmp_path / "s.npz", good, track_id=good.track_id.astype(np.float64))
    _rejects(path, gt, "track_id has dtype float64, expected int64")


def test_wrong_number_of_rows(tmp_path, gt, good):
    path = _raw_npz(tmp_path / "s.npz", good, probabilities=good.probabilities[:-1])
    _rejects(path, gt, "probabilities has shape")


def test_non_finite_trajectories_name_the_agents(tmp_path, gt, good):
    traj = good.trajectories.copy()
    traj[3, 1, 40, 0] = np.nan
    traj[7, 5, 79, 1] = np.inf
    path = _raw_npz(tmp_path / "s.npz", good, trajectories=traj)
    _rejects(
        path,
        gt,
        rf"2 agents have non-finite trajectories \(NaN or inf\), e.g. {_key(good, 3)}, {_key(good, 7)}",
    )
    with pytest.raises(SubmissionError, match="non-finite"):
        validate_submission(path)  # the format check alone finds it too


def test_negative_probabilities_name_the_agents(tmp_path, gt, good):
    prob = good.probabilities.copy()
    prob[4] = [1.2, -0.2, 0, 0, 0, 0]
    path = _raw_npz(tmp_path / "s.npz", good, probabilities=prob)
    _rejects(path, gt, rf"1 agents have negative probabilities, e.g. {_key(good, 4)}")


def test_probabilities_not_summing_to_one(tmp_path, gt, good):
    prob = good.probabilities.astype(np.float64)
    prob[2] *= 0.99
    prob[5] *= 1.0 + 5e-4  # within 1e-3: accepted
    path = _raw_npz(tmp_path / "s.npz", good, probabilities=prob)
    _rejects(
        path, gt, rf"1 agents have probabilities that do not sum to 1 within 0.001, e.g. {_key(good, 2)}"
    )
    prob[2] /= 0.99
    evaluate(_raw_npz(tmp_path / "ok.npz", good, probabilities=prob), split=SPLIT, gt=gt, config=CONFIG)


def test_wrong_number_of_modes(tmp_path, gt, good):
    prob = good.probabilities[:, :5] / good.probabilities[:, :5].sum(axis=1, keepdims=True)
    path = _raw_npz(tmp_path / "s.npz", good, trajectories=good.trajectories[:, :5], probabilities=prob)
    _rejects(path, gt, r"K = 5 modes per agent, expected K = 6")


def test_duplicate_keys_name_the_agents(tmp_path, gt, good):
    rows = np.r_[np.arange(len(good)), 6]
    path = _raw_npz(tmp_path / "s.npz", good.take(rows))
    _rejects(path, gt, rf"1 duplicate agent keys \(scenario_id, track_id\), e.g. {_key(good, 6)}")


def test_missing_agents_give_count_and_first_ids(tmp_path, gt, good):
    path = good.take(np.arange(3, len(good))).write(tmp_path / "s.npz")
    _rejects(
        path,
        gt,
        rf"3 of the 30 agents of split closed_world/test_unseen are missing, e.g. "
        rf"{_key(good, 0)}, {_key(good, 1)}, {_key(good, 2)}",
    )


def test_missing_agents_can_be_allowed_and_are_counted(tmp_path, gt, good):
    path = good.take(np.arange(3, len(good))).write(tmp_path / "s.npz")
    result = evaluate(path, split=SPLIT, gt=gt, config=EvalConfig(n_bootstrap=0, allow_missing=True))
    assert result.splits[SPLIT].n_missing == 3
    assert result.splits[SPLIT].n_scored + result.splits[SPLIT].n_excluded == 27


def test_agents_not_in_the_split(tmp_path, gt, good):
    seen = predictions_for(gt, "test_seen")
    extra = Submission(
        np.r_[good.scenario_id, seen.scenario_id[:2]],
        np.r_[good.track_id, seen.track_id[:2]],
        np.concatenate([good.trajectories, seen.trajectories[:2]]),
        np.concatenate([good.probabilities, seen.probabilities[:2]]),
        good.meta,
    )
    path = extra.write(tmp_path / "s.npz")
    _rejects(
        path,
        gt,
        rf"2 agents are not in split closed_world/test_unseen, e.g. {_key(seen, 0)}, {_key(seen, 1)}",
    )


def test_manifest_hash_of_another_split_version(tmp_path, gt, good):
    meta = SubmissionMeta("longcomp-synth", "closed_world", SPLIT, "m", "cd" * 32)
    path = Submission(good.scenario_id, good.track_id, good.trajectories, good.probabilities, meta).write(
        tmp_path / "s.npz"
    )
    _rejects(
        path,
        gt,
        rf"manifest_sha256 cdcdcdcdcdcdcdcd\.\.\. is not the manifest hash of closed_world/test_unseen "
        rf"\({SHA[:16]}\.\.\.\)",
    )
    with pytest.raises(SubmissionError, match="is not the manifest hash"):
        validate_submission(path, manifest_sha256=SHA)


def test_meta_for_another_split_or_setting(tmp_path, gt, good):
    path = good.write(tmp_path / "s.npz")
    with pytest.raises(SubmissionError, match="'test_unseen', but test_seen is evaluated"):
        evaluate(path, split="test_seen", gt=gt, config=CONFIG)
    meta = SubmissionMeta("longcomp-synth", "open_world", SPLIT, "m", SHA)
    other = Submission(good.scenario_id, good.track_id, good.trajectories, good.probabilities, meta)
    _rejects(
        other.write(tmp_path / "o.npz"),
        gt,
        "meta setting is 'open_world', but 'closed_world' is being evaluated",
    )


def test_meta_lacking_fields(tmp_path, gt, good):
    path = _raw_npz(tmp_path / "s.npz", good, meta=np.array('{"format_version": 1, "dataset": "x"}'))
    _rejects(path, gt, "meta lacks the fields setting, split, method, manifest_sha256")


def test_error_in_a_late_shard_rejects_the_whole_submission(tmp_path, gt, good):
    traj = good.trajectories.copy()
    traj[-1, 0, 0, 0] = np.nan
    folder = tmp_path / "parts"
    folder.mkdir()
    _raw_npz(folder / "part-00000.npz", good.take(slice(0, 20)))
    _raw_npz(folder / "part-00001.npz", good.take(slice(20, 30)), trajectories=traj[20:30])
    _rejects(folder, gt, rf"part-00001.npz: 1 agents have non-finite trajectories .* {_key(good, 29)}")


def test_unsupported_format_version(tmp_path, gt, good):
    meta = SubmissionMeta("longcomp-synth", "closed_world", SPLIT, "m", SHA, format_version=2)
    sub = Submission(good.scenario_id, good.track_id, good.trajectories, good.probabilities, meta)
    _rejects(_raw_npz(tmp_path / "s.npz", sub), gt, "format_version 2 is not supported")


def test_validate_against_the_frozen_split(monkeypatch, tmp_path, gt, good):
    """``validate_submission(setting=...)`` takes the split's agents from ``load_split``."""
    from types import SimpleNamespace

    import pyarrow as pa

    import longcomp_bench.splits as splits

    part = gt.for_split(SPLIT)
    table = pa.table(
        {
            "scenario_id": part.scenario_id.tolist(),
            "track_id": part.track_id,
            "object_type": part.object_type.tolist(),
            "split": part.split.tolist(),
            "c_e": part.c_e.tolist(),
            "c_s": part.c_s.tolist(),
            "kalman_2s": part.kalman[:, 0],
            "kalman_4s": part.kalman[:, 1],
            "kalman_6s": part.kalman[:, 2],
            "kalman_mean": part.kalman_mean,
            "difficulty_class": part.difficulty_class.tolist(),
        }
    )
    monkeypatch.setattr(
        splits,
        "load_split",
        lambda *a, **k: SimpleNamespace(
            manifest=table, sha256=SHA, dataset="longcomp-synth", version="1", shadowed=None
        ),
    )
    [report] = validate_submission(good.write(tmp_path / "ok.npz"), setting="closed_world", split=SPLIT)
    assert report.keys_checked
    short = good.take(np.arange(1, len(good))).write(tmp_path / "short.npz")
    with pytest.raises(
        SubmissionError, match="1 of the 30 agents of split closed_world/test_unseen are missing"
    ):
        validate_submission(short, setting="closed_world", split=SPLIT)
