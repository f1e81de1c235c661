"""The labelling job: features parquet -> fitted model, contexts parquet and a JSON report."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.contexts.model import ContextAssignments, ContextModel, fit_contexts, json_safe
from longcomp_bench.contexts.store import CONTEXTS_FILE, ContextTable, write_contexts
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.scenario import FOCAL_TYPES
from longcomp_bench.typing import BoolArray, Int64Array, IntArray, StrArray

if TYPE_CHECKING:
    from longcomp_bench.parallel import Executor

MODEL_DIR: Final = "model"
CHECKPOINT_DIR: Final = "checkpoints"
REPORT_FILE: Final = "report.json"
CONFIG_FILE: Final = "config.json"


def label_sort_key(label: str) -> tuple[int, str, int, str]:
    """Sort key of a label ``"<TYPE>/<cluster>"``: type rank, then cluster number."""
    object_type, _, cluster = label.rpartition("/")
    type_rank = FOCAL_TYPES.index(object_type) if object_type in FOCAL_TYPES else len(FOCAL_TYPES)
    return (type_rank, object_type, int(cluster) if cluster.isdigit() else -1, cluster)


def sort_labels(labels: Sequence[str] | StrArray) -> list[str]:
    """Distinct labels ordered by type (VEHICLE, PEDESTRIAN, CYCLIST, others) then cluster number."""
    return sorted({str(label) for label in labels}, key=label_sort_key)


@dataclass(frozen=True)
class Cooccurrence:
    """Counts of agents per (c_e, c_s) pair.

    Attributes:
        rows: ego labels, in ``sort_labels`` order.
        cols: social labels, in ``sort_labels`` order.
        counts: (len(rows), len(cols)) int64 agent counts.
    """

    rows: tuple[str, ...]
    cols: tuple[str, ...]
    counts: Int64Array

    def to_dict(self) -> dict[str, Any]:
        """The matrix as JSON-ready values (row labels, column labels, counts)."""
        return {"rows": list(self.rows), "cols": list(self.cols), "counts": self.counts.tolist()}

    def for_type(self, object_type: str) -> Cooccurrence:
        """The block of one object type (labels of different types never co-occur)."""
        r = [i for i, label in enumerate(self.rows) if label.rpartition("/")[0] == object_type]
        c = [j for j, label in enumerate(self.cols) if label.rpartition("/")[0] == object_type]
        return Cooccurrence(
            tuple(self.rows[i] for i in r), tuple(self.cols[j] for j in c), self.counts[np.ix_(r, c)]
        )


def cooccurrence(c_e: StrArray, c_s: StrArray) -> Cooccurrence:
    """The c_e x c_s count matrix of N agents with labels ``c_e`` (N,) and ``c_s`` (N,)."""
    rows, cols = sort_labels(c_e), sort_labels(c_s)
    row_index = {label: i for i, label in enumerate(rows)}
    col_index = {label: j for j, label in enumerate(cols)}
    ego_idx = np.array([row_index[str(v)] for v in c_e], dtype=np.int64)
    social_idx = np.array([col_index[str(v)] for v in c_s], dtype=np.int64)
    counts = np.zeros((len(rows), len(cols)), dtype=np.int64)
    np.add.at(counts, (ego_idx, social_idx), 1)
    return Cooccurrence(tuple(rows), tuple(cols), counts)


def cluster_sizes(labels: StrArray) -> dict[str, int]:
    """Agents per label, in ``sort_labels`` order."""
    values, counts = np.unique(np.asarray(labels, dtype=str), return_counts=True)
    by_label = dict(zip(values.tolist(), counts.tolist()))
    return {label: int(by_label[label]) for label in sort_labels(values)}


def context_report(
    model: ContextModel, contexts: ContextTable, near_border: dict[str, int] | None = None
) -> dict[str, Any]:
    """The labelling report.

    Silhouettes, methods, cluster sizes, the c_e x c_s co-occurrence and, when given, the agents within
    rounding of a cluster border (``ContextAssignments.near_border``).
    """
    return json_safe(
        {
            "n_agents": len(contexts),
            "n_fit": model.n_fit,
            "near_border": near_border,
            "silhouettes": model.silhouettes(),
            "stability": model.stability(),
            "methods": {key: space.method for key, space in model.spaces.items()},
            "cluster_sizes": {"ego": cluster_sizes(contexts.c_e), "social": cluster_sizes(contexts.c_s)},
            "cooccurrence": cooccurrence(contexts.c_e, contexts.c_s).to_dict(),
            "model": model.report,
        }
    )


def contexts_of(model: ContextModel, features: FeatureTable) -> ContextTable:
    """Labels and latents of every row of ``features``, keyed like the feature table."""
    return _table(features, model.assign(features))


def _table(features: FeatureTable, out: ContextAssignments) -> ContextTable:
    return ContextTable(
        scenario_id=features.scenario_id.astype(str),
        track_id=features.track_id.astype(np.int64),
        object_type=features.object_type.astype(str),
        c_e=out.c_e,
        c_s=out.c_s,
        z_e=out.z_e,
        z_s=out.z_s,
    )


def label_table(
    features: FeatureTable,
    out_dir: str | os.PathLike[str],
    config: ContextConfig = ContextConfig(),
    *,
    subset: BoolArray | IntArray | None = None,
    progress: bool = True,
    model: ContextModel | None = None,
    executor: Executor | None = None,
) -> Path:
    """Fit on ``features`` (or its ``subset``), label every row, and write the outputs.

    Writes under ``out_dir``: ``contexts.parquet``, ``model/`` (``ContextModel.save``),
    ``report.json`` (``context_report``) and ``config.json``. Each fitted space is also kept in
    ``checkpoints/`` with a done marker, so an interrupted job resumes where it stopped, and a
    rerun with the same features and config refits nothing and rewrites the same bytes.

    Args:
        features: the feature table.
        out_dir: output folder.
        config: stage configuration (ignored when ``model`` is given: the model's own is used).
        subset: rows to fit on (None = all).
        progress: progress bar on stderr.
        model: an already fitted model (e.g. ``load_context_model("longcomp-synth", "2")``, the
            one shipped with a benchmark); nothing is fitted, every row is labelled with it.
        executor: runs the independent fits (``fit_contexts``); the outputs do not depend on it.

    Returns:
        The path of ``contexts.parquet``.
    """
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    if model is None:
        model = fit_contexts(
            features,
            subset=subset,
            config=config,
            progress=progress,
            checkpoint_dir=root / CHECKPOINT_DIR,
            executor=executor,
        )
    assignments = model.assign(features)
    contexts = _table(features, assignments)
    model.save(root / MODEL_DIR)
    atomic_write_text(root / CONFIG_FILE, model.config.to_json() + "\n")
    report = context_report(model, contexts, assignments.near_border())
    atomic_write_text(root / REPORT_FILE, json.dumps(report, indent=1) + "\n")
    return write_contexts(contexts, root / CONTEXTS_FILE)


def label_features(
    features_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: ContextConfig = ContextConfig(),
    *,
    progress: bool = True,
    model: ContextModel | None = None,
    executor: Executor | None = None,
) -> Path:
    """``label_table`` on the features parquet folder at ``features_path``; returns ``contexts.parquet``."""
    from longcomp_bench.features.store import read_features

    return label_table(
        read_features(features_path), out_dir, config, progress=progress, model=model, executor=executor
    )
