"""``validate_leaderboard`` / ``longcomp leaderboard validate``: schema, consistency, manifest hash."""

from __future__ import annotations

import copy
import json
import shutil

import pytest
from lb_testdata import DATASET, build_splits, build_world, evaluate_method, ground_truth, write_leaderboard

from longcomp_bench.cli.main import main
from longcomp_bench.leaderboard import (
    EntryError,
    consistency_errors,
    entry_json,
    make_entry,
    validate_entry,
    validate_leaderboard,
    write_entry,
)
from longcomp_bench.splits import load_splits


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb_validate")
    w = build_world(root)
    entries = write_leaderboard(w, root / "board")
    return {"root": root, "world": w, "entries": entries, "board": root / "board"}


@pytest.fixture
def board(world, tmp_path):
    """A fresh copy of the valid leaderboard, to break."""
    out = tmp_path / "board"
    shutil.copytree(world["board"], out)
    return out


def _mtr(world) -> dict:
    return copy.deepcopy(
        next(e for e in world["entries"] if e["method"] == "mtr" and e["setting"] == "closed_world")
    )


def _messages(report) -> list[str]:
    return [p.message for p in report.problems]


def test_valid_leaderboard(world):
    report = validate_leaderboard(world["board"], splits_dir=world["world"].splits_dir)
    assert report.ok, [str(p) for p in report.problems]
    assert len(report.files) == 8
    assert "8 leaderboard entries" in report.summary() and "split hashes" in report.summary()
    report.raise_for_problems()


def test_hash_mismatch_with_the_shipped_split(world, board, tmp_path):
    # The same agents split with another seed: a different manifest registered as v1 elsewhere.
    other_dir = build_splits(tmp_path / "other_splits", seed=1)
    gt = ground_truth(other_dir, "closed_world")
    assert gt.manifest_sha256 != world["world"].gts["closed_world"].manifest_sha256
    entry = make_entry(
        evaluate_method(gt, other_dir, "mtr"), method="mtr_elsewhere", splits_dir=other_dir, command="x"
    )
    assert entry["manifest_version"] == "1"
    path = write_entry(entry, board)
    report = validate_leaderboard(board, splits_dir=world["world"].splits_dir)
    assert not report.ok
    assert {p.path for p in report.problems} == {path}
    assert any("does not match the split toy-synth/closed_world/v1" in m for m in _messages(report))
    # The same entry is valid against the splits it was scored on.
    assert validate_entry(entry, splits_dir=other_dir) == []


def test_forged_hash(world, board):
    entry = _mtr(world)
    entry["manifest_sha256"] = "0" * 64
    path = board / "toy-synth" / "v1" / "closed_world" / "mtr.json"
    path.write_text(entry_json(entry))
    report = validate_leaderboard(board, splits_dir=world["world"].splits_dir)
    assert [p.path for p in report.problems] == [path]
    assert "manifest_sha256 0000" in report.problems[0].message
    # Without the manifest check the entry is consistent.
    assert validate_leaderboard(board, check_manifest=False).ok


def test_entry_of_the_other_setting(world, board):
    entry = copy.deepcopy(
        next(e for e in world["entries"] if e["method"] == "kalman" and e["setting"] == "open_world")
    )
    entry["setting"] = "closed_world"
    entry["method"] = "kalman_moved"
    write_entry(entry, board)
    messages = _messages(validate_leaderboard(board, splits_dir=world["world"].splits_dir))
    assert any("does not match the split" in m for m in messages)
    # The test sets' sizes are compared too; the two settings may happen to have equal sizes.
    splits_dir = world["world"].splits_dir
    sizes = {
        s: {
            n: len(t)
            for n, t in load_splits(s, ("test_seen", "test_unseen"), DATASET, None, splits_dir).items()
        }
        for s in ("closed_world", "open_world")
    }
    for name in ("test_seen", "test_unseen"):
        differs = sizes["closed_world"][name] != sizes["open_world"][name]
        assert any(f"metrics.{name}.n_agents" in m for m in messages) == differs, (sizes, messages)


