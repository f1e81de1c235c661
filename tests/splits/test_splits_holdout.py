from __future__ import annotations

import numpy as np
import pytest

from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.holdout import (
    context_difficulty,
    easiest_first,
    greedy_holdout,
    hardest_first,
    schedule,
)

# Hand-made 3 x 3 example, one agent per pair. Ego difficulty: A 10, B 5, C 1.
# Social difficulty: x (12+7+2)/3 = 7, y (10+5+1)/3 = 5.33, z (8+3+0)/3 = 3.67.
C_E = np.array(list("AAABBBCCC"))
C_S = np.array(list("xyzxyzxyz"))
KALMAN = np.array([12, 10, 8, 7, 5, 3, 2, 1, 0], dtype=np.float64)


def test_context_difficulty_ignores_undefined_agents() -> None:
    codes = np.array([0, 0, 1, 1, 2])
    kalman = np.array([2.0, -1.0, 3.0, 5.0, -1.0])
    out = context_difficulty(codes, 3, kalman)
    np.testing.assert_allclose(out[:2], [2.0, 4.0])
    assert np.isnan(out[2])


def test_orders_break_ties_by_label_and_put_undefined_at_the_easy_end() -> None:
    diff = np.array([3.0, np.nan, 5.0, 3.0])
    assert hardest_first(diff).tolist() == [2, 0, 3, 1]
    assert easiest_first(np.array([0, 1, 2, 3]), diff).tolist() == [1, 0, 3, 2]
    assert schedule(np.array([5, 6, 7]), np.array([1]), "ego") == [("ego", 5), ("social", 1), ("ego", 6), ("ego", 7)]
    assert schedule(np.array([5]), np.array([1, 2]), "social") == [("social", 1), ("ego", 5), ("social", 2)]


def test_open_world_known_answer() -> None:
    # Target 50% of 9 agents = 4.5: ego A (3 agents) is not enough, social x adds (B,x), (C,x).
    h = greedy_holdout(C_E, C_S, KALMAN, "open_world", 0.5)
    assert [(s.axis, s.context) for s in h.steps] == [("ego", "A"), ("social", "x")]
    assert h.unseen_pairs == (("A", "x"), ("A", "y"), ("A", "z"), ("B", "x"), ("C", "x"))
    assert h.unseen.tolist() == [True, True, True, True, False, False, True, False, False]
    assert h.target_reached and h.held_fraction == pytest.approx(5 / 9)
    assert h.steps[1].pairs_held == (("B", "x"), ("C", "x"))
    assert h.ego_difficulty == {"A": 10.0, "B": 5.0, "C": 1.0}


def test_closed_world_known_answer() -> None:
    # Target 30% = 2.7 agents.
    # 1. ego A: partners easiest first z, y, x -> put back z and x, hold (A, y).
    # 2. social x: partners easiest first C, B, A -> put back C and A, hold (B, x).
    # 3. ego B: seen partners z, y -> put back z, hold (B, y). 3 agents >= 2.7: stop.
    h = greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.3)
    assert [(s.axis, s.context) for s in h.steps] == [("ego", "A"), ("social", "x"), ("ego", "B")]
    assert [s.pairs_held for s in h.steps] == [(("A", "y"),), (("B", "x"),), (("B", "y"),)]
    assert [s.pairs_put_back for s in h.steps] == [
        (("A", "x"), ("A", "z")), (("A", "x"), ("C", "x")), (("B", "z"),)
    ]
    assert h.unseen_pairs == (("A", "y"), ("B", "x"), ("B", "y"))
    assert h.unseen.tolist() == [False, True, False, True, True, False, False, False, False]
    assert [s.held_agents for s in h.steps] == [1, 2, 3]


def test_closed_world_guard_keeps_last_seen_pair_and_warns_when_exhausted() -> None:
    # With a 50% target the schedule runs out. Step 5 (ego C) would hold (C, y) at odd position 1,
    # but (C, y) is y's last seen pair, so the guard puts it back; step 6 likewise keeps (B, z).
    with pytest.warns(RuntimeWarning, match="ran out of contexts"):
        h = greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.5)
    assert not h.target_reached
    assert len(h.steps) == 6
    assert h.steps[4].context == "C" and h.steps[4].pairs_held == ()
    assert ("C", "y") in h.steps[4].pairs_put_back
    assert h.steps[5].context == "z" and h.steps[5].pairs_held == ()
    assert h.unseen_pairs == (("A", "y"), ("B", "x"), ("B", "y"))
    # Closed-world promise on the seen set: every context of an unseen pair is still seen.
    seen_e, seen_s = set(C_E[~h.unseen]), set(C_S[~h.unseen])
    assert all(e in seen_e and s in seen_s for e, s in h.unseen_pairs)


def test_tie_breaking_by_label_is_deterministic() -> None:
    # Two ego contexts with equal difficulty: "P" sorts before "Q" and is held out first.
    c_e = np.array(["Q", "Q", "P", "P", "R", "R"])
    c_s = np.array(["s", "t", "s", "t", "s", "t"])
    kalman = np.array([4.0, 4.0, 4.0, 4.0, 1.0, 1.0])
    h = greedy_holdout(c_e, c_s, kalman, "open_world", 0.3)
    assert h.steps[0].context == "P"
    assert h.unseen_pairs == (("P", "s"), ("P", "t"))
    perm = np.array([5, 3, 1, 0, 4, 2])
    h2 = greedy_holdout(c_e[perm], c_s[perm], kalman[perm], "open_world", 0.3)
    assert h2.unseen_pairs == h.unseen_pairs
    np.testing.assert_array_equal(h2.unseen, h.unseen[perm])


def test_context_without_defined_difficulty_is_held_out_last() -> None:
    c_e = np.array(["A", "A", "B", "B"])
    c_s = np.array(["x", "y", "x", "y"])
    kalman = np.array([-1.0, -1.0, 0.5, 0.5])
    h = greedy_holdout(c_e, c_s, kalman, "open_world", 0.4)
    assert h.steps[0].context == "B"
    assert h.ego_difficulty["A"] is None


def test_argument_errors() -> None:
    with pytest.raises(ConfigError, match="unknown setting"):
        greedy_holdout(C_E, C_S, KALMAN, "half_world", 0.2)
    with pytest.raises(ConfigError, match="target_fraction"):
        greedy_holdout(C_E, C_S, KALMAN, "open_world", 1.0)
    with pytest.raises(ConfigError, match="empty"):
        greedy_holdout(C_E[:0], C_S[:0], KALMAN[:0], "open_world", 0.2)
