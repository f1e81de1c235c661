"""``longcomp``'s start-up: the verb table, and which modules ``--help`` and the light verbs import.

Checked through ``sys.modules`` in a fresh interpreter, not by timing (``benchmarks/bench_cli_startup.py``
measures the time).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from longcomp_bench.cli import commands
from longcomp_bench.cli.commands import VERBS, module_name
from longcomp_bench.cli.main import build_parser, requested_verb
from longcomp_bench.resources import splits_dir

HEAVY = ("torch", "sklearn", "scipy", "matplotlib")
LIGHT_VERBS = (
    "validate",
    "evaluate",
    "split-stats",
    "verify-splits",
    "export",
    "import-predictions",
    "materialize",
)
_PROBE = f"""
import json, sys
from longcomp_bench.cli.main import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:  # --help exits
    code = exc.code
modules = sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r} or m.startswith("longcomp_bench.cli.commands."))
print(json.dumps({{"code": code, "modules": modules, "numba": "numba" in sys.modules}}))
"""


def _run(*argv: str) -> tuple[int, list[str], list[str]]:
    """(exit code, heavy modules, verb modules) of ``longcomp ARGV`` in a fresh interpreter.

    numba (the optional ``fast`` extra behind the metric kernel) imports scipy itself whenever scipy is
    installed, so scipy counts as heavy only where numba was not loaded: what is checked is that our own
    code never reaches for it.
    """
    done = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, check=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    verbs = [m.rsplit(".", 1)[1] for m in result["modules"] if m.startswith("longcomp_bench.cli.commands.")]
    heavy = [
        m
        for m in result["modules"]
        if not m.startswith("longcomp_bench.") and not (result["numba"] and m.split(".")[0] == "scipy")
    ]
    return result["code"], heavy, verbs


def test_the_verb_table_lists_every_verb_module_with_its_help() -> None:
    modules = {m.name for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_")}
    assert modules == {module_name(v) for v in VERBS}
    for verb, help_text in VERBS.items():
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        importlib.import_module(f"{commands.__name__}.{module_name(verb)}").register(sub)
        assert list(sub.choices) == [verb]
        assert [a.help for a in sub._choices_actions] == [help_text]
    full = build_parser()
    assert set(full._subparsers._group_actions[0].choices) == set(VERBS)
    assert requested_verb(["--version"]) is None and requested_verb(["export", "av2", "x"]) == "export"


def test_help_imports_no_verb_module_and_nothing_heavy() -> None:
    code, heavy, verbs = _run("--help")
    assert code == 0 and heavy == [] and verbs == []


@pytest.mark.parametrize("verb", LIGHT_VERBS)
def test_a_light_verb_imports_only_its_own_module_and_nothing_heavy(verb: str) -> None:
    code, heavy, verbs = _run(verb, "--help")
    assert code == 0 and heavy == [] and verbs == [module_name(verb)]


def test_the_light_verbs_run_without_torch_sklearn_scipy_or_matplotlib(tmp_path: Path) -> None:
    from longcomp_bench.evaluation.groundtruth import ground_truth_from_arrays
    from longcomp_bench.evaluation.submission import Submission

    n = 12
    manifest = pa.table(
        {
            "scenario_id": [f"s{i // 2}" for i in range(n)],
            "track_id": pa.array(np.arange(n) % 2 + 1, pa.int64()),
            "object_type": ["VEHICLE"] * n,
            "split": ["test_seen", "test_unseen"] * (n // 2),
            "c_e": ["VEHICLE/0"] * n,
            "c_s": [f"VEHICLE/{i % 3}" for i in range(n)],
            "kalman_2s": [0.5] * n,
            "kalman_4s": [1.0] * n,
            "kalman_6s": np.linspace(1, 80, n),
            "kalman_mean": [1.0] * n,
            "difficulty_class": ["easy", "medium", "hard"] * (n // 3),
        }
    )
    rng = np.random.default_rng(0)
    future = rng.normal(size=(n, 80, 2)).cumsum(axis=1)
    truth = ground_truth_from_arrays(
        manifest, "ab" * 32, future, np.ones((n, 80), bool), setting="closed_world", dataset="longcomp-synth"
    )
    gt = truth.save(tmp_path / "gt.npz")
    paths = []
    for split in ("test_seen", "test_unseen"):
        rows = np.flatnonzero(truth.split == split)
        paths.append(
            Submission.from_arrays(
                truth.scenario_id[rows],
                truth.track_id[rows],
                future[rows][:, None] + rng.normal(size=(len(rows), 6, 80, 2)),
                np.full((len(rows), 6), 1 / 6),
                dataset="longcomp-synth",
                setting="closed_world",
                split=split,
                method="m",
                manifest_sha256="ab" * 32,
            ).write(tmp_path / f"{split}.npz")
        )
    for argv in (
        ["validate", str(paths[1]), "--gt", str(gt)],
        [
            "evaluate",
            *map(str, paths),
            "--gt",
            str(gt),
            "--out",
            str(tmp_path / "r.json"),
            "--bootstrap",
            "20",
        ],
        ["split-stats", str(splits_dir())],
        ["verify-splits", str(splits_dir())],
        ["export", "av2", str(paths[1]), "--out", str(tmp_path / "av2.parquet"), "--layout", "av2-0.2"],
    ):
        code, heavy, verbs = _run(*argv)
        assert (code, heavy, verbs) == (0, [], [module_name(argv[0])]), argv
