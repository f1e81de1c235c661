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
    assert schedule(np.array([5, 6, 7]), np.array([1]), "ego") == [
        ("ego", 5),
        ("social", 1),
        ("ego", 6),
        ("ego", 7),
    ]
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
    # Target 30% = 2.7 agents. The default rule puts back the easier half of the partners
    # (ceil(n / 2) of them) and holds out the harder half.
    # 1. ego A: partners easiest first z, y, x -> put back z and y, hold (A, x).
    # 2. social x: seen partners easiest first C, B -> put back C, hold (B, x).
    # 3. ego B: seen partners z, y -> put back z, hold (B, y). 3 agents >= 2.7: stop.
    h = greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.3)
    assert [(s.axis, s.context) for s in h.steps] == [("ego", "A"), ("social", "x"), ("ego", "B")]
    assert [s.pairs_held for s in h.steps] == [(("A", "x"),), (("B", "x"),), (("B", "y"),)]
    assert [s.pairs_put_back for s in h.steps] == [(("A", "y"), ("A", "z")), (("C", "x"),), (("B", "z"),)]
    assert h.unseen_pairs == (("A", "x"), ("B", "x"), ("B", "y"))
    assert h.unseen.tolist() == [True, False, False, True, True, False, False, False, False]
    assert [s.held_agents for s in h.steps] == [1, 2, 3]


def test_closed_world_known_answer_with_the_v1_alternate_rule() -> None:
    # 1. ego A: partners easiest first z, y, x -> put back z and x, hold (A, y).
    # 2. social x: partners easiest first C, B, A -> put back C and A, hold (B, x).
    # 3. ego B: seen partners z, y -> put back z, hold (B, y). 3 agents >= 2.7: stop.
    h = greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.3, closed_world_rule="alternate")
    assert [(s.axis, s.context) for s in h.steps] == [("ego", "A"), ("social", "x"), ("ego", "B")]
    assert [s.pairs_held for s in h.steps] == [(("A", "y"),), (("B", "x"),), (("B", "y"),)]
    assert [s.pairs_put_back for s in h.steps] == [
        (("A", "x"), ("A", "z")),
        (("A", "x"), ("C", "x")),
        (("B", "z"),),
    ]
    assert h.unseen_pairs == (("A", "y"), ("B", "x"), ("B", "y"))
    assert h.unseen.tolist() == [False, True, False, True, True, False, False, False, False]
    assert [s.held_agents for s in h.steps] == [1, 2, 3]


def test_harder_half_guard_keeps_last_seen_pairs_and_warns_when_exhausted() -> None:
    # Target 50%: after (A, x), (B, x), (B, y), step 4 (social y) holds (A, y). Step 5 (ego C)
    # would hold (C, x), x's last seen pair; step 6 (social z) would hold (A, z), A's last one.
    with pytest.warns(RuntimeWarning, match="ran out of contexts"):
        h = greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.5)
    assert len(h.steps) == 6 and not h.target_reached
    assert h.steps[4].pairs_held == () and ("C", "x") in h.steps[4].pairs_put_back
    assert h.steps[5].pairs_held == () and ("A", "z") in h.steps[5].pairs_put_back
    assert h.unseen_pairs == (("A", "x"), ("A", "y"), ("B", "x"), ("B", "y"))


def test_an_unknown_closed_world_rule_is_refused() -> None:
    with pytest.raises(ConfigError, match="closed_world_rule"):
        greedy_holdout(C_E, C_S, KALMAN, "closed_world", 0.3, closed_world_rule="random")


def test_harder_half_is_insensitive_to_a_new_tiny_partner() -> None:
    # Ego A (hard) pairs with social u..z; ego B (easy) with t..z, so every social context keeps a
    # seen pair. One extra agent adds the easy partner t to A, the first held-out context. Under the
    # alternate rule that flips the parity of all of A's harder partners (6 pairs change); under the
    # harder half, the same three hardest partners stay held out.
    c_e = np.array(list("AAAAAA") + list("BBBBBBB") + ["A"])
    c_s = np.array(list("uvwxyz") + list("tuvwxyz") + ["t"])
    kalman = np.array([50, 60, 70, 80, 90, 100, 0, 1, 2, 3, 4, 5, 6, 0], dtype=np.float64)
    changed = {}
    for rule in ("harder_half", "alternate"):
        before = greedy_holdout(c_e[:13], c_s[:13], kalman[:13], "closed_world", 0.2, closed_world_rule=rule)
        after = greedy_holdout(c_e, c_s, kalman, "closed_world", 0.2, closed_world_rule=rule)
        assert len(before.steps) == len(after.steps) == 1
        changed[rule] = len(set(before.unseen_pairs) ^ set(after.unseen_pairs))
    assert changed == {"harder_half": 0, "alternate": 6}


def test_the_last_step_lands_closest_to_the_target() -> None:
    # Ten agents, open world, target 20% = 2 agents. Ego A is hardest but holds 6 agents: the first
    # step already overshoots to 60%. Under `closest` the last step is chosen among A and every later
    # scheduled step (or none): ego B (2 agents, 20%) lands on the target; v1's rule takes A.
    c_e = np.array(list("AAAAAABBCC"))
    c_s = np.array(list("xyxyxyzzww"))
    kalman = np.array([50, 50, 50, 50, 50, 50, 40, 40, 1, 1], dtype=np.float64)
    closest = greedy_holdout(c_e, c_s, kalman, "open_world", 0.2)
    assert [(s.axis, s.context) for s in closest.steps] == [("ego", "B")]
    assert closest.held_fraction == pytest.approx(0.2) and closest.target_reached
    # Candidates: the 7 scheduled steps (3 ego, 4 social contexts) and stopping without one.
    assert closest.final_choice == {"rule": "closest", "candidates": 8, "scheduled": "A", "chosen": "B"}
    first = greedy_holdout(c_e, c_s, kalman, "open_world", 0.2, final_step="first_reaching")
    assert [(s.axis, s.context) for s in first.steps] == [("ego", "A")]
    assert first.held_fraction == pytest.approx(0.6) and first.final_choice is None
    with pytest.raises(ConfigError, match="final_step"):
        greedy_holdout(c_e, c_s, kalman, "open_world", 0.2, final_step="last")
