"""longcomp_bench: long-tail, compositional zero-shot evaluation of trajectory prediction.

The public face of the package::

    from longcomp_bench import load_split, evaluate

Stages live in subpackages that follow the pipeline:
``io`` -> ``features`` -> ``contexts`` -> ``splits`` -> ``evaluation`` -> ``baselines``, with
``synth`` (the built-in data), ``parallel`` (executors), ``viz``, ``leaderboard`` and ``cli`` on
top. Importing the package does not import torch; the learned stages import it when used.
"""

from __future__ import annotations

__version__ = "0.1.0"

from longcomp_bench.evaluation import EvalResult, Evaluator, Submission, evaluate  # noqa: E402
from longcomp_bench.io import Scenario, read_database, write_database  # noqa: E402
from longcomp_bench.splits import Split, load_split  # noqa: E402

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
