"""``make_entry`` from real ``evaluate()`` results: the numbers, the seeds, the files and the errors."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from lb_testdata import METHODS, build_splits, evaluate_method, ground_truth, submissions

from longcomp_bench import __version__
from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.constants import GAP_METRICS, METRIC_NAMES
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.leaderboard import (
    EntryError,
    entry_from_runs,
    entry_json,
    entry_path,
    make_entry,
    read_entry,
    write_entry,
)

SPLITS = ("test_seen", "test_unseen")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb_entry")
    splits_dir = build_splits(root / "splits")
    gt = ground_truth(splits_dir, "closed_world")
    seeds = [evaluate_method(gt, splits_dir, "mtr", s) for s in range(3)]
    return {"root": root, "splits_dir": splits_dir, "gt": gt, "seeds": seeds}


def _entry(world, results, **kw):
    kw.setdefault("command", "longcomp train --model mtr --seed 0")
    return make_entry(results[0], other_seeds=results[1:], splits_dir=world["splits_dir"], **kw)


def _value(x):
    return math.nan if x is None else x


def test_single_seed_copies_the_evaluation(world):
    result = world["seeds"][0]
    entry = _entry(world, [result], num_parameters=2_500_000, validation_score=1.5)
    assert (entry["method"], entry["dataset"], entry["setting"]) == ("mtr", "toy-synth", "closed_world")
    assert entry["display_name"] == "MTR"
    assert entry["package_version"] == __version__
    assert entry["manifest_version"] == "1"
    assert entry["manifest_sha256"] == result.manifest_sha256 == world["gt"].manifest_sha256
    for split in SPLITS:
        want, got = result.splits[split], entry["metrics"][split]
        assert (got["n_agents"], got["n_scored"], got["n_excluded"], got["n_missing"]) == (
            want.n_agents,
            want.n_scored,
            want.n_excluded,
            0,
        )
        assert got["headline"] == want.headline
        assert got["headline_std"] is None
        assert got["ci"] == {m: list(want.ci[m]) for m in METRIC_NAMES}
        for group, stats in (
            ("by_difficulty", want.by_difficulty),
            ("by_object_type", want.by_object_type),
            ("by_composition", want.by_composition),
        ):
            assert list(got[group]) == list(stats)
            for key, s in stats.items():
                assert got[group][key]["n"] == s.n
                assert [_value(got[group][key][m]) for m in METRIC_NAMES] == pytest.approx(
                    [s.means[m] for m in METRIC_NAMES], nan_ok=True, rel=0, abs=0
                )
    # Self-referenced evaluation: the evaluator's gap and interval are the method's own.
    assert entry["gap"]["value"] == pytest.approx(result.comparison.gap, rel=1e-12)
    assert entry["gap"]["ci"] == list(result.comparison.gap_ci)
    assert entry["gap"]["std"] is None
    assert entry["seeds"]["n"] == 1 and entry["seeds"]["per_seed"][0]["seed"] is None
    assert entry["num_parameters"] == 2_500_000
    assert entry["validation_score"] == {"metric": "brier_min_fde", "split": "val", "value": 1.5}
    assert entry["evaluation"]["n_bootstrap"] == 50 and entry["evaluation"]["confidence"] == 0.95
    assert entry["external_data"] is False and entry["command"] == "longcomp train --model mtr --seed 0"


def test_three_seeds_mean_and_std(world):
    results = world["seeds"]
    entry = _entry(world, results, seed_values=[0, 1, 2])
    assert entry["seeds"]["n"] == 3
    assert [s["seed"] for s in entry["seeds"]["per_seed"]] == [0, 1, 2]
    for split in SPLITS:
        block = entry["metrics"][split]
        for m in METRIC_NAMES:
            values = np.array([r.splits[split].headline[m] for r in results])
            assert block["headline"][m] == pytest.approx(values.mean(), rel=1e-12)
            assert block["headline_std"][m] == pytest.approx(values.std(ddof=1), rel=1e-9)
            lows = np.array([r.splits[split].ci[m][0] for r in results])
            assert block["ci"][m][0] == pytest.approx(lows.mean(), rel=1e-12)
        for key, stats in results[0].splits[split].by_composition.items():
            mean = np.mean([r.splits[split].by_composition[key].means["min_fde"] for r in results])
            # A composition whose agents were all excluded has n = 0 and NaN means, stored as null.
            assert _value(block["by_composition"][key]["min_fde"]) == pytest.approx(
                mean, rel=1e-12, nan_ok=True
            )
            assert block["by_composition"][key]["n"] == stats.n
    seen, unseen = entry["metrics"]["test_seen"]["headline"], entry["metrics"]["test_unseen"]["headline"]
    gap = np.mean([unseen[m] / seen[m] - 1 for m in GAP_METRICS])
    assert entry["gap"]["value"] == pytest.approx(gap, rel=1e-12)
    seed_gaps = [r.comparison.gap for r in results]
    assert [s["gap"] for s in entry["seeds"]["per_seed"]] == pytest.approx(seed_gaps, rel=1e-12)
    assert entry["gap"]["std"] == pytest.approx(np.std(seed_gaps, ddof=1), rel=1e-9)
    assert entry["gap"]["ci"][0] == pytest.approx(
        np.mean([r.comparison.gap_ci[0] for r in results]), rel=1e-12
    )


def test_result_forms_give_the_same_entry(world, tmp_path):
    result = world["seeds"][0]
    path = result.save(tmp_path / "results.json")
    a = _entry(world, [result])
    b = _entry(world, [result.to_dict()])
    c = _entry(world, [str(path)])
    assert entry_json(a) == entry_json(b) == entry_json(c)


def test_seen_and_unseen_scored_separately(world):
    gt = world["gt"]
    noise, factor, _ = METHODS["mtr"]
    subs = submissions(gt, "mtr", noise, factor, 0)
    config = EvalConfig(n_bootstrap=50)
    seen = evaluate(
        subs[0],
        setting="closed_world",
        split="test_seen",
        gt=gt,
        splits_dir=world["splits_dir"],
        dataset="toy-synth",
        config=config,
    )
    unseen = evaluate(
        subs[1],
        setting="closed_world",
        split="test_unseen",
        gt=gt,
        splits_dir=world["splits_dir"],
        dataset="toy-synth",
        config=config,
    )
    entry = make_entry(seen, unseen, command="x", splits_dir=world["splits_dir"])
    joint = _entry(world, [world["seeds"][0]], command="x")
    assert entry["metrics"] == joint["metrics"]
    assert entry["gap"]["value"] == pytest.approx(joint["gap"]["value"], rel=1e-12)
    assert entry["gap"]["ci"] is None  # the gap's interval needs the two splits' replicates together


def test_external_reference_gives_no_own_gap_interval(world):
    gt = world["gt"]
    noise, factor, _ = METHODS["mtr_both"]
    other = evaluate(
        submissions(gt, "mtr_both", noise, factor, 0),
        setting="closed_world",
        gt=gt,
        splits_dir=world["splits_dir"],
        dataset="toy-synth",
        reference=world["seeds"][0],
        config=EvalConfig(n_bootstrap=50),
    )
    entry = make_entry(other, command="x", splits_dir=world["splits_dir"])
    assert entry["method"] == "mtr_both" and entry["display_name"] == "MTR + Both"
    own = np.mean(
        [
            other.splits["test_unseen"].headline[m] / other.splits["test_seen"].headline[m] - 1
            for m in GAP_METRICS
        ]
    )
    assert entry["gap"]["value"] == pytest.approx(own, rel=1e-12)
    assert entry["gap"]["ci"] is None


def test_deterministic_bytes(world, tmp_path):
    a = write_entry(_entry(world, world["seeds"]), tmp_path / "a")
    b = write_entry(_entry(world, world["seeds"]), tmp_path / "b")
    assert a.read_bytes() == b.read_bytes()


def test_write_and_read(world, tmp_path):
    entry = _entry(world, world["seeds"], seed_values=[0, 1, 2])
    path = write_entry(entry, tmp_path)
    assert path == tmp_path / "toy-synth" / "v1" / "closed_world" / "mtr.json" == entry_path(entry, tmp_path)
    assert read_entry(path) == json.loads(json.dumps(entry))
    assert sorted(p.name for p in path.parent.iterdir()) == ["mtr.json"]  # no temporary file left
    assert path.stat().st_mode & 0o044 == 0o044  # readable by others: it is published
    with pytest.raises(EntryError, match="exists"):
        write_entry(entry, tmp_path, overwrite=False)
    bad = dict(entry, command="")
    with pytest.raises(EntryError, match="command"):
        write_entry(bad, tmp_path)


def test_read_rejects_bad_files(tmp_path):
    nan = tmp_path / "nan.json"
    nan.write_text('{"x": NaN}')
    with pytest.raises(EntryError, match="not valid JSON"):
        read_entry(nan)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(EntryError, match="broken.json: not valid JSON"):
        read_entry(broken)
    with pytest.raises(EntryError, match="cannot read"):
        read_entry(tmp_path / "absent.json")


def test_errors(world, tmp_path):
    results = world["seeds"]
    with pytest.raises(EntryError, match="not a valid entry name"):
        _entry(world, results[:1], method="My Method")
    for name in ("mtr\n", "mtr\x00", "m\ttr"):  # Python's "$" alone would let the first one through
        with pytest.raises(EntryError, match="not a valid entry name"):
            _entry(world, results[:1], method=name)
    with pytest.raises(EntryError, match="code_url"):
        _entry(world, results[:1], code_url="https://example.org/\n")
    with pytest.raises(EntryError, match="code_url"):
        _entry(world, results[:1], code_url="javascript:alert(1)")
    with pytest.raises(EntryError, match="2 seed values for 3"):
        _entry(world, results, seed_values=[0, 1])
    with pytest.raises(EntryError, match="num_parameters"):
        _entry(world, results[:1], num_parameters=-1)
    with pytest.raises(EntryError, match="exact command"):
        _entry(world, results[:1], command=" ")
    with pytest.raises(EntryError, match="setting 'closed_world', not 'open_world'"):
        _entry(world, results[:1], setting="open_world")
    # One split only.
    single = EvalResult.from_dict(
        {
            **results[0].to_dict(),
            "splits": {"test_seen": results[0].splits["test_seen"].to_dict()},
            "comparison": None,
        }
    )
    with pytest.raises(EntryError, match="no test_unseen split"):
        _entry(world, [single])
    # Seeds of another setting or manifest, or evaluated with other bootstrap options.
    other = replace(results[1], manifest_sha256="cd" * 32)
    with pytest.raises(EntryError, match="manifest_sha256"):
        _entry(world, [results[0], other])
    with pytest.raises(EntryError, match="evaluation options"):
        _entry(world, [results[0], replace(results[1], config={**results[1].config, "n_bootstrap": 7})])
    # An unregistered manifest has no version; it may be given explicitly.
    stray = replace(results[0], manifest_sha256="ef" * 32)
    with pytest.raises(EntryError, match="not a registered split"):
        _entry(world, [stray])
    assert _entry(world, [stray], manifest_version=3)["manifest_version"] == "3"
    with pytest.raises(EntryError, match="not an evaluation result"):
        make_entry({"method": "x"}, command="x")
    with pytest.raises(EntryError, match="not a readable evaluation result"):
        make_entry(tmp_path / "absent.json", command="x")


def test_partial_submission_is_rejected(world):
    gt = world["gt"]
    noise, factor, _ = METHODS["mtr"]
    subs = submissions(gt, "mtr", noise, factor, 0)
    short = type(subs[1]).from_arrays(
        subs[1].scenario_id[5:],
        subs[1].track_id[5:],
        subs[1].trajectories[5:],
        subs[1].probabilities[5:],
        dataset=gt.dataset,
        setting=gt.setting,
        split="test_unseen",
        method="mtr",
        manifest_sha256=gt.manifest_sha256,
    )
    partial = evaluate(
        [subs[0], short],
        setting="closed_world",
        gt=gt,
        splits_dir=world["splits_dir"],
        dataset="toy-synth",
        config=EvalConfig(n_bootstrap=0, allow_missing=True),
    )
    with pytest.raises(EntryError, match="5 agents of test_unseen were not scored"):
        make_entry(partial, command="x", splits_dir=world["splits_dir"])


def test_entry_from_runs(world, tmp_path):
    runs = []
    for seed, result in enumerate(world["seeds"]):
        run = tmp_path / f"run{seed}"
        run.mkdir()
        result.save(run / "evaluation.json")
        history = [
            {"epoch": 0, "val_brier_min_fde": 3.0 + seed},
            {"epoch": 1, "val_brier_min_fde": 2.0 + seed},
            {"epoch": 2, "val_brier_min_fde": 2.5 + seed},
            {"epoch": 3, "val_brier_min_fde": math.nan},
        ]
        record = {
            "format": "longcomp-run/1",
            "config": {"method": "mtr", "train": {"seed": 10 + seed}},
            "num_parameters": 2_468_000,
            "history": history,
            "evaluation": "evaluation.json",
        }
        (run / "run.json").write_text(json.dumps(record))
        runs.append(run)
    entry = entry_from_runs(
        runs,
        command="for s in 10 11 12; do longcomp train ...; done",
        splits_dir=world["splits_dir"],
        notes="cpu preset, 2 epochs",
    )
    assert entry["method"] == "mtr" and entry["seeds"]["n"] == 3
    assert [s["seed"] for s in entry["seeds"]["per_seed"]] == [10, 11, 12]
    assert entry["num_parameters"] == 2_468_000
    assert entry["validation_score"]["value"] == pytest.approx(3.0)  # best epochs: 2, 3, 4
    assert entry["notes"] == "cpu preset, 2 epochs"
    assert entry["metrics"] == _entry(world, world["seeds"])["metrics"]
    (runs[1] / "evaluation.json").unlink()
    with pytest.raises(EntryError, match="has not been scored"):
        entry_from_runs(runs, command="x")
    with pytest.raises(EntryError, match="not a readable run record"):
        entry_from_runs([tmp_path / "nowhere"], command="x")


def test_budget_is_recorded_checked_and_optional(world):
    from longcomp_bench.leaderboard import consistency_errors, entry_schema_errors

    budget = {
        "preset": "cpu",
        "epochs": 10,
        "max_steps": None,
        "epochs_trained": 10,
        "steps": 2340,
        "batch_size": 32,
        "n_seeds": 3,
        "device": "cpu",
    }
    entry = _entry(world, world["seeds"], budget=budget)
    assert entry["budget"] == budget and consistency_errors(entry) == []
    assert "budget" not in _entry(world, world["seeds"])  # entries without one keep their old bytes
    with pytest.raises(EntryError, match="n_seeds"):
        _entry(world, world["seeds"][:1], budget=budget)
    wrong = json.loads(entry_json(entry))
    wrong["budget"]["n_seeds"] = 1
    assert consistency_errors(wrong) == ["budget.n_seeds is 1, but seeds.n is 3"]
    wrong["budget"]["steps"] = -1
    wrong["budget"]["extra"] = 1
    assert entry_schema_errors(wrong) == [
        "budget.steps: -1 is below the minimum 0",
        "budget: unknown field 'extra'",
    ]
