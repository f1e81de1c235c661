"""Group means, the difficulty-balanced headline and the worst group, against direct computation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from longcomp_bench.evaluation.constants import METRIC_NAMES
from longcomp_bench.evaluation.stratify import (
    DIFFICULTY_CLASSES,
    NO_CLASS,
    GroupStats,
    balanced_means,
    group_stats,
    overall_stats,
    worst_groups,
)


def test_classes_follow_the_features_stage():
    assert DIFFICULTY_CLASSES == ("easy", "medium", "hard") and NO_CLASS == "none"


def test_group_means_and_counts():
    rng = np.random.default_rng(0)
    values = rng.random((50, 4))
    labels = np.array(["b", "a", "c"])[rng.integers(0, 3, 50)]
    stats = group_stats(values, labels, excluded_labels=np.array(["a", "z"]))
    assert list(stats) == ["a", "b", "c", "z"]
    for name in "abc":
        rows = labels == name
        assert stats[name].n == rows.sum()
        for i, m in enumerate(METRIC_NAMES):
            assert stats[name].means[m] == pytest.approx(values[rows, i].mean(), rel=1e-13)
    assert stats["a"].n_excluded == 1
    assert stats["z"].n == 0 and stats["z"].n_excluded == 1 and math.isnan(stats["z"].means["min_ade"])


def test_overall_is_the_micro_mean():
    values = np.arange(12, dtype=float).reshape(3, 4)
    stats = overall_stats(values, n_excluded=2)
    assert stats.n == 3 and stats.n_excluded == 2
    assert [stats.means[m] for m in METRIC_NAMES] == [4.0, 5.0, 6.0, 7.0]
    assert math.isnan(overall_stats(np.zeros((0, 4))).means["min_fde"])


def _stats(n: int, value: float) -> GroupStats:
    return GroupStats(n, {m: value for m in METRIC_NAMES})


def test_balanced_mean_is_over_non_empty_classes_only():
    per_class = {
        "easy": _stats(100, 1.0),
        "medium": _stats(0, math.nan),
        "hard": _stats(3, 5.0),
        "none": _stats(50, 100.0),
    }
    assert balanced_means(per_class)["min_ade"] == 3.0  # (1 + 5) / 2: medium is empty, none never counts
    assert math.isnan(balanced_means({"none": _stats(5, 1.0)})["min_fde"])


def test_worst_group_needs_the_minimum_size():
    groups = {"A|B": _stats(9, 50.0), "A|C": _stats(10, 4.0), "B|C": _stats(40, 3.0)}
    worst = worst_groups(groups, min_size=10)
    assert worst["min_ade"].group == "A|C" and worst["min_ade"].value == 4.0 and worst["min_ade"].n == 10
    assert worst_groups(groups, min_size=100)["min_fde"] is None
