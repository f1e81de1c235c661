"""``run_demo`` / ``longcomp demo``: every stage at a tiny scale, resuming, failures, a real database, the CLI."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from longcomp_bench.baselines.mtr.data import AgentCentricConfig
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.baselines.names import METHODS
from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.demo import (
    BENCHMARK_SCENARIOS,
    STAGES,
    DemoPlan,
    choose_agents,
    dataset_name,
    plan_for,
    run_demo,
)
from longcomp_bench.demo_report import TableRow, build_table
from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation import EvalResult

SETTINGS = ("closed_world", "open_world")
FAST_CONTEXTS = replace(ContextConfig(), size="small", pretrain_epochs=3, dec_epochs=1, n_fits=1)


def tiny_plan(n_scenarios: int = 24, methods: tuple[str, ...] = METHODS) -> DemoPlan:
    """Every stage, in seconds: a few scenarios, one training step of a very small MTR."""
    model = MTRConfig.tiny(
        "mtr",
        d_model=16,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        agent_hidden=16,
        map_hidden=16,
        head_hidden=16,
        num_decoder_layers=1,
        num_intention_points=8,
    )
    # A few dozen test agents: a difficulty class enters the table's values with one agent on each side.
    return DemoPlan(
        "quick",
        n_scenarios,
        methods=methods,
        epochs=1,
        max_steps=1,
        label_config=FAST_CONTEXTS,
        refit_config=FAST_CONTEXTS,
        model=model,
        projection="pca",
        min_class_agents=1,
        data=AgentCentricConfig(max_neighbors=8, max_polylines=16, scenarios_per_shard=8),
    )


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("demo") / "out"
    return run_demo(out, plan=tiny_plan(), workers=1, progress=False)


def test_every_stage_runs_and_writes_its_outputs(tiny_demo) -> None:
    result = tiny_demo
    assert result.ok, result.summary()
    assert [s.name for s in result.stages] == list(STAGES)
    assert all(s.status == "ok" for s in result.stages), result.summary()
    out = result.out
    for rel in (
        "db/dataset_summary.pkl",
        "features/_schema.json",
        "contexts/contexts.parquet",
        "splits/registry.json",
        "split_check.json",
        "results.md",
        "results.json",
        "report.html",
        "demo.json",
        "figures/results.png",
        "figures/contexts/latent_projections.png",
        "figures/contexts/cooccurrence.png",
        "figures/contexts/cluster_examples.png",
        "figures/splits/longcomp-synth_v1_closed_world.composition.png",
        "figures/splits/longcomp-synth_v1_open_world.composition.png",
        "leaderboard/index.html",
    ):
        assert (out / rel).is_file(), rel
    registry = json.loads((out / "splits" / "registry.json").read_text())
    assert {(e["dataset"], e["setting"], e["version"]) for e in registry["entries"]} == {
        ("longcomp-synth", s, "1") for s in SETTINGS
    }
    # A quick-sized synthetic set is not the frozen benchmark: the check says so instead of failing.
    assert result.split_check is not None and result.split_check.status == "not_applicable"
    for name in ("database", "features", "splits", "runs", "table", "figures", "report"):
        assert Path(result.outputs[name]).exists()
    record = json.loads((out / "demo.json").read_text())
    assert [s["name"] for s in record["stages"]] == list(STAGES) and len(record["runs"]) == 2 * len(METHODS)


def test_table_has_every_method_on_both_settings_with_relative_changes(tiny_demo) -> None:
    table = tiny_demo.table
    assert {(r.setting, r.method) for r in table.rows} == {(s, m) for s in SETTINGS for m in METHODS}
    for setting in SETTINGS:
        assert table.references[setting] == "mtr"
        # Every value of a setting averages the classes present (>= 1 agent) in both test splits of every run.
        runs = {
            r.method: EvalResult.load(Path(r.run_dir) / "evaluation.json") for r in table.rows_of(setting)
        }
        classes = [
            c
            for c in ("easy", "medium", "hard")
            if all(
                s.by_difficulty.get(c) is not None and s.by_difficulty[c].n >= 1
                for res in runs.values()
                for s in res.splits.values()
            )
        ]
        balance = table.balances[setting]
        assert classes and balance.common == tuple(classes) and balance.min_class_agents == 1

        def balanced(result, split, metric, classes=tuple(classes)):
            return sum(result.splits[split].by_difficulty[c].means[metric] for c in classes) / len(classes)

        mtr_seen = {m: balanced(runs["mtr"], "test_seen", m) for m in ("min_ade", "min_fde", "brier_min_fde")}
        for row in table.rows_of(setting):
            assert row.status == "ok" and row.n_seen > 0 and row.n_unseen > 0
            own = runs[row.method]
            for metric in ("min_ade", "min_fde", "brier_min_fde"):
                unseen = balanced(own, "test_unseen", metric)
                assert row.unseen[metric] == pytest.approx(unseen, rel=1e-12) and math.isfinite(unseen)
                assert row.relative_unseen[metric] == pytest.approx(unseen / mtr_seen[metric] - 1.0)
                assert row.relative_seen[metric] == pytest.approx(row.seen[metric] / mtr_seen[metric] - 1.0)
            assert row.own_gap == pytest.approx(
                sum(
                    balanced(own, "test_unseen", m) / balanced(own, "test_seen", m) - 1
                    for m in ("min_ade", "min_fde", "brier_min_fde")
                )
                / 3
            )
    text = table.text()
    for name in (
        "Constant velocity",
        "Kalman (6 modes)",
        "MTR + TMN-Inspired",
        "MTR + Auxiliary",
        "MTR + Both",
    ):
        assert text.count(name) == 2  # one row per setting
    assert "Seen Brier-FDE" in text and "Unseen ADE" in text and "(-)" in text
    assert (
        text.count("Difficulty classes: The balanced headline averages") == 2
        and "Scored agents (Seen / Unseen)" in text
    )
    saved = json.loads((tiny_demo.out / "results.json").read_text())
    assert len(saved["rows"]) == 2 * len(METHODS)


def test_report_is_self_contained(tiny_demo) -> None:
    page = (tiny_demo.out / "report.html").read_text(encoding="utf-8")
    n_figures = len(list((tiny_demo.out / "figures").rglob("*.png")))
    assert n_figures == 6 and page.count("data:image/png;base64,") == n_figures
    assert "<script" not in page and 'src="http' not in page and "<link" not in page
    for text in ("MTR + Both", "Stages", "Where the outputs went", "label contexts", "not_applicable"):
        assert text in page
    # The table's numbers, as printed.
    row = next(r for r in tiny_demo.table.rows if r.method == "kalman" and r.setting == "open_world")
    assert f"{row.unseen['min_fde']:.2f}" in page


def test_rerun_resumes_and_other_data_is_refused(tiny_demo) -> None:
    again = run_demo(tiny_demo.out, plan=tiny_plan(), workers=1, progress=False)
    assert again.ok
    for name in ("synth", "characterize", "label", "splits", "baselines"):
        assert again.stage(name).status == "reused", again.summary()
    assert all(r.status == "reused" for r in again.runs)
    assert again.table.to_dict() == tiny_demo.table.to_dict()
    with pytest.raises(ConfigError, match="other data"):
        run_demo(tiny_demo.out, plan=tiny_plan(), workers=1, seed=1, progress=False)
    with pytest.raises(ConfigError, match="other data"):
        run_demo(tiny_demo.out, plan=tiny_plan(n_scenarios=32), workers=1, progress=False)


def test_worker_tasks_pickle_and_a_finished_run_is_recognised(tiny_demo) -> None:
    # With --workers > 1 the runs go to a spawned process pool, which pickles the function and its task.
    import pickle

    from longcomp_bench import demo
    from longcomp_bench.splits.registry import lookup

    config = tiny_plan().run_config("mtr_both", "open_world", "longcomp-synth", "1", seed=0)
    run_dir = tiny_demo.out / "runs" / "quick" / "open_world" / "mtr_both"
    task = demo._RunTask(
        config=config,
        run_dir=str(run_dir),
        db=str(tiny_demo.out / "db"),
        features=str(tiny_demo.out / "features"),
        splits_dir=str(tiny_demo.out / "splits"),
        cache_dir=None,
        context_config=FAST_CONTEXTS,
        progress=False,
    )
    fn, restored = pickle.loads(pickle.dumps((demo._execute_run, task)))
    outcome = fn(restored)
    assert outcome.status == "reused" and outcome.method == "mtr_both"
    sha = lookup(tiny_demo.out / "splits", "longcomp-synth", "open_world", "1").sha256
    assert demo.finished_run(run_dir, config, sha) and not demo.finished_run(run_dir, config, "0" * 64)
    longer = replace(config, train=replace(config.train, max_steps=2))
    assert not demo.finished_run(run_dir, longer, sha)
    assert demo.stale_run(run_dir, longer) and not demo.stale_run(run_dir, config)


def test_a_failing_stage_is_reported_not_raised(tmp_path: Path) -> None:
    # One scenario: 8 agents with 8 ego x 8 social contexts leave no combination to hold out.
    result = run_demo(
        tmp_path / "out", plan=tiny_plan(n_scenarios=1, methods=("kalman",)), workers=1, progress=False
    )
    assert not result.ok
    assert result.stage("splits").status == "failed"
    assert "greedy holdout could not hold out any agent" in result.stage("splits").detail
    assert (tmp_path / "out" / "logs" / "splits.log").is_file()
    for name in ("baselines", "evaluate", "table"):
        assert result.stage(name).status == "skipped"
        assert result.stage(name).detail == "needs closed-world and open-world splits, which failed"
    assert result.stage("figures").status == "ok"  # the context figures need only the labels
    assert result.table is None and result.runs == ()
    page = (tmp_path / "out" / "report.html").read_text()
    assert "greedy holdout could not hold out any agent" in page and "No run produced scores" in page


def test_a_failing_run_leaves_the_others(tiny_demo, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from longcomp_bench.baselines import runner

    real = runner.run_baseline

    def flaky(config, *args, **kwargs):
        if config.method == "constant_velocity" and config.setting == "open_world":
            raise ConfigError("no velocity (test)")
        return real(config, *args, **kwargs)

    monkeypatch.setattr(runner, "run_baseline", flaky)
    out = tmp_path / "out"
    result = run_demo(
        out,
        db=tiny_demo.out / "db",
        plan=tiny_plan(methods=("constant_velocity", "kalman")),
        workers=1,
        progress=False,
    )
    assert result.stage("baselines").status == "partial" and not result.ok
    failed = [r for r in result.table.rows if r.status == "failed"]
    assert [(r.method, r.setting) for r in failed] == [("constant_velocity", "open_world")]
    assert (
        "no velocity (test)" in result.table.text()
        and "no velocity (test)" in (out / "report.html").read_text()
    )
    # Kalman is then compared with its own Seen values: MTR was not run.
    assert result.table.references == {"closed_world": None, "open_world": None}


def test_user_database_with_few_tracks_to_predict(tmp_path: Path) -> None:
    db = shared_path("unitraj_nuscenes")
    result = run_demo(
        tmp_path / "out",
        db=db,
        plan=tiny_plan(methods=("constant_velocity", "kalman", "mtr")),
        workers=1,
        progress=False,
    )
    assert result.stage("synth").status == "skipped"
    assert result.dataset == "nuscenes"
    features = json.loads((tmp_path / "out" / "features" / "_characterize.json").read_text())
    assert features["agents"] == "all"  # one focal agent per window: fewer than 2 per scenario
    assert result.split_check is not None and result.split_check.status == "not_applicable"
    for stage in result.stages:
        if stage.name != "synth":
            assert stage.status == "ok", result.summary()
    assert {(r.setting, r.method) for r in result.table.rows} == {
        (s, m) for s in SETTINGS for m in ("constant_velocity", "kalman", "mtr")
    }
    for row in result.table.rows:
        # MTR trains on 6 s futures too: its intention points use each agent's last valid step.
        assert row.status == "ok" and row.n_unseen > 0, row
    assert (tmp_path / "out" / "report.html").is_file() and not (tmp_path / "out" / "db").exists()


def test_plans_of_the_scales() -> None:
    quick, default, full = plan_for("quick"), plan_for("default"), plan_for("full")
    assert quick.n_scenarios < default.n_scenarios == full.n_scenarios == BENCHMARK_SCENARIOS
    assert set(full.methods) == set(METHODS) and full.max_steps is None and full.epochs is None
    # The default and full plans label like longcomp-synth v1 was labelled (one fit, k-means restarts);
    # the train-split refit of the TMN variants needs one fit too.
    v1 = ContextConfig(n_fits=1, dec_init="kmeans")
    assert (
        default.label_config == v1
        and full.label_config == v1
        and full.refit_config == ContextConfig(n_fits=1)
    )
    assert quick.max_steps < default.max_steps
    assert {"constant_velocity", "kalman", "mtr"} <= set(default.methods)
    config = default.run_config("mtr_both", "open_world", "longcomp-synth", "1", seed=3)
    assert config.model.variant == "mtr_both" and config.train.seed == 3 and config.version == "1"
    assert config.train.max_steps == default.max_steps and config.data.max_polylines == 128
    assert "optimisation steps" in default.budget()
    assert plan_for("quick", methods=["kalman"]).methods == ("kalman",)
    # UMAP's numba code compiles for minutes on a fresh environment: only the full scale uses it.
    assert (quick.projection, default.projection, full.projection) == ("pca", "pca", "auto")
    with pytest.raises(ConfigError, match="scale"):
        plan_for("huge")
    with pytest.raises(ConfigError, match="methods"):
        DemoPlan("quick", 10, methods=("lstm",))
    with pytest.raises(ConfigError, match="agents"):
        run_demo("unused", agents="some")


class _FakeScenario:
    def __init__(self, n: int) -> None:
        self.tracks_to_predict = np.arange(n)


class _FakeDatabase(list):
    root = Path("fake")


def test_agent_selection_rule() -> None:
    assert choose_agents(_FakeDatabase([_FakeScenario(4)] * 10))[0] == "tracks_to_predict"
    assert (
        choose_agents(_FakeDatabase([_FakeScenario(2), _FakeScenario(1), _FakeScenario(3)]))[0]
        == "tracks_to_predict"
    )
    selection, why = choose_agents(_FakeDatabase([_FakeScenario(1)] * 3 + [_FakeScenario(0)]))
    assert selection == "all" and "0.8 tracks_to_predict per scenario over 4 inspected" in why
    with pytest.raises(ConfigError, match="no scenario"):
        choose_agents(_FakeDatabase())
    assert dataset_name(["waymo"] * 3) == "waymo" and dataset_name(["my data/v1"]) == "my-data-v1"
    assert (
        dataset_name(["nuscenes", "waymo", "nuscenes"]) == "nuscenes-waymo"
        and dataset_name(["__"]) == "user-db"
    )


def test_table_without_reference_and_with_failures() -> None:
    seen = {"min_ade": 1.0, "min_fde": 2.0, "brier_min_fde": 2.5, "miss_rate": 0.1}
    unseen = {"min_ade": 1.5, "min_fde": 3.0, "brier_min_fde": 3.0, "miss_rate": 0.2}
    rows = [
        TableRow("open_world", "kalman", "ok", seen=seen, unseen=unseen, own_gap=0.4),
        TableRow("closed_world", "mtr", "ok", seen=seen, unseen=unseen),
        TableRow("closed_world", "kalman", "ok", seen=unseen, unseen=unseen),
        TableRow("closed_world", "mtr_both", "failed", message="out of memory"),
    ]
    table = build_table(rows, "toy", "3")
    assert table.settings() == ["closed_world", "open_world"]
    assert table.references == {"closed_world": "mtr", "open_world": None}
    kalman_cw = next(r for r in table.rows if r.method == "kalman" and r.setting == "closed_world")
    assert kalman_cw.relative_seen["min_ade"] == pytest.approx(0.5)
    kalman_ow = next(r for r in table.rows if r.setting == "open_world")
    assert kalman_ow.relative_unseen["min_fde"] == pytest.approx(0.5)
    text = table.text()
    assert "failed: out of memory" in text and "vs own Seen" in text and "toy v3" in text
    assert "1.00 (-)" in text and "1.50 (+50.0%)" in text and "+40.0%" in text
    md = table.markdown()
    assert md.count("| MTR + Both | failed: out of memory |") == 1


def test_cli_passes_its_arguments(
    tiny_demo, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import longcomp_bench.demo as demo
    from longcomp_bench.cli.main import main

    calls = []

    def fake(out, scale, **kwargs):
        calls.append((out, scale, kwargs))
        return tiny_demo

    monkeypatch.setattr(demo, "run_demo", fake)
    monkeypatch.setattr(sys, "argv", ["longcomp", "demo", "--out", str(tmp_path), "--quick"])
    assert (
        main(
            [
                "demo",
                "--out",
                str(tmp_path),
                "--quick",
                "--workers",
                "1",
                "--seed",
                "4",
                "--methods",
                "kalman, mtr",
            ]
        )
        == 0
    )
    out, scale, kwargs = calls[-1]
    assert out == tmp_path and scale == "quick"
    assert kwargs["workers"] == 1 and kwargs["seed"] == 4 and kwargs["methods"] == ["kalman", "mtr"]
    assert kwargs["db"] is None and kwargs["agents"] == "auto"
    lines = capsys.readouterr().out.strip().splitlines()
    assert "Stage timings:" in lines and str(tmp_path) in lines[-1] and "report.html" in lines[-1]
    assert kwargs["plan"] is None  # the scale's own plan
    main(["demo", "--out", str(tmp_path), "--full", "--db", str(tmp_path)])
    assert calls[-1][1] == "full" and calls[-1][2]["db"] == tmp_path
    main(["demo", "--out", str(tmp_path), "--projection", "umap", "--methods", "kalman"])
    plan = calls[-1][2]["plan"]
    assert plan.projection == "umap" and plan.scale == "default" and plan.methods == ("kalman",)
    with pytest.raises(SystemExit):
        main(["demo", "--out", str(tmp_path), "--quick", "--full"])
