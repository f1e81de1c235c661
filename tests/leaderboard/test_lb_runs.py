"""Entries from real ``run_baseline`` folders (``longcomp leaderboard add``), on generated scenarios."""

from __future__ import annotations

import math

import numpy as np
import pytest

from longcomp_bench.cli.main import main
from longcomp_bench.io.scenario import track_id_to_int
from longcomp_bench.leaderboard import read_entry, validate_leaderboard

N_SCENARIOS = 30


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from longcomp_bench.baselines.runner import RunConfig, run_baseline
    from longcomp_bench.io.database import write_database
    from longcomp_bench.splits.agents import SplitAgents
    from longcomp_bench.splits.build import write_settings
    from longcomp_bench.synth import generate

    root = tmp_path_factory.mktemp("lb_runs")
    scenarios = list(generate(N_SCENARIOS, seed=0))
    focal = [
        (s.scenario_id, track_id_to_int(t), k)
        for s in scenarios
        for t, k in zip(s.tracks.ids[s.tracks_to_predict], s.tracks.object_types[s.tracks_to_predict])
    ]
    sid = np.array([f[0] for f in focal])
    tid = np.array([f[1] for f in focal], dtype=np.int64)
    types = np.array([f[2] for f in focal]).astype(str)
    rng = np.random.default_rng(0)
    n = len(sid)
    pop = 1.0 / np.arange(1, 6)
    k_e = rng.choice(5, n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (k_e * 3) % 5, rng.choice(5, n, p=pop / pop.sum()))
    k2 = (rng.uniform(1, 20, 5)[k_e] + rng.uniform(1, 20, 5)[k_s]) * rng.lognormal(0, 0.5, n) * 0.4
    agents = SplitAgents.from_arrays(
        sid,
        tid,
        types,
        np.char.add(np.char.add(types, "/"), k_e.astype(str)),
        np.char.add(np.char.add(types, "/"), k_s.astype(str)),
        np.stack([k2, 2.2 * k2, 3.5 * k2], 1),
    )
    splits_dir = root / "splits"
    write_settings(agents, splits_dir, settings=("closed_world",), dataset="toy-synth")
    db = write_database(scenarios, root / "db", progress=False)
    run_dir = root / "run_kalman"
    run_baseline(
        RunConfig(method="kalman", setting="closed_world", dataset="toy-synth"),
        run_dir,
        db,
        splits_dir=splits_dir,
        progress=False,
    )
    return {"root": root, "splits_dir": splits_dir, "run": run_dir}


def test_add_from_a_run_folder(run, capsys):
    board = run["root"] / "board"
    command = "longcomp train --model kalman --setting closed_world --db DB --out runs/kalman"
    rc = main(
        [
            "leaderboard",
            "add",
            str(run["run"]),
            "--command",
            command,
            "--dir",
            str(board),
            "--splits-dir",
            str(run["splits_dir"]),
            "--notes",
            "no training",
        ]
    )
    assert rc == 0
    path = board / "toy-synth" / "v1" / "closed_world" / "kalman.json"
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith(f"(1 seed) to {path}")
    entry = read_entry(path)
    assert (entry["method"], entry["display_name"], entry["num_parameters"]) == (
        "kalman",
        "Kalman (6 modes)",
        0,
    )
    assert entry["validation_score"] is None and entry["seeds"]["per_seed"][0]["seed"] is None
    assert entry["command"] == command and entry["notes"] == "no training"
    # The run's own evaluation is what the entry reports.
    from longcomp_bench.evaluation.result import EvalResult

    result = EvalResult.load(run["run"] / "evaluation.json")
    unseen = result.splits["test_unseen"]
    # (30 scenarios hold fewer than 50 agents of any class: undefined headlines, null in the entry.)
    assert entry["metrics"]["test_unseen"]["headline"] == {
        m: None if math.isnan(v) else v for m, v in unseen.headline.items()
    }
    assert entry["metrics"]["test_unseen"]["headline_classes"] == list(unseen.headline_classes)
    assert validate_leaderboard(board, splits_dir=run["splits_dir"]).ok
