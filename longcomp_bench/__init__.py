"""longcomp_bench: long-tail, compositional zero-shot evaluation of trajectory prediction.

The public face of the package::

    from longcomp_bench import load_split, evaluate

Stages live in subpackages that follow the pipeline:
``io`` -> ``features`` -> ``contexts`` -> ``splits`` -> ``evaluation`` -> ``baselines``, with
``synth`` (the built-in data), ``parallel`` (executors), ``viz``, ``leaderboard`` and ``cli`` on
top. The names below are imported on first use, so that ``import longcomp_bench`` stays cheap and
writing a submission needs nothing but numpy (no pyarrow, no torch).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_LAZY = {
    "load_split": "longcomp_bench.splits",
    "Split": "longcomp_bench.splits",
    "evaluate": "longcomp_bench.evaluation",
    "Evaluator": "longcomp_bench.evaluation",
    "Submission": "longcomp_bench.evaluation",
    "EvalResult": "longcomp_bench.evaluation",
    "Scenario": "longcomp_bench.io",
    "read_database": "longcomp_bench.io",
    "write_database": "longcomp_bench.io",
}

__all__ = [
    "EvalResult",
    "Evaluator",
    "Scenario",
    "Split",
    "Submission",
    "__version__",
    "evaluate",
    "load_split",
    "read_database",
    "write_database",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs
    from longcomp_bench.evaluation import EvalResult, Evaluator, Submission, evaluate
    from longcomp_bench.io import Scenario, read_database, write_database
    from longcomp_bench.splits import Split, load_split


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'longcomp_bench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
