"""Group means, the difficulty-balanced headline and the worst group, against direct computation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import METRIC_NAMES
from longcomp_bench.evaluation.stratify import (
    DIFFICULTY_CLASSES,
    MIN_CLASS_AGENTS,
    NO_CLASS,
    ClassBalance,
    GroupStats,
    balanced_means,
    choose_headline_classes,
    class_counts,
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


def test_balanced_mean_over_given_classes():
    per_class = {"easy": _stats(100, 1.0), "medium": _stats(60, 3.0), "hard": _stats(2, 50.0)}
    assert balanced_means(per_class, ("easy", "medium"))["min_fde"] == 2.0
    assert balanced_means(per_class, ("easy", "medium", "hard"))["min_fde"] == 18.0
    # A class asked for but empty or absent, or no class at all: undefined, never a mean over fewer.
    assert math.isnan(
        balanced_means({"easy": _stats(10, 1.0), "medium": _stats(0, math.nan)}, ("easy", "medium"))[
            "min_ade"
        ]
    )
    assert math.isnan(balanced_means(per_class, ("easy", "hard", "medium")[:0])["min_ade"])
    assert math.isnan(balanced_means({"easy": _stats(10, 1.0)}, ("easy", "hard"))["min_ade"])
    assert class_counts(per_class) == {"easy": 100, "medium": 60, "hard": 2}
    assert class_counts({"none": _stats(5, 1.0)}) == {"easy": 0, "medium": 0, "hard": 0}


# The v1 closed-world test splits (docs/evaluation.md).
V1_CLOSED = {
    "test_seen": {"easy": 868, "medium": 71, "hard": 0},
    "test_unseen": {"easy": 1361, "medium": 150, "hard": 2},
}


def test_common_rule_keeps_the_classes_every_split_holds_enough_of():
    assert MIN_CLASS_AGENTS == 50
    balance = choose_headline_classes(V1_CLOSED)
    assert balance.rule == "common" and balance.min_class_agents == 50
    assert balance.classes == {"test_seen": ("easy", "medium"), "test_unseen": ("easy", "medium")}
    assert balance.common == ("easy", "medium") and balance.defined
    assert list(balance.excluded) == ["hard"]
    assert "0 in test_seen, 2 in test_unseen" in balance.excluded["hard"]
    assert "hard" in balance.warning() and "easy, medium" in balance.warning()
    # A higher threshold drops medium (71 in test_seen) too; every class qualifying: no warning.
    assert choose_headline_classes(V1_CLOSED, min_class_agents=72).common == ("easy",)
    full = {s: {"easy": 500, "medium": 200, "hard": 100} for s in ("test_seen", "test_unseen")}
    assert choose_headline_classes(full).common == DIFFICULTY_CLASSES
    assert choose_headline_classes(full).warning() is None
    # A single split is compared with itself alone.
    alone = choose_headline_classes({"test_unseen": V1_CLOSED["test_unseen"]})
    assert alone.common == ("easy", "medium") and "hard" in alone.excluded


def test_no_qualifying_class_is_said_not_averaged():
    balance = choose_headline_classes(V1_CLOSED, min_class_agents=5000)
    assert not balance.defined and balance.common == ()
    assert set(balance.excluded) == set(DIFFICULTY_CLASSES)
    assert balance.warning().startswith("No difficulty class qualifies")
    assert "undefined" in balance.describe()


def test_paper_rule_averages_each_splits_non_empty_classes():
    balance = choose_headline_classes(V1_CLOSED, rule="paper")
    assert balance.classes == {"test_seen": ("easy", "medium"), "test_unseen": ("easy", "medium", "hard")}
    assert balance.common is None and balance.defined
    assert list(balance.excluded) == ["hard"]
    assert "not compared like with like" in balance.warning()
    # Classes present on both sides, or on neither: nothing to warn about.
    same = {
        "test_seen": {"easy": 3, "medium": 1, "hard": 0},
        "test_unseen": {"easy": 5, "medium": 2, "hard": 0},
    }
    assert choose_headline_classes(same, rule="paper").warning() is None


def test_class_balance_round_trip_and_bad_options():
    balance = choose_headline_classes(V1_CLOSED)
    data = balance.to_dict()
    assert data["common"] == ["easy", "medium"] and data["defined"] is True
    assert ClassBalance.from_dict(data) == balance
    with pytest.raises(ConfigError, match="balanced_classes"):
        choose_headline_classes(V1_CLOSED, rule="mean")
    with pytest.raises(ConfigError, match="min_class_agents"):
        choose_headline_classes(V1_CLOSED, min_class_agents=0)
