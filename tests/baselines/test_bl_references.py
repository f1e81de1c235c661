"""``train_references`` / ``longcomp train-references`` end to end on a tiny benchmark: every run, its
files and entry, resuming after a kill without retraining, refusing changed inputs, processes side by side."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from bl_fixtures import MICRO_DATA, micro_model
from bl_scenes import focal_keys, make_scenario

import longcomp_bench.baselines.runner as runner
from longcomp_bench.baselines.names import VARIANTS
from longcomp_bench.baselines.references import (
    IDENTITY_FILE,
    REFERENCE_EPOCHS,
    ReferencePlan,
    newest_version,
    train_references,
)
from longcomp_bench.cli.main import main
from longcomp_bench.errors import ConfigError

DATASET = "tiny-synth"
SETTINGS = ("closed_world", "open_world")
N_SCENARIOS = 60


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _scenarios(shift: float = 0.0):
    scenarios = [make_scenario(i) for i in range(N_SCENARIOS)]
    if shift:  # another database: the first scenario's tracks moved by `shift` metres
        tracks = scenarios[0].tracks
        moved = dataclasses.replace(tracks, position=tracks.position + shift)
        scenarios[0] = dataclasses.replace(scenarios[0], tracks=moved)
    return scenarios


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A database, a feature store and both settings, as versions 1 and 2, of 60 hand-built scenarios."""
    from longcomp_bench.features.schema import Column, VectorSchema
    from longcomp_bench.features.store import write_features
    from longcomp_bench.features.table import FeatureTable
    from longcomp_bench.io.database import write_database
    from longcomp_bench.splits.agents import SplitAgents
    from longcomp_bench.splits.build import write_settings
    from longcomp_bench.splits.config import SplitConfig

    root = tmp_path_factory.mktemp("references")
    scenarios = _scenarios()
    sid, tid = focal_keys(scenarios)
    types = np.concatenate([s.tracks.object_types[s.tracks_to_predict] for s in scenarios]).astype(str)
    n = len(sid)
    rng = np.random.default_rng(0)
    pop = 1.0 / np.arange(1, 8)
    k_e = rng.choice(7, n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (k_e * 3) % 7, rng.choice(7, n, p=pop / pop.sum()))
    k2 = (rng.uniform(1, 20, 7)[k_e] + rng.uniform(1, 20, 7)[k_s]) * rng.lognormal(0, 0.5, n) * 0.3
    kalman = np.stack([k2, 2.2 * k2, 3.5 * k2], 1)
    agents = SplitAgents.from_arrays(
        sid,
        tid,
        types,
        np.char.add(np.char.add(types, "/"), k_e.astype(str)),
        np.char.add(np.char.add(types, "/"), k_s.astype(str)),
        kalman,
    )
    for version in (1, 2):
        write_settings(
            agents,
            root / "splits",
            settings=SETTINGS,
            config=SplitConfig(seed=version),
            dataset=DATASET,
            version=version,
        )
    db = write_database(scenarios, root / "db", progress=False)
    ego = VectorSchema("ego", tuple(Column("g", f"e{i}", "value", "continuous") for i in range(6)))
    social = VectorSchema("social", tuple(Column("g", f"s{i}", "value", "continuous") for i in range(5)))
    table = FeatureTable(
        scenario_id=sid,
        track_id=tid,
        object_type=types,
        ego=(rng.normal(size=(n, 6)) + k_e[:, None]).astype(np.float32),
        social=(rng.normal(size=(n, 5)) + k_s[:, None]).astype(np.float32),
        kalman=kalman,
        kalman_mean=kalman.mean(1),
        difficulty_class=np.full(n, "easy"),
        ego_schema=ego,
        social_schema=social,
    )
    features = write_features(table, root / "features")
    return {"root": root, "db": db, "splits": root / "splits", "features": features}


def _plan(**changes) -> ReferencePlan:
    from longcomp_bench.contexts import ContextConfig

    refit = dataclasses.replace(
        ContextConfig(), size="small", pretrain_epochs=2, dec_epochs=1, n_clusters=3, n_fits=1
    )
    plan = ReferencePlan(
        dataset=DATASET,
        epochs=1,
        max_steps=2,
        batch_size=16,
        data=MICRO_DATA,
        model=micro_model("mtr"),
        refit_config=refit,
    )
    return dataclasses.replace(plan, **changes)


