"""longcomp_bench.evaluation: submissions, ground truth, difficulty-stratified metrics, Seen vs Unseen.

Public names (imported on first use, so that ``from longcomp_bench.evaluation import Submission``
loads numpy only, and writing a submission needs neither torch nor pyarrow):

* ``Submission``, ``SubmissionMeta``, ``SubmissionWriter``, ``open_submission``: the submission format;
* ``GroundTruth``, ``build_gt_cache``, ``save_gt``, ``load_gt``: the ground-truth cache;
* ``Evaluator``, ``EvalConfig``: the streaming, self-describing evaluator;
* ``evaluate``, ``validate_submission``: the entry points; ``EvalResult``: what ``evaluate`` returns;
* ``ClassBalance``: which difficulty classes the headlines average; ``rebalance_together``: one
  choice of classes for results set side by side;
* ``agent_metrics``: the per-agent metric kernel; ``export_av2``: the Argoverse 2 export.
"""

from __future__ import annotations

import importlib
from typing import Any, Final

_EXPORTS: Final = {
    "Submission": "submission",
    "SubmissionMeta": "submission",
    "SubmissionWriter": "submission",
    "SubmissionReader": "submission",
    "open_submission": "submission",
    "GroundTruth": "groundtruth",
    "build_gt_cache": "groundtruth",
    "save_gt": "groundtruth",
    "load_gt": "groundtruth",
    "ground_truth_from_arrays": "groundtruth",
    "Evaluator": "evaluator",
    "EvalConfig": "evaluator",
    "EvalResult": "result",
    "SplitResult": "result",
    "Comparison": "result",
    "rebalance_together": "result",
    "ClassBalance": "stratify",
    "evaluate": "api",
    "validate_submission": "api",
    "ValidationReport": "api",
    "agent_metrics": "metrics",
    "export_av2": "export",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
