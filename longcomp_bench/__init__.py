"""longcomp_bench: long-tail, compositional zero-shot evaluation of trajectory prediction.

The public face of the package::

    from longcomp_bench import load_split, evaluate

Stages live in subpackages that follow the pipeline:
``io`` -> ``features`` -> ``contexts`` -> ``splits`` -> ``evaluation`` -> ``baselines``.
Names are imported lazily so that ``import longcomp_bench`` stays cheap (no torch import).
"""

from __future__ import annotations

import importlib
from typing import Any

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

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'longcomp_bench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
