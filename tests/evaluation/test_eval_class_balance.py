"""The headline's classes: a class one side lacks is left out of both sides' headline, and said so."""

from __future__ import annotations

import json
import math
import warnings

import pytest
from eval_testdata import class_benchmark

from longcomp_bench.errors import ConfigError, HeadlineClassWarning
from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.constants import GAP_METRICS
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.stratify import choose_headline_classes, class_counts

# Seen has no hard agent; Unseen has four (far too few to balance on): the v1 situation, shrunk.
COUNTS = {
    "test_seen": {"easy": 60, "medium": 55, "hard": 0, "none": 12},
    "test_unseen": {"easy": 70, "medium": 52, "hard": 4, "none": 9},
}
# Every agent's minADE / minFDE / Brier-minFDE is its class's error (metres).
ERRORS = {
    "test_seen": {"easy": 1.0, "medium": 3.0, "hard": 0.0, "none": 100.0},
    "test_unseen": {"easy": 2.0, "medium": 4.0, "hard": 40.0, "none": 100.0},
}
CONFIG = EvalConfig(n_bootstrap=100)


@pytest.fixture(scope="module")
def bench():
    return class_benchmark(COUNTS, ERRORS)


def _evaluate(bench, config=CONFIG, **kwargs):
    gt, subs = bench
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(kwargs.pop("predictions", subs), gt=gt, config=config, **kwargs)
    return result, [w for w in caught if issubclass(w.category, HeadlineClassWarning)]


def test_a_class_one_side_lacks_is_left_out_of_both_and_said_so(bench):
    result, caught = _evaluate(bench)
    seen, unseen = result.splits["test_seen"], result.splits["test_unseen"]
    # Both sides average easy and medium only: (1 + 3) / 2 and (2 + 4) / 2, never the 4 hard agents.
    for m in GAP_METRICS:
        assert seen.headline[m] == pytest.approx(2.0, abs=1e-5)
        assert unseen.headline[m] == pytest.approx(3.0, abs=1e-5)
    assert seen.headline_classes == unseen.headline_classes == ("easy", "medium")
    assert result.comparison.gap == pytest.approx(0.5, abs=1e-5)
    # The hard agents are still reported, with their count and their value.
    assert unseen.by_difficulty["hard"].n == 4 and unseen.by_difficulty["hard"].means[
        "min_fde"
    ] == pytest.approx(40)
    # The bootstrap averages the same classes: every class is constant, so every replicate is the headline.
    for split, value in ((seen, 2.0), (unseen, 3.0)):
        assert split.ci["min_fde"] == pytest.approx((value, value), abs=1e-5)
    assert result.comparison.gap_ci == pytest.approx((0.5, 0.5), abs=1e-5)
    # Said on stderr (a warning) ...
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "easy, medium" in message and "hard" in message and "0 in test_seen, 4 in test_unseen" in message
    # ... in the result JSON ...
    data = json.loads(result.to_json())
    balance = data["class_balance"]
    assert balance["rule"] == "common" and balance["min_class_agents"] == 50
    assert balance["common"] == ["easy", "medium"] and list(balance["excluded"]) == ["hard"]
    assert balance["counts"] == {s: {c: COUNTS[s][c] for c in ("easy", "medium", "hard")} for s in COUNTS}
    assert data["splits"]["test_unseen"]["headline_classes"] == ["easy", "medium"]
    assert data["config"]["min_class_agents"] == 50 and data["config"]["balanced_classes"] == "common"
    # ... and in the table, with the per-class counts and the share of agents of no class.
    table = result.table()
    assert "difficulty hard (left out)" in table and "difficulty easy (in headline)" in table
    assert "left out: hard" in table
    assert f"test_seen 12 of 127 ({100 * 12 / 127:.1f}%)" in table
    assert "difficulty none (no 6 s value, 6.7%)" in table  # 9 of 135 in test_unseen
    again = EvalResult.from_json(result.to_json())
    assert again.to_dict() == result.to_dict() and again.table() == table


