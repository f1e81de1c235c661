"""The greedy holdout of ego/social context combinations (``docs/splits.md``, "How a setting is built").

Definitions used throughout (where the sheet leaves room, the choice is ours and fixed here):

* A *pair* is a combination ``(c_e, c_s)`` held by at least one agent. Combinations of the
  Cartesian product that no agent holds play no role: they have no agents to hold out.
* The *difficulty* of a context is the mean ``kalman_mean`` of its agents with a defined
  difficulty (``kalman_mean >= 0``), computed once over all agents before the holdout starts. A
  context none of whose agents has a defined difficulty ranks as the easiest (``-inf``).
* *Order*: contexts of each axis are ranked hardest first; ties go to the label that sorts first
  (Python string order). The greedy schedule alternates the axes, starting with ego
  (``SplitConfig.first_axis``): ego #1, social #1, ego #2, social #2, ... When one axis runs out,
  the other continues alone. Every step of the schedule counts, also one that adds no agent.
* The loop stops as soon as the held-out agents reach ``target_fraction`` of all agents (checked
  after every step), or when the schedule is exhausted (then ``target_reached`` is False).

Open world: a step holds out every pair of its context, so every agent of that context.

Closed world: when a step holds out context ``x``, its *paired contexts* are the contexts ``y`` of
the other axis whose pair with ``x`` is still seen at that moment. They are sorted easiest first
(by their own difficulty; ties by label) and every second one is put back starting with the
easiest: positions 0, 2, 4, ... stay seen, positions 1, 3, 5, ... become unseen. So ``x`` always
keeps at least one seen pair. One guard keeps the closed-world promise that both contexts of every
unseen pair still occur among the seen agents: a partner ``y`` at an odd position whose pair with
``x`` is its last seen pair is put back as well.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.config import (
    AXES,
    CLOSED_WORLD_RULES,
    CLOSEST,
    EGO,
    FINAL_STEP_RULES,
    HARDER_HALF,
    OPEN_WORLD,
    SOCIAL,
    check_setting,
)
from longcomp_bench.typing import BoolArray, Float64Array, Int64Array, StrArray

UNDEFINED_DIFFICULTY: Final = -np.inf  # rank of a context without any defined Kalman difficulty


@dataclass(frozen=True)
class HoldoutStep:
    """One step of the greedy schedule.

    Attributes:
        axis: ``ego`` or ``social``.
        context: the context label held out.
        difficulty: its mean Kalman difficulty in metres (``None`` when undefined).
        pairs_held: pairs that became unseen in this step, sorted.
        pairs_put_back: closed world: the context's paired contexts kept seen, as pairs, sorted.
        held_agents: held-out agents after this step (cumulative).
    """

    axis: str
    context: str
    difficulty: float | None
    pairs_held: tuple[tuple[str, str], ...]
    pairs_put_back: tuple[tuple[str, str], ...]
    held_agents: int


@dataclass(frozen=True, eq=False)
class Holdout:
    """The result of the greedy holdout over ``N`` agents.

    Attributes:
        setting: ``closed_world`` or ``open_world``.
        unseen: (N,) True for the agents of ``test_unseen``.
        steps: the schedule as executed, in order.
        unseen_pairs: the unseen ``(c_e, c_s)`` pairs, sorted.
        target_fraction: the requested share of held-out agents.
        held_fraction: the share reached.
        target_reached: whether ``held_fraction >= target_fraction``.
        ego_difficulty / social_difficulty: mean Kalman difficulty per context in metres
            (``None`` when undefined), keyed by label in sorted order.
    """

    setting: str
    unseen: BoolArray
    steps: tuple[HoldoutStep, ...]
    unseen_pairs: tuple[tuple[str, str], ...]
    target_fraction: float
    held_fraction: float
    target_reached: bool
    ego_difficulty: dict[str, float | None]
    social_difficulty: dict[str, float | None]
    final_choice: dict[str, object] | None = None

    def summary(self) -> dict[str, object]:
        """JSON-ready description stored in the split card."""
        return {
            "setting": self.setting,
            "target_fraction": self.target_fraction,
            "held_fraction": self.held_fraction,
            "target_reached": self.target_reached,
            "held_out_ego": [s.context for s in self.steps if s.axis == EGO],
            "held_out_social": [s.context for s in self.steps if s.axis == SOCIAL],
            "steps": [
                {
                    "axis": s.axis,
                    "context": s.context,
                    "difficulty": s.difficulty,
                    "pairs_held": [list(p) for p in s.pairs_held],
                    "pairs_put_back": [list(p) for p in s.pairs_put_back],
                    "held_agents": s.held_agents,
                }
                for s in self.steps
            ],
            "unseen_pairs": [list(p) for p in self.unseen_pairs],
            "ego_difficulty": self.ego_difficulty,
            "social_difficulty": self.social_difficulty,
        } | ({} if self.final_choice is None else {"final_step": self.final_choice})


def context_difficulty(codes: Int64Array, n_contexts: int, kalman_mean: Float64Array) -> Float64Array:
    """Mean Kalman difficulty per context.

    Args:
        codes: (N,) context index of every agent, in ``[0, n_contexts)``.
        n_contexts: number of contexts.
        kalman_mean: (N,) per-agent Kalman difficulty in metres; negative or non-finite = undefined.

    Returns:
        (n_contexts,) mean difficulty in metres over the agents with a defined value; NaN for a
        context without any.
    """
    defined = np.isfinite(kalman_mean) & (kalman_mean >= 0)
    total = np.bincount(codes[defined], weights=kalman_mean[defined], minlength=n_contexts)
    count = np.bincount(codes[defined], minlength=n_contexts)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def hardest_first(difficulty: Float64Array) -> Int64Array:
    """Context indices by decreasing difficulty; undefined (NaN) last; ties by index (= label order)."""
    rank = np.where(np.isnan(difficulty), UNDEFINED_DIFFICULTY, difficulty)
    return np.lexsort((np.arange(len(rank)), -rank)).astype(np.int64)


def easiest_first(indices: Int64Array, difficulty: Float64Array) -> Int64Array:
    """``indices`` sorted by increasing difficulty; undefined (NaN) first; ties by index."""
    rank = np.where(np.isnan(difficulty), UNDEFINED_DIFFICULTY, difficulty)
    return indices[np.lexsort((indices, rank[indices]))]


def schedule(ego_order: Int64Array, social_order: Int64Array, first_axis: str = EGO) -> list[tuple[str, int]]:
    """The alternating greedy order ``[(axis, context index), ...]``; the longer axis finishes alone."""
    orders = {EGO: list(ego_order), SOCIAL: list(social_order)}
    second = SOCIAL if first_axis == EGO else EGO
    out: list[tuple[str, int]] = []
    for i in range(max(len(ego_order), len(social_order))):
        for axis in (first_axis, second):
            if i < len(orders[axis]):
                out.append((axis, int(orders[axis][i])))
    return out


def _as_pairs(axis: str, label: str, partners: StrArray) -> tuple[tuple[str, str], ...]:
    """``(c_e, c_s)`` pairs of context ``label`` on ``axis`` with each partner label, sorted."""
    pairs = ((label, str(m)) if axis == EGO else (str(m), label) for m in partners)
    return tuple(sorted(pairs))


def greedy_holdout(
    c_e: StrArray,
    c_s: StrArray,
    kalman_mean: Float64Array,
    setting: str,
    target_fraction: float,
    first_axis: str = EGO,
    closed_world_rule: str = HARDER_HALF,
    final_step: str = CLOSEST,
) -> Holdout:
    """Hold out context combinations greedily, hardest contexts first.

    Args:
        c_e: (N,) ego context labels.
        c_s: (N,) social context labels.
        kalman_mean: (N,) Kalman difficulty in metres; negative = undefined.
        setting: ``closed_world`` or ``open_world``.
        target_fraction: stop once this share of the N agents is held out, in (0, 1).
        first_axis: the axis of the first step.
        closed_world_rule: which half of a held-out context's partners is put back in the closed
            world: ``harder_half`` (the default) puts back the easier half and holds out the
            harder one; ``alternate`` (v1) puts back every second partner, easiest first. See the
            module docstring and ``docs/splits.md``.
        final_step: ``closest`` (the default): the step that would reach the target is chosen
            among it and every later step of the schedule, or stopping without it, whichever
            lands closest to the target; ``first_reaching`` (v1): stop after the first step that
            reaches it, however far it overshoots. Either way whole pairs move, never part of one.

    Returns:
        The held-out agents, pairs and the executed schedule (see the module docstring for the
        exact rules). Warns when the schedule runs out before the target is reached.
    """
    check_setting(setting)
    if first_axis not in AXES:
        raise ConfigError(f"first_axis must be one of {AXES}, got {first_axis!r}")
    if final_step not in FINAL_STEP_RULES:
        raise ConfigError(f"final_step must be one of {FINAL_STEP_RULES}, got {final_step!r}")
    if closed_world_rule not in CLOSED_WORLD_RULES:
        raise ConfigError(f"closed_world_rule must be one of {CLOSED_WORLD_RULES}, got {closed_world_rule!r}")
    if not 0.0 < target_fraction < 1.0:
        raise ConfigError(f"target_fraction must lie in (0, 1), got {target_fraction}")
    c_e = np.asarray(c_e).astype(str)
    c_s = np.asarray(c_s).astype(str)
    kalman_mean = np.asarray(kalman_mean, dtype=np.float64)
    n = len(c_e)
    if n == 0:
        raise ConfigError("cannot hold out contexts of an empty agent table")

    ego_labels, e_code = np.unique(c_e, return_inverse=True)
    social_labels, s_code = np.unique(c_s, return_inverse=True)
    n_e, n_s = len(ego_labels), len(social_labels)
    e_diff = context_difficulty(e_code, n_e, kalman_mean)
    s_diff = context_difficulty(s_code, n_s, kalman_mean)
    # (E, S) agents per combination; a pair "exists" when some agent holds it.
    counts = np.bincount(e_code * n_s + s_code, minlength=n_e * n_s).reshape(n_e, n_s)
    exists = counts > 0
    unseen = np.zeros((n_e, n_s), dtype=bool)

    target_agents = target_fraction * n
    held = 0
    steps: list[HoldoutStep] = []
    labels = {EGO: ego_labels, SOCIAL: social_labels}
    difficulty = {EGO: e_diff, SOCIAL: s_diff}

    def step_pairs(axis: str, ctx: int) -> tuple[Int64Array, Int64Array, int]:
        """Partners of ``ctx`` to hold out and to put back now, and the agents holding them out adds."""
        other = SOCIAL if axis == EGO else EGO
        # Work on the axis' view of the pair matrix: rows = this axis' contexts.
        view_exists = exists if axis == EGO else exists.T
        view_unseen = unseen if axis == EGO else unseen.T
        partners = np.flatnonzero(view_exists[ctx] & ~view_unseen[ctx]).astype(np.int64)
        if setting == OPEN_WORLD:
            to_hold, put_back = partners, partners[:0]
        else:
            ordered = easiest_first(partners, difficulty[other])
            if closed_world_rule == HARDER_HALF:
                keep = (len(ordered) + 1) // 2
                to_hold, put_back = ordered[keep:], ordered[:keep]
            else:
                to_hold, put_back = ordered[1::2], ordered[0::2]
            # A partner whose last seen pair is this one would vanish from the seen set.
            partner_seen_pairs = (view_exists & ~view_unseen)[:, to_hold].sum(axis=0)
            orphan = partner_seen_pairs <= 1
            put_back = np.sort(np.concatenate([put_back, to_hold[orphan]]))
            to_hold = to_hold[~orphan]
        view_counts = counts if axis == EGO else counts.T
        return to_hold, put_back, int(view_counts[ctx, to_hold].sum())

    def apply(axis: str, ctx: int, to_hold: Int64Array, put_back: Int64Array, added: int) -> None:
        nonlocal held
        other = SOCIAL if axis == EGO else EGO
        (unseen if axis == EGO else unseen.T)[ctx, to_hold] = True  # a view: writes land in `unseen`
        held += added
        label = str(labels[axis][ctx])
        d = difficulty[axis][ctx]
        steps.append(
            HoldoutStep(
                axis=axis,
                context=label,
                difficulty=None if np.isnan(d) else float(d),
                pairs_held=_as_pairs(axis, label, labels[other][to_hold]),
                pairs_put_back=_as_pairs(axis, label, labels[other][put_back]),
                held_agents=held,
            )
        )

    final_choice: dict[str, object] | None = None
    order = schedule(hardest_first(e_diff), hardest_first(s_diff), first_axis)
    for i, (axis, ctx) in enumerate(order):
        to_hold, put_back, added = step_pairs(axis, ctx)
        if final_step == CLOSEST and held + added >= target_agents:
            # The step that reaches the target: of it, every later step and stopping here, take the
            # one whose result lands closest to the target (ties: reaching it, then harder first).
            options = [(abs(held - target_agents), 1, -1)]
            options += [
                (abs(held + step_pairs(a, c)[2] - target_agents), 0, j)
                for j, (a, c) in enumerate(order[i:], start=i)
            ]
            _, _, chosen = min(options)
            final_choice = {
                "rule": CLOSEST,
                "candidates": len(options),
                "scheduled": str(labels[axis][ctx]),
                "chosen": None if chosen < 0 else str(labels[order[chosen][0]][order[chosen][1]]),
            }
            if chosen >= 0:
                apply(order[chosen][0], order[chosen][1], *step_pairs(*order[chosen]))
            break
        apply(axis, ctx, to_hold, put_back, added)
        if held >= target_agents:
            break

    # Under `closest`, stopping a little short of the target when that was closest counts as reaching it.
    reached = held >= target_agents or final_choice is not None
    if not reached:
        warnings.warn(
            f"{setting}: the greedy holdout ran out of contexts with {held} of {n} agents held out "
            f"({held / n:.1%}), below the target {target_fraction:.1%}",
            RuntimeWarning,
            stacklevel=2,
        )
    agent_unseen = unseen[e_code, s_code]
    ue, us = np.nonzero(unseen)
    unseen_pairs = tuple(sorted((str(ego_labels[i]), str(social_labels[j])) for i, j in zip(ue, us)))

    def as_dict(lbls: StrArray, diff: Float64Array) -> dict[str, float | None]:
        return {str(k): (None if np.isnan(v) else float(v)) for k, v in zip(lbls, diff)}

    return Holdout(
        setting=setting,
        unseen=agent_unseen,
        steps=tuple(steps),
        unseen_pairs=unseen_pairs,
        target_fraction=float(target_fraction),
        held_fraction=held / n,
        target_reached=bool(reached),
        ego_difficulty=as_dict(ego_labels, e_diff),
        social_difficulty=as_dict(social_labels, s_diff),
        final_choice=final_choice,
    )
