"""One module per ``longcomp`` verb; each defines ``register(subparsers)``.

``VERBS`` names every verb with its one-line help, so that ``longcomp --help`` lists them without
importing a single verb module, and ``longcomp VERB`` imports only ``VERB``'s module (its name with
``-`` as ``_``). Adding a verb is a module here and one line in ``VERBS``.
"""

from __future__ import annotations

from typing import Final

VERBS: Final[dict[str, str]] = {
    "characterize": "extract ego/social feature vectors and Kalman difficulty (sharded, resumable)",
    "convert": "convert a raw dataset into a ScenarioNet database",
    "demo": "run the whole pipeline (data, contexts, splits, baselines, table, figures, HTML report)",
    "evaluate": "score predictions: stratified metrics, Seen vs Unseen, bootstrap CIs",
    "export": "convert a submission to another benchmark's format",
    "gt-cache": "write the ground-truth cache of split(s) from a scenario database",
    "import-predictions": "convert the prediction dump of MTR's or UniTraj's evaluation code into a submission",
    "label": "fit per-type autoencoders (DEC) and k-means; write ego/social context labels",
    "leaderboard": "validate leaderboard entries, render README.md and index.html, add entries from runs",
    "make-splits": "build closed-world/open-world split manifests from a feature store and context labels",
    "materialize": "write exactly the scenario database a frozen benchmark was built from, checked against its card",
    "predict": "write a submission for one split with a run's trained model",
    "split-stats": "print statistics of the split manifests in a splits folder",
    "synth": "generate synthetic WOMD-like scenarios (ScenarioNet database)",
    "train": "train a reference baseline on a setting, write test_seen/test_unseen submissions and scores",
    "train-references": "train every learned reference (4 MTR variants x 2 settings), resumably; runs, entries, curves",
    "validate": "check a submission against the format and its split, without scoring",
    "verify-splits": "verify every split manifest registered in a splits folder",
}


def module_name(verb: str) -> str:
    """The module under ``longcomp_bench.cli.commands`` that defines ``verb``."""
    return verb.replace("-", "_")