def test_the_papers_variant_averages_each_sides_own_classes(bench):
    result, caught = _evaluate(bench, EvalConfig(n_bootstrap=100, balanced_classes="paper"))
    seen, unseen = result.splits["test_seen"], result.splits["test_unseen"]
    assert seen.headline_classes == ("easy", "medium") and unseen.headline_classes == (
        "easy",
        "medium",
        "hard",
    )
    assert seen.headline["min_ade"] == pytest.approx(2.0) and unseen.headline["min_ade"] == pytest.approx(
        46 / 3, abs=1e-5
    )
    assert unseen.ci["min_ade"] == pytest.approx((46 / 3, 46 / 3), abs=1e-5)
    # Four hard agents carry a third of the Unseen value: the gap is 13 times the common rule's.
    assert result.comparison.gap == pytest.approx(46 / 3 / 2 - 1)
    assert len(caught) == 1 and "not compared like with like" in str(caught[0].message)
    assert result.class_balance.common is None


def test_no_qualifying_class_gives_no_number(bench):
    result, caught = _evaluate(bench, EvalConfig(n_bootstrap=20, min_class_agents=100))
    for split in result.splits.values():
        assert split.headline_classes == ()
        assert all(math.isnan(v) for v in split.headline.values())
        assert all(math.isnan(lo) and math.isnan(hi) for lo, hi in split.ci.values())
    assert math.isnan(result.comparison.gap) and result.comparison.gap_ci is None
    data = json.loads(result.to_json())
    assert (
        data["class_balance"]["defined"] is False
        and data["splits"]["test_seen"]["headline"]["min_ade"] is None
    )
    assert len(caught) == 1 and str(caught[0].message).startswith("No difficulty class qualifies")
    assert "balanced (headline: no class)" in result.table() and "headline is undefined" in result.table()


def test_one_split_alone_and_against_a_reference(bench):
    gt, subs = bench
    # Scored alone, a split is compared with itself: its classes of at least 50 agents.
    alone, caught = _evaluate(bench, predictions=subs[1], split="test_unseen")
    assert alone.splits["test_unseen"].headline_classes == ("easy", "medium") and len(caught) == 1
    only_seen, _ = _evaluate(
        bench, EvalConfig(n_bootstrap=0, min_class_agents=55), predictions=subs[0], split="test_seen"
    )
    assert only_seen.splits["test_seen"].headline_classes == ("easy", "medium")
    # Against a reference, the reference's Seen split is compared too, over the same classes.
    reference, _ = _evaluate(bench)
    against, _ = _evaluate(bench, predictions=subs[1], split="test_unseen", reference=reference)
    assert "reference test_seen" in against.class_balance.counts
    assert against.comparison.gap == pytest.approx(reference.comparison.gap)
    # The reference's stored headline is not trusted: it is rebalanced from its per-class values.
    paper_ref, _ = _evaluate(bench, EvalConfig(n_bootstrap=0, balanced_classes="paper"))
    against_paper, _ = _evaluate(bench, predictions=subs[1], split="test_unseen", reference=paper_ref)
    assert against_paper.comparison.reference_seen["min_ade"] == pytest.approx(2.0)


def test_rebalancing_results_side_by_side(bench):
    paper, _ = _evaluate(bench, EvalConfig(n_bootstrap=50, balanced_classes="paper"))
    counts = {s: class_counts(r.by_difficulty) for s, r in paper.splits.items()}
    balance = choose_headline_classes(counts)
    common = paper.rebalanced(balance)
    unseen = common.splits["test_unseen"]
    assert unseen.headline["min_fde"] == pytest.approx(3.0) and unseen.ci is None  # changed: no interval
    assert common.splits["test_seen"].ci == paper.splits["test_seen"].ci  # unchanged: kept
    assert common.comparison.gap == pytest.approx(0.5) and common.comparison.gap_ci is None
    assert common.class_balance == balance
    fresh, _ = _evaluate(bench, EvalConfig(n_bootstrap=50))
    assert fresh.rebalanced(balance).to_dict() == fresh.to_dict()  # already over these classes
    with pytest.raises(ConfigError, match="not split"):
        paper.rebalanced(choose_headline_classes({"x": counts["test_seen"]}))


def test_config_is_checked():
    with pytest.raises(ConfigError, match="min_class_agents"):
        EvalConfig(min_class_agents=0)
    with pytest.raises(ConfigError, match="balanced_classes"):
        EvalConfig(balanced_classes="all")