def test_unregistered_version_and_tampered_manifest(world, board, tmp_path):
    entry = _mtr(world)
    entry["manifest_version"] = "7"
    assert any(
        "cannot be loaded" in m and "v7" in m
        for m in validate_entry(entry, splits_dir=world["world"].splits_dir)
    )
    splits = tmp_path / "tampered"
    shutil.copytree(world["world"].splits_dir, splits)
    manifest = next(splits.rglob("closed_world.parquet"))
    data = bytearray(manifest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    manifest.write_bytes(bytes(data))
    messages = _messages(validate_leaderboard(board, splits_dir=splits))
    assert len(messages) == 4  # the four closed-world entries
    assert all("cannot be loaded" in m and "was modified" in m for m in messages)


def test_numbers_edited_by_hand(world, board):
    entry = _mtr(world)
    entry["metrics"]["test_unseen"]["headline"]["min_fde"] *= 0.9
    errors = consistency_errors(entry)
    assert any("balanced mean of its difficulty classes" in e for e in errors)
    assert any("mean of seeds.per_seed" in e for e in errors)
    assert any(e.startswith("gap.value") for e in errors)
    # Edited everywhere the reader looks, but not in the per-class values: still caught.
    entry = _mtr(world)
    for s in entry["seeds"]["per_seed"]:
        s["test_unseen"]["min_ade"] = 0.5
    entry["metrics"]["test_unseen"]["headline"]["min_ade"] = 0.5
    entry["metrics"]["test_unseen"]["headline_std"]["min_ade"] = 0.0
    seen = entry["metrics"]["test_seen"]["headline"]
    unseen = entry["metrics"]["test_unseen"]["headline"]
    rel = {m: unseen[m] / seen[m] - 1 for m in seen}
    entry["gap"]["relative_unseen"] = rel
    entry["gap"]["value"] = (rel["min_ade"] + rel["min_fde"] + rel["brier_min_fde"]) / 3
    errors = consistency_errors(entry)
    assert errors and all("balanced mean" in e or "per_seed" in e or "gap" in e for e in errors)
    assert any("metrics.test_unseen.headline.min_ade" in e and "balanced mean" in e for e in errors)
    # A count that does not add up, and a reversed interval.
    entry = _mtr(world)
    entry["metrics"]["test_seen"]["n_scored"] += 1
    entry["metrics"]["test_seen"]["ci"]["min_ade"].reverse()
    entry["seeds"]["n"] = 2
    errors = consistency_errors(entry)
    assert any("n_scored + n_excluded + n_missing" in e for e in errors)
    assert any("ci.min_ade: low" in e for e in errors)
    assert any("seeds.n is 2" in e for e in errors)
    path = board / "toy-synth" / "v1" / "closed_world" / "mtr.json"
    path.write_text(entry_json(entry))
    assert {p.path for p in validate_leaderboard(board, check_manifest=False).problems} == {path}


def test_headline_classes_must_follow_the_entrys_rule(world):
    entry = _mtr(world)
    assert entry["metrics"]["test_seen"]["headline_classes"] == ["easy"]  # medium has 9 agents in test_seen
    assert (
        entry["evaluation"]["balanced_classes"] == "common" and entry["evaluation"]["min_class_agents"] == 50
    )
    # Claiming another class set (even with the headline recomputed over it) is caught.
    entry["metrics"]["test_unseen"]["headline_classes"] = ["easy", "medium"]
    errors = consistency_errors(entry)
    assert any("headline_classes is ['easy', 'medium'], but the rule 'common'" in e for e in errors)
    # Without the record, the entry's evaluation rule decides; a record of a lower threshold is honoured.
    entry = _mtr(world)
    for split in ("test_seen", "test_unseen"):
        del entry["metrics"][split]["headline_classes"]
    assert consistency_errors(entry) == []
    entry["evaluation"]["min_class_agents"] = 5  # then medium (9 and 29) would enter: the headlines disagree
    assert any(
        "balanced mean of its difficulty classes (easy, medium)" in e for e in consistency_errors(entry)
    )
    entry["evaluation"]["balanced_classes"] = "median"
    assert consistency_errors(entry) == [
        "evaluation.balanced_classes 'median' is not one of ('common', 'paper')"
    ]


def test_agent_count_differs_from_the_split(world, board):
    entry = _mtr(world)
    entry["metrics"]["test_seen"]["n_agents"] += 1
    entry["metrics"]["test_seen"]["n_excluded"] += 1  # consistent in itself
    assert consistency_errors(entry) == []
    errors = validate_entry(entry, splits_dir=world["world"].splits_dir)
    assert len(errors) == 1 and "metrics.test_seen.n_agents" in errors[0]


def test_files_out_of_place(world, board):
    entry = _mtr(world)
    misplaced = board / "toy-synth" / "v1" / "closed_world" / "mtr_copy.json"
    misplaced.write_text(entry_json(entry))
    shallow = board / "toy-synth" / "stray.json"
    shallow.write_text("{}")
    broken = board / "toy-synth" / "v1" / "open_world" / "broken.json"
    broken.write_text('{"method": ')
    invalid = board / "toy-synth" / "v1" / "open_world" / "invalid.json"
    invalid.write_text(
        json.dumps({**entry, "setting": "open_world", "method": "invalid", "external_data": "yes"})
    )
    report = validate_leaderboard(board, splits_dir=world["world"].splits_dir)
    by_path = {}
    for p in report.problems:
        by_path.setdefault(p.path, []).append(p.message)
    assert set(by_path) == {misplaced, shallow, broken, invalid}
    assert "should be toy-synth/v1/closed_world/mtr.json" in by_path[misplaced][0]
    assert "must sit at <dataset>/v<version>/<setting>/<method>.json" in by_path[shallow][0]
    assert "not valid JSON" in by_path[broken][0]
    assert any("external_data" in m for m in by_path[invalid])
    assert len(report.files) == 12
    assert "4 of 12 leaderboard entries" in report.summary()
    with pytest.raises(EntryError, match="mtr_copy.json"):
        report.raise_for_problems()


def test_missing_folder(tmp_path):
    with pytest.raises(EntryError, match="does not exist"):
        validate_leaderboard(tmp_path / "absent")


def test_cli(world, board, capsys):
    splits = str(world["world"].splits_dir)
    assert main(["leaderboard", "validate", str(board), "--splits-dir", splits]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("8 leaderboard entries") and out[-1].endswith(
        "are valid (schema, consistency and split hashes)"
    )
    entry = _mtr(world)
    entry["manifest_sha256"] = "1" * 64
    (board / "toy-synth" / "v1" / "closed_world" / "mtr.json").write_text(entry_json(entry))
    assert main(["leaderboard", "validate", str(board), "--splits-dir", splits]) == 1
    captured = capsys.readouterr()
    assert "mtr.json: manifest_sha256 1111" in captured.err
    assert captured.out.strip().splitlines()[-1].startswith("1 of 8 leaderboard entries")
    assert main(["leaderboard", "validate", str(board), "--no-manifest"]) == 0
    capsys.readouterr()
    assert main(["leaderboard", "validate", str(board / "absent")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_schema_verb(capsys):
    assert main(["leaderboard", "schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["properties"]["format"]["enum"] == ["longcomp-leaderboard-entry/1"]