class _Counter:
    """Counts ``train_model`` calls by run folder; simulates a kill right after the ``kill_at``-th one trained."""

    def __init__(self, monkeypatch, kill_at: int | None = None) -> None:
        self.calls: list[str] = []
        self.kill_at = kill_at
        real = runner.train_model

        def counted(*args, **kwargs):
            self.calls.append(str(args[4]))
            result = real(*args, **kwargs)
            if self.kill_at is not None and len(self.calls) == self.kill_at:
                raise KeyboardInterrupt  # killed after training, before predicting and scoring
            return result

        monkeypatch.setattr(runner, "train_model", counted)


def _mtimes(folder):
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def test_trains_every_reference_resumes_after_a_kill_and_refuses_changed_inputs(world, tmp_path, monkeypatch):
    from longcomp_bench.evaluation import EvalResult
    from longcomp_bench.evaluation.api import validate_submission
    from longcomp_bench.io.database import write_database
    from longcomp_bench.leaderboard import read_entries, validate_leaderboard

    out = tmp_path / "work"
    plan = _plan()
    kwargs = dict(features=world["features"], splits_dir=world["splits"], progress=False)
    assert newest_version(DATASET, SETTINGS, world["splits"]) == "2"

    killed = _Counter(monkeypatch, kill_at=2)
    with pytest.raises(KeyboardInterrupt):
        train_references(plan, out, world["db"], **kwargs)
    first, second = (out / "runs" / "closed_world" / m / "seed-0" for m in ("mtr", "mtr_tmn"))
    assert killed.calls == [str(first), str(second)]
    assert json.loads((first / IDENTITY_FILE).read_text())["status"] == "done"
    assert json.loads((second / IDENTITY_FILE).read_text())["status"] == "training"
    assert (second / "checkpoints" / "last.pt").is_file() and not (second / "evaluation.json").exists()
    finished_before, trained_before = _mtimes(first), _mtimes(second / "checkpoints")

    resumed = _Counter(monkeypatch)
    result = train_references(plan, out, world["db"], **kwargs)
    runs = {(r.setting, r.method): r for r in result.runs}
    assert len(result.runs) == 2 * len(VARIANTS) and result.version == "2"
    assert str(first) not in resumed.calls and len(resumed.calls) == 2 * len(VARIANTS) - 1
    assert _mtimes(first) == finished_before  # the finished run was not touched
    assert _mtimes(second / "checkpoints") == trained_before  # nor retrained: it only predicted and scored
    assert runs[("closed_world", "mtr")].status == "skipped"
    assert (
        runs[("closed_world", "mtr_tmn")].status == "trained"
        and runs[("closed_world", "mtr_tmn")].steps_now == 0
    )
    for stats in result.runs:
        run = out / "runs" / stats.setting / stats.method / "seed-0"
        assert stats.steps == 2 and stats.epochs_trained == 1
        if stats.status == "trained" and stats.steps_now:
            assert (
                stats.samples_per_s > 0
                and stats.peak_memory_bytes > 0
                and stats.memory_kind.startswith("rss")
            )
        record = json.loads((run / "run.json").read_text())
        assert record["config"]["method"] == stats.method and record["split_version"] == "2"
        history = json.loads((run / "history.json").read_text())
        assert (
            [h["steps"] for h in history] == [2]
            and history[0]["train_s"] > 0
            and "val_brier_min_fde" in history[0]
        )
        assert (run / "checkpoints" / "best.pt").is_file()
        for split in ("test_seen", "test_unseen"):
            (report,) = validate_submission(
                run / "predictions" / f"{split}.npz",
                setting=stats.setting,
                split=split,
                dataset=DATASET,
                version="2",
                splits_dir=world["splits"],
            )
            assert report.n_agents == record["split_sizes"][split]
        assert set(EvalResult.load(run / "evaluation.json").splits) == {"test_seen", "test_unseen"}
        assert json.loads((run / IDENTITY_FILE).read_text())["status"] == "done"
    report = validate_leaderboard(out / "leaderboard", splits_dir=world["splits"])
    assert report.ok, report.problems
    entries = read_entries(out / "leaderboard")
    assert {(e["setting"], e["method"]) for _, e in entries} == {(s, m) for s in SETTINGS for m in VARIANTS}
    for _, entry in entries:
        assert entry["budget"] == {
            "preset": "cpu",
            "epochs": 1,
            "max_steps": 2,
            "epochs_trained": 1,
            "steps": 2,
            "batch_size": 16,
            "n_seeds": 1,
            "device": "cpu",
        }
        assert entry["manifest_version"] == "2" and entry["seeds"]["n"] == 1
        assert "--max-steps 2" in entry["command"] and "--version 2" in entry["command"]
    assert result.figure is not None and result.figure.stat().st_size > 0
    summary = json.loads((out / "references.json").read_text())
    assert len(summary["runs"]) == 2 * len(VARIANTS) and summary["version"] == "2"

    again = _Counter(monkeypatch)
    everything = _mtimes(out / "runs")
    assert all(r.status == "skipped" for r in train_references(plan, out, world["db"], **kwargs).runs)
    assert again.calls == [] and _mtimes(out / "runs") == everything

    with pytest.raises(ConfigError, match=r"run mtr/closed_world/seed-0 .*config\.train\.epochs: 1 -> 2"):
        train_references(dataclasses.replace(plan, epochs=2), out, world["db"], **kwargs)
    other_db = write_database(_scenarios(shift=1.0), tmp_path / "other_db", progress=False)
    with pytest.raises(ConfigError, match=r"run mtr/closed_world/seed-0 .*database: "):
        train_references(plan, out, other_db, **kwargs)
    with pytest.raises(ConfigError, match=r"manifest_sha256"):
        train_references(dataclasses.replace(plan, version="1"), out, world["db"], **kwargs)
    assert again.calls == [] and _mtimes(out / "runs") == everything  # refused before any work


