"""The invariants of a compositional setting, checked on every build and by ``verify-splits``.

"Seen" means the agents of train, val and test_seen; "unseen" the agents of test_unseen; a pair
is the ``(c_e, c_s)`` of an agent. The context checks are made against *train*, the set a model
learns from, which is stricter than checking against all seen agents (train is part of seen).
"""

from __future__ import annotations

from typing import Final

import numpy as np
import pyarrow as pa

from longcomp_bench.errors import SplitInvariantError
from longcomp_bench.splits.agents import duplicate_keys
from longcomp_bench.splits.config import CLOSED_WORLD, OPEN_WORLD, SPLITS, TEST_UNSEEN, TRAIN, check_setting
from longcomp_bench.typing import Int64Array, StrArray

ONE_SPLIT_PER_AGENT: Final = "one_split_per_agent"
KNOWN_SPLITS: Final = "known_split_names"
NONEMPTY: Final = "train_and_test_unseen_nonempty"
PAIRS_DISJOINT: Final = "seen_unseen_pairs_disjoint"
CLOSED_CONTEXTS_IN_TRAIN: Final = "closed_world_unseen_pair_contexts_in_train"
OPEN_CONTEXT_ABSENT: Final = "open_world_unseen_pair_has_context_absent_from_train"
_EXAMPLES: Final = 3


def _agent(scenario_id: StrArray, track_id: Int64Array, rows: np.ndarray) -> str:
    return ", ".join(f"({scenario_id[i]}, {int(track_id[i])})" for i in rows[:_EXAMPLES])


def check_invariants(
    setting: str,
    scenario_id: StrArray,
    track_id: Int64Array,
    c_e: StrArray,
    c_s: StrArray,
    split: StrArray,
) -> tuple[str, ...]:
    """Check every invariant of ``setting``; raise on the first violation.

    Args:
        setting: ``closed_world`` or ``open_world``.
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        c_e: (N,) ego context labels.
        c_s: (N,) social context labels.
        split: (N,) split name of every agent.

    Returns:
        The names of the invariants checked, in order.

    Raises:
        SplitInvariantError: naming the invariant, the pair or context and example agents.
    """
    check_setting(setting)
    scenario_id = np.asarray(scenario_id).astype(str)
    track_id = np.asarray(track_id, dtype=np.int64)
    c_e = np.asarray(c_e).astype(str)
    c_s = np.asarray(c_s).astype(str)
    split = np.asarray(split).astype(str)
    checked: list[str] = []

    unknown = np.flatnonzero(~np.isin(split, np.asarray(SPLITS)))
    if unknown.size:
        raise SplitInvariantError(
            f"{setting}: {unknown.size} agents have a split outside {SPLITS}, e.g. "
            f"{_agent(scenario_id, track_id, unknown)} in {split[unknown[0]]!r}"
        )
    checked.append(KNOWN_SPLITS)

    dup = duplicate_keys(scenario_id, track_id)
    if dup.size:
        raise SplitInvariantError(
            f"{setting}: {dup.size} agents appear more than once (possibly in two splits), e.g. "
            f"{_agent(scenario_id, track_id, dup)}"
        )
    checked.append(ONE_SPLIT_PER_AGENT)

    unseen = split == TEST_UNSEEN
    train = split == TRAIN
    if not unseen.any() or not train.any():
        raise SplitInvariantError(
            f"{setting}: train has {int(train.sum())} and test_unseen {int(unseen.sum())} agents; "
            "both must be non-empty"
        )
    checked.append(NONEMPTY)

    ego_labels, e = np.unique(c_e, return_inverse=True)
    social_labels, s = np.unique(c_s, return_inverse=True)
    pair = e.astype(np.int64) * len(social_labels) + s
    shared = np.intersect1d(pair[~unseen], pair[unseen])
    if shared.size:
        p = int(shared[0])
        rows = np.flatnonzero(pair == p)
        raise SplitInvariantError(
            f"{setting}: {shared.size} pairs are both seen and unseen, e.g. "
            f"({ego_labels[p // len(social_labels)]}, {social_labels[p % len(social_labels)]}) held by "
            f"{_agent(scenario_id, track_id, rows[~unseen[rows]])} (seen) and "
            f"{_agent(scenario_id, track_id, rows[unseen[rows]])} (test_unseen)"
        )
    checked.append(PAIRS_DISJOINT)

    ego_in_train = np.bincount(e[train], minlength=len(ego_labels)) > 0
    social_in_train = np.bincount(s[train], minlength=len(social_labels)) > 0
    u_rows = np.flatnonzero(unseen)
    e_known = ego_in_train[e[u_rows]]
    s_known = social_in_train[s[u_rows]]
    if setting == CLOSED_WORLD:
        bad = u_rows[~(e_known & s_known)]
        if bad.size:
            i = bad[0]
            missing = c_e[i] if not ego_in_train[e[i]] else c_s[i]
            raise SplitInvariantError(
                f"closed_world: unseen pair ({c_e[i]}, {c_s[i]}) has context {missing} absent from train "
                f"({bad.size} unseen agents affected, e.g. {_agent(scenario_id, track_id, bad)}); in the "
                "closed world both contexts of every unseen pair must occur in train"
            )
        checked.append(CLOSED_CONTEXTS_IN_TRAIN)
    elif setting == OPEN_WORLD:
        bad = u_rows[e_known & s_known]
        if bad.size:
            i = bad[0]
            raise SplitInvariantError(
                f"open_world: unseen pair ({c_e[i]}, {c_s[i]}) has both contexts in train "
                f"({bad.size} unseen agents affected, e.g. {_agent(scenario_id, track_id, bad)}); in the "
                "open world every unseen pair needs a context absent from train"
            )
        checked.append(OPEN_CONTEXT_ABSENT)
    return tuple(checked)


def check_manifest_invariants(table: pa.Table, setting: str) -> tuple[str, ...]:
    """``check_invariants`` on a manifest table (all four splits of one setting)."""

    def col(name: str) -> np.ndarray:
        return table.column(name).to_numpy(zero_copy_only=False)

    return check_invariants(
        setting, col("scenario_id"), col("track_id"), col("c_e"), col("c_s"), col("split")
    )
