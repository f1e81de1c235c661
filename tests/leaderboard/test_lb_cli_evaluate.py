"""``longcomp evaluate ... --leaderboard-entry``: submitting an entry from the command line."""

from __future__ import annotations

import json
import shlex

import pytest
from lb_testdata import METHODS, build_splits, ground_truth, submissions

from longcomp_bench.cli.main import main
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.leaderboard import make_entry, read_entry, validate_leaderboard


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb_cli")
    splits_dir = build_splits(root / "splits")
    gt = ground_truth(splits_dir, "open_world")
    gt_path = gt.save(root / "gt.npz")
    noise, factor, _ = METHODS["mtr_both"]
    seeds = []
    for seed in range(2):
        paths = [
            s.write(root / f"seed{seed}_{s.meta.split}.npz")
            for s in submissions(gt, "mtr_both", noise, factor, seed)
        ]
        seeds.append(paths)
    return {"root": root, "splits_dir": splits_dir, "gt": gt_path, "seeds": seeds}


def _evaluate(files, seed: int, out, *extra: str) -> int:
    return main(
        [
            "evaluate",
            *map(str, files["seeds"][seed]),
            "--setting",
            "open_world",
            "--gt",
            str(files["gt"]),
            "--splits-dir",
            str(files["splits_dir"]),
            "--dataset",
            "toy-synth",
            "--bootstrap",
            "40",
            "--out",
            str(out),
            *extra,
        ]
    )


def test_entry_from_evaluate(files, tmp_path, capsys):
    # Seed 1 first, as a plain evaluation whose results.json the entry will average with.
    other = tmp_path / "seed1.json"
    assert _evaluate(files, 1, other) == 0
    capsys.readouterr()
    board = tmp_path / "board"
    out = tmp_path / "seed0.json"
    rc = _evaluate(
        files,
        0,
        out,
        "--leaderboard-entry",
        str(board),
        "--other-seeds",
        str(other),
        "--train-seeds",
        "0",
        "1",
        "--num-parameters",
        "2513000",
        "--validation-score",
        "1.75",
        "--code-url",
        "https://example.org/code",
        "--notes",
        "cpu preset",
    )
    assert rc == 0
    path = board / "toy-synth" / "v1" / "open_world" / "mtr_both.json"
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.endswith(f"to {out} and its leaderboard entry to {path}")
    entry = read_entry(path)
    assert entry["seeds"]["n"] == 2 and [s["seed"] for s in entry["seeds"]["per_seed"]] == [0, 1]
    assert entry["num_parameters"] == 2_513_000 and entry["validation_score"]["value"] == 1.75
    assert entry["code_url"] == "https://example.org/code" and entry["notes"] == "cpu preset"
    assert entry["manifest_version"] == "1" and entry["evaluation"]["n_bootstrap"] == 40
    # The same entry as the library makes from the two results files.
    library = make_entry(
        EvalResult.load(out),
        other_seeds=[other],
        seed_values=[0, 1],
        num_parameters=2_513_000,
        validation_score=1.75,
        code_url="https://example.org/code",
        notes="cpu preset",
        splits_dir=files["splits_dir"],
        command=entry["command"],
    )
    assert library == entry
    # The default command is this evaluation, every scoring option spelled out; rerunning it
    # reproduces the results file.
    words = shlex.split(entry["command"])
    assert words[:2] == ["longcomp", "evaluate"] and "--leaderboard-entry" not in words
    assert words[words.index("--bootstrap") + 1] == "40" and words[words.index("--out") + 1] == str(out)
    again = tmp_path / "again.json"
    words[words.index("--out") + 1] = str(again)
    assert main(words[1:]) == 0
    assert again.read_bytes() == out.read_bytes()
    assert validate_leaderboard(board, splits_dir=files["splits_dir"]).ok


def test_entry_file_and_command(files, tmp_path, capsys):
    target = tmp_path / "submission" / "my_entry.json"
    rc = _evaluate(
        files,
        0,
        tmp_path / "r.json",
        "--leaderboard-entry",
        str(target),
        "--method",
        "my-model",
        "--display-name",
        "My model",
        "--external-data",
        "--command",
        "python train.py --seed 0",
    )
    assert rc == 0
    entry = json.loads(target.read_text())
    assert (entry["method"], entry["display_name"], entry["external_data"]) == ("my-model", "My model", True)
    assert entry["command"] == "python train.py --seed 0"
    assert entry["seeds"]["n"] == 1


def test_entry_options_need_the_entry(files, tmp_path, capsys):
    assert (
        _evaluate(files, 0, tmp_path / "r.json", "--num-parameters", "5", "--external-data", "--command", "x")
        == 1
    )
    err = capsys.readouterr().err
    assert "--num-parameters, --external-data, --command describe a leaderboard entry" in err
    assert not (tmp_path / "r.json").exists()


def test_one_split_cannot_make_an_entry(files, tmp_path, capsys):
    rc = main(
        [
            "evaluate",
            str(files["seeds"][0][1]),
            "--setting",
            "open_world",
            "--split",
            "test_unseen",
            "--gt",
            str(files["gt"]),
            "--splits-dir",
            str(files["splits_dir"]),
            "--bootstrap",
            "0",
            "--out",
            str(tmp_path / "r.json"),
            "--leaderboard-entry",
            str(tmp_path / "board"),
        ]
    )
    assert rc == 1
    assert "needs both test splits of a setting" in capsys.readouterr().err
    assert not (tmp_path / "board").exists() and not (tmp_path / "r.json").exists()
    rc = _evaluate(
        files, 0, tmp_path / "r.json", "--allow-missing", "--leaderboard-entry", str(tmp_path / "board")
    )
    assert rc == 1
    assert "cannot be used with --allow-missing" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("name", ["mtr\n", "mtr\x07", "MTR"])
def test_a_bad_method_name_writes_nothing(files, tmp_path, capsys, name):
    """The entry is checked before the results are written: a refused entry leaves no results file."""
    out = tmp_path / "r.json"
    rc = _evaluate(files, 0, out, "--leaderboard-entry", str(tmp_path / "board"), "--method", name)
    assert rc == 1
    assert "not a valid entry name" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "board").exists()


def test_an_entry_that_fails_late_writes_nothing(files, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = _evaluate(files, 0, out, "--leaderboard-entry", str(tmp_path / "board"), "--code-url", "ftp://x")
    assert rc == 1
    assert "code_url" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "board").exists()