def test_cli_runs_side_by_side_in_processes(world, tmp_path, capsys):
    model, data = tmp_path / "model.json", tmp_path / "data.json"
    model.write_text(json.dumps(micro_model("mtr").to_dict()))
    data.write_text(json.dumps({"max_neighbors": 8, "max_polylines": 16}))  # the other fields: the preset's
    out = tmp_path / "cli"
    code = main(
        [
            "train-references",
            "--dataset",
            DATASET,
            "--version",
            "1",
            "--db",
            str(world["db"]),
            "--splits-dir",
            str(world["splits"]),
            "--out",
            str(out),
            "--methods",
            "mtr_aux",
            "--epochs",
            "1",
            "--max-steps",
            "2",
            "--batch-size",
            "8",
            "--parallel",
            "2",
            "--model-config",
            str(model),
            "--data-config",
            str(data),
        ]
    )
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "2 reference runs of tiny-synth v1 (2 trained now" in lines[-1]
    assert all(
        "2 of 2 steps now" in line and "samples/s" in line and "peak rss" in line for line in lines[:-1]
    )
    for setting in SETTINGS:
        record = json.loads((out / "runs" / setting / "mtr_aux" / "seed-0" / "run.json").read_text())
        assert record["history"][-1]["steps"] == 2 and record["config"]["train"]["batch_size"] == 8
        assert (
            record["config"]["data"]["max_polylines"] == 16
            and record["config"]["model"]["variant"] == "mtr_aux"
        )
        assert record["num_parameters"] < 100_000
        assert (
            out / "leaderboard" / DATASET / f"v{record['split_version']}" / setting / "mtr_aux.json"
        ).is_file()


def test_plan_checks_its_fields():
    assert ReferencePlan().run_epochs == REFERENCE_EPOCHS["cpu"] == 10
    assert ReferencePlan(preset="paper").run_config("mtr", "open_world", 2, "1").train.batch_size == 192
    config = _plan(seeds=(3,)).run_config("mtr_both", "closed_world", 3, "2")
    assert config.model.variant == "mtr_both" and config.train.seed == 3 and config.version == "2"
    for bad in (
        dict(methods=("kalman",)),
        dict(methods=()),
        dict(settings=("closed_world",) * 2),
        dict(seeds=()),
        dict(preset="huge"),
        dict(device="tpu"),
        dict(parallel=0),
        dict(epochs=0),
    ):
        with pytest.raises(ConfigError):
            ReferencePlan(**bad)
