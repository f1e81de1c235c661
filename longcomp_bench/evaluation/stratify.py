"""Aggregation of per-agent metric values: overall, per group, difficulty-balanced and worst group.

Sums run over agents in the ground truth's row order (never in submission order), so aggregates do
not depend on how a submission was ordered, batched or sharded.

The difficulty-balanced (headline) value of a split is the mean of its class means over a set of
difficulty classes chosen by ``choose_headline_classes`` for all the splits compared at once
(``docs/evaluation.md``, "Which classes the headline averages").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

# The classes the metrics are stratified by, and the label of agents without a 6 s value.
from longcomp_bench.core.constants import DIFFICULTY_CLASSES as DIFFICULTY_CLASSES
from longcomp_bench.core.constants import NO_DIFFICULTY_CLASS
from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import METRIC_NAMES
from longcomp_bench.typing import Float64Array, IntArray, StrArray

NO_CLASS: Final = NO_DIFFICULTY_CLASS
MIN_GROUP_SIZE: Final = 10  # agents a composition needs to be eligible as the worst group
# Scored agents a difficulty class needs in every split compared to enter the balanced headline.
MIN_CLASS_AGENTS: Final = 50
# How the headline's classes are chosen: "common", the classes holding at least MIN_CLASS_AGENTS
# scored agents in every split compared (the default); "paper", each split's own non-empty classes.
BALANCE_RULES: Final = ("common", "paper")
DEFAULT_BALANCE_RULE: Final = BALANCE_RULES[0]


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


def non_empty_classes(per_class: Mapping[str, GroupStats]) -> tuple[str, ...]:
    """The difficulty classes with at least one scored agent, in ``DIFFICULTY_CLASSES`` order."""
    return tuple(c for c in DIFFICULTY_CLASSES if c in per_class and per_class[c].n > 0)


def class_counts(per_class: Mapping[str, GroupStats]) -> dict[str, int]:
    """Scored agents of every difficulty class (0 for a class absent from ``per_class``)."""
    return {c: per_class[c].n if c in per_class else 0 for c in DIFFICULTY_CLASSES}


def balanced_means(
    per_class: Mapping[str, GroupStats], classes: Sequence[str] | None = None
) -> dict[str, float]:
    """Difficulty-balanced value: the mean of the class means over ``classes``.

    Args:
        per_class: class -> stats (``by_difficulty``).
        classes: the classes to average (``ClassBalance.classes[split]``); None: the non-empty
            ones among easy, medium and hard (the paper's rule for one split).

    Returns:
        metric name -> balanced mean; NaN when ``classes`` is empty or one of them has no scored agent.
    """
    chosen = non_empty_classes(per_class) if classes is None else tuple(classes)
    if not chosen or any(c not in per_class or per_class[c].n == 0 for c in chosen):
        return {m: math.nan for m in METRIC_NAMES}
    return {m: math.fsum(per_class[c].means[m] for c in chosen) / len(chosen) for m in METRIC_NAMES}


@dataclass(frozen=True)
class ClassBalance:
    """Which difficulty classes the balanced (headline) value of each compared split averages, and why.

    Attributes:
        rule: ``common`` (the classes with at least ``min_class_agents`` scored agents in every
            split compared) or ``paper`` (each split's own non-empty classes).
        min_class_agents: the threshold of the ``common`` rule.
        counts: split label -> difficulty class -> scored agents, for every split compared.
        classes: split label -> the classes its headline averages, in ``DIFFICULTY_CLASSES`` order.
        excluded: difficulty class -> why it is left out of the headline (of some split, under
            the paper's rule).
    """

    rule: str
    min_class_agents: int
    counts: dict[str, dict[str, int]]
    classes: dict[str, tuple[str, ...]]
    excluded: dict[str, str] = field(default_factory=dict)

    @property
    def splits(self) -> tuple[str, ...]:
        """The labels of the splits compared."""
        return tuple(self.counts)

    @property
    def common(self) -> tuple[str, ...] | None:
        """The classes every split's headline averages, or None when they differ (the paper's rule)."""
        sets = set(self.classes.values())
        return sets.pop() if len(sets) == 1 else None

    @property
    def defined(self) -> bool:
        """Whether every compared split's headline averages at least one class."""
        return bool(self.classes) and all(self.classes.values())

    def describe(self) -> str:
        """One sentence: which classes the headline averages, which are left out and why."""
        what = (
            f"at least {self.min_class_agents} scored agents in every split compared"
            if self.rule == "common"
            else "each split's own non-empty classes (the paper's rule)"
        )
        common = self.common
        if not self.defined:
            counts = "; ".join(
                f"{split}: {', '.join(f'{c} {n}' for c, n in per.items())}"
                for split, per in self.counts.items()
            )
            return (
                f"no difficulty class qualifies for the balanced headline ({what}; {counts}): "
                "the headline is undefined; the per-class values are still reported"
            )
        if common is not None:
            text = f"the balanced headline averages {', '.join(common)} ({what})"
        else:
            text = (
                "the balanced headline averages different classes per split ("
                + "; ".join(f"{split}: {', '.join(c)}" for split, c in self.classes.items())
                + f"; {what}): the splits are not compared like with like"
            )
        if self.excluded:
            text += "; left out: " + "; ".join(f"{c} ({why})" for c, why in self.excluded.items())
        return text

    def warning(self) -> str | None:
        """The message warned on stderr when a class is left out or no class qualifies; None otherwise."""
        if self.defined and not self.excluded:
            return None
        text = self.describe()
        return text[:1].upper() + text[1:]

    def to_dict(self) -> dict[str, Any]:
        """The balance as JSON-ready values."""
        return {
            "rule": self.rule,
            "min_class_agents": self.min_class_agents,
            "counts": {s: dict(c) for s, c in self.counts.items()},
            "classes": {s: list(c) for s, c in self.classes.items()},
            "common": None if self.common is None else list(self.common),
            "excluded": dict(self.excluded),
            "defined": self.defined,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ClassBalance:
        """Inverse of ``to_dict``."""
        return cls(
            rule=str(data["rule"]),
            min_class_agents=int(data["min_class_agents"]),
            counts={str(s): {str(c): int(n) for c, n in per.items()} for s, per in data["counts"].items()},
            classes={str(s): tuple(str(c) for c in per) for s, per in data["classes"].items()},
            excluded={str(c): str(why) for c, why in data.get("excluded", {}).items()},
        )


def smallest_counts(members: Sequence[Mapping[str, Mapping[str, int]]]) -> dict[str, dict[str, int]]:
    """Split -> class -> the smallest count over ``members`` (each split -> class -> scored agents).

    Results (or leaderboard entries) set side by side in one table are scored on the same agents,
    so their counts agree; the smallest keeps a class only if it qualifies in every one of them.
    """
    splits: list[str] = []
    for member in members:
        splits += [s for s in member if s not in splits]
    return {
        s: {c: min(int(m[s].get(c, 0)) for m in members if s in m) for c in DIFFICULTY_CLASSES}
        for s in splits
    }


def choose_headline_classes(
    counts: Mapping[str, Mapping[str, int]],
    rule: str = DEFAULT_BALANCE_RULE,
    min_class_agents: int = MIN_CLASS_AGENTS,
) -> ClassBalance:
    """The difficulty classes the balanced headline of each compared split averages.

    Under ``common`` (the default), every split averages the same classes: those holding at least
    ``min_class_agents`` scored agents in every split of ``counts``. Under ``paper``, each split
    averages its own non-empty classes, as the paper does. Decided once, on the full sample: the
    bootstrap replicates average over the same classes.

    Args:
        counts: split label -> difficulty class -> scored agents (``class_counts``), one item per
            split compared (a single split is compared with itself alone).
        rule: one of ``BALANCE_RULES``.
        min_class_agents: the ``common`` rule's threshold, at least 1.

    Returns:
        The choice, with the reason every class left out of a headline was left out.
    """
    if rule not in BALANCE_RULES:
        raise ConfigError(f"balanced_classes must be one of {BALANCE_RULES}, got {rule!r}")
    if min_class_agents < 1:
        raise ConfigError(f"min_class_agents must be >= 1, got {min_class_agents}")
    full = {str(s): {c: int(per.get(c, 0)) for c in DIFFICULTY_CLASSES} for s, per in counts.items()}
    excluded: dict[str, str] = {}

    def tally(c: str) -> str:
        return ", ".join(f"{per[c]} in {s}" for s, per in full.items())

    if rule == "common":
        chosen = tuple(
            c for c in DIFFICULTY_CLASSES if full and all(per[c] >= min_class_agents for per in full.values())
        )
        classes = {s: chosen for s in full}
        for c in DIFFICULTY_CLASSES:
            if c not in chosen:
                short = [s for s, per in full.items() if per[c] < min_class_agents]
                excluded[c] = (
                    f"scored agents: {tally(c)}; fewer than {min_class_agents} in {', '.join(short)}"
                )
    else:
        classes = {s: tuple(c for c in DIFFICULTY_CLASSES if per[c] > 0) for s, per in full.items()}
        for c in DIFFICULTY_CLASSES:
            empty = [s for s, per in full.items() if per[c] == 0]
            if empty and len(empty) < len(full):
                excluded[c] = f"scored agents: {tally(c)}; averaged only where present"
    return ClassBalance(rule, int(min_class_agents), full, classes, excluded)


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
