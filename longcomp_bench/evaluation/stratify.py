"""Aggregation of per-agent metric values: overall, per group, difficulty-balanced and worst group.

Sums run over agents in the ground truth's row order (never in submission order), so aggregates do
not depend on how a submission was ordered, batched or sharded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from longcomp_bench.evaluation.constants import METRIC_NAMES
from longcomp_bench.features.difficulty import DIFFICULTY_CLASSES as CLASS_LABELS
from longcomp_bench.typing import Float64Array, IntArray, StrArray

# UniTraj classes by the 6 s Kalman value (easy [0, 30), medium [30, 60), hard [60, inf) m); the
# features stage lists them in that order, followed by the label of agents without a 6 s value.
NO_CLASS: Final = CLASS_LABELS[-1]
DIFFICULTY_CLASSES: Final = tuple(c for c in CLASS_LABELS if c != NO_CLASS)
MIN_GROUP_SIZE: Final = 10  # agents a composition needs to be eligible as the worst group


@dataclass(frozen=True)
class GroupStats:
    """Means of the metrics over one group of agents.

    Attributes:
        n: agents scored (with a valid future step).
        means: metric name -> mean over the ``n`` agents (NaN when ``n`` is 0); ``miss_rate`` is a fraction.
        n_excluded: agents of the group without a valid future step (not scored).
    """

    n: int
    means: dict[str, float] = field(default_factory=dict)
    n_excluded: int = 0


@dataclass(frozen=True)
class WorstGroup:
    """The group with the highest mean of one metric among groups of at least ``MIN_GROUP_SIZE`` agents."""

    group: str
    value: float
    n: int


def overall_stats(values: Float64Array, n_excluded: int = 0) -> GroupStats:
    """Micro means over all scored agents.

    Args:
        values: (M, 4) metric values of the scored agents, columns as ``METRIC_NAMES``.
        n_excluded: agents not scored for lack of a valid future step.
    """
    n = len(values)
    if n == 0:
        return GroupStats(0, {m: math.nan for m in METRIC_NAMES}, n_excluded)
    sums = values.sum(axis=0)
    return GroupStats(n, {m: float(sums[i] / n) for i, m in enumerate(METRIC_NAMES)}, n_excluded)


def group_stats(
    values: Float64Array, labels: StrArray, excluded_labels: StrArray | None = None
) -> dict[str, GroupStats]:
    """Per-group means, groups in sorted label order.

    Args:
        values: (M, 4) metric values of the scored agents.
        labels: (M,) group label of each scored agent.
        excluded_labels: (E,) group labels of the agents excluded for lack of a valid future.

    Returns:
        label -> stats, for every label that has a scored or an excluded agent.
    """
    excluded_labels = np.zeros(0, dtype=str) if excluded_labels is None else np.asarray(excluded_labels)
    names, inverse = np.unique(
        np.concatenate([np.asarray(labels).astype(str), excluded_labels.astype(str)]), return_inverse=True
    )
    inverse = inverse.reshape(-1)
    return coded_group_stats(values, inverse[: len(labels)], names, inverse[len(labels) :])


def coded_group_stats(
    values: Float64Array, codes: IntArray, names: StrArray, excluded_codes: IntArray | None = None
) -> dict[str, GroupStats]:
    """Per-group means from integer group codes (``names[codes]`` are the labels), in ``names`` order.

    Args:
        values: (M, 4) metric values of the scored agents.
        codes: (M,) group code of each scored agent, into ``names`` (G,).
        names: (G,) group labels.
        excluded_codes: (E,) group codes of the agents excluded for lack of a valid future.

    Returns:
        label -> stats, for every group that has a scored or an excluded agent.
    """
    g = len(names)
    excluded_codes = np.zeros(0, dtype=np.int64) if excluded_codes is None else np.asarray(excluded_codes)
    counts = np.bincount(codes, minlength=g)
    excluded = np.bincount(excluded_codes, minlength=g)
    # bincount adds in array order (ground-truth order), so the sums never depend on the submission.
    sums = np.stack(
        [np.bincount(codes, weights=values[:, i], minlength=g) for i in range(len(METRIC_NAMES))], axis=1
    ).reshape(g, len(METRIC_NAMES))
    out: dict[str, GroupStats] = {}
    for k in np.flatnonzero((counts > 0) | (excluded > 0)).tolist():
        n = int(counts[k])
        means = {m: (float(sums[k, i] / n) if n else math.nan) for i, m in enumerate(METRIC_NAMES)}
        out[str(names[k])] = GroupStats(n, means, int(excluded[k]))
    return out


def balanced_means(per_class: Mapping[str, GroupStats]) -> dict[str, float]:
    """Difficulty-balanced value: mean over the non-empty classes (easy, medium, hard) of the class means.

    Returns:
        metric name -> balanced mean; NaN when every class is empty.
    """
    classes = [per_class[c] for c in DIFFICULTY_CLASSES if c in per_class and per_class[c].n > 0]
    if not classes:
        return {m: math.nan for m in METRIC_NAMES}
    return {m: math.fsum(c.means[m] for c in classes) / len(classes) for m in METRIC_NAMES}


def worst_groups(
    groups: Mapping[str, GroupStats], min_size: int = MIN_GROUP_SIZE
) -> dict[str, WorstGroup | None]:
    """Per metric, the eligible group (``n >= min_size``) with the highest mean; ties: the first in order.

    Returns:
        metric name -> the worst group, or None when no group is eligible.
    """
    eligible = [(name, stats) for name, stats in groups.items() if stats.n >= min_size]
    out: dict[str, WorstGroup | None] = {}
    for metric in METRIC_NAMES:
        best: WorstGroup | None = None
        for name, stats in eligible:
            value = stats.means[metric]
            if best is None or value > best.value:
                best = WorstGroup(name, value, stats.n)
        out[metric] = best
    return out
