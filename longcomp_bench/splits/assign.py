"""The uniform split of the seen agents into train, val and test_seen, and the train repair.

The uniform draw gives every agent a 64-bit pseudo-random key computed from ``(seed,
scenario_id, track_id)`` alone (BLAKE2b of the scenario id, mixed with the track id by the
SplitMix64 finaliser), sorts the seen agents by that key and deals the first ``round(val_fraction
* N)`` to ``val``, the next ``round(test_seen_fraction * N)`` to ``test_seen`` and the rest to
``train``. This is a uniformly random partition that does not depend on the row order of the
inputs, the numpy version or the number of workers that produced the inputs.

Train repair: the uniform draw may leave a context that occurs among the seen agents without any
agent in ``train`` (a rare context whose few seen agents all landed in val or test_seen). That
would break the closed-world promise (both contexts of every unseen pair are trained on), and in
the open world it would make "absent from train" differ from "absent from seen". So, per axis
(ego first, then social), each such context moves its seen agent with the smallest key into
``train``. Moving seen agents into train can never add a held-out context to train, so the repair
keeps every invariant; it changes the sizes of val and test_seen by at most the number of contexts.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.config import SPLITS, TEST_SEEN, TEST_UNSEEN, TRAIN, VAL, SplitConfig
from longcomp_bench.typing import BoolArray, Int64Array, StrArray

SPLIT_CODE: Final = {name: i for i, name in enumerate(SPLITS)}  # train 0, val 1, test_seen 2, test_unseen 3
_HASH_PERSON: Final = b"longcomp-split"  # BLAKE2b personalisation: keys differ from other uses of the hash
_GOLDEN: Final = np.uint64(0x9E3779B97F4A7C15)


def splitmix64(x: np.ndarray) -> np.ndarray:
    """The SplitMix64 finaliser on a uint64 array (wrapping arithmetic), elementwise."""
    z = x.astype(np.uint64) + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def agent_keys(scenario_id: StrArray, track_id: Int64Array, seed: int) -> np.ndarray:
    """(N,) uint64 pseudo-random key of every agent, a function of ``(seed, scenario_id, track_id)``."""
    unique_sid, inverse = np.unique(np.asarray(scenario_id).astype(str), return_inverse=True)
    salt = int(seed).to_bytes(8, "little", signed=False)
    # One hash per scenario (not per agent); the track id is mixed in vectorised.
    scen = np.array(
        [
            int.from_bytes(
                hashlib.blake2b(s.encode("utf-8"), digest_size=8, salt=salt, person=_HASH_PERSON).digest(),
                "little",
            )
            for s in unique_sid.tolist()
        ],
        dtype=np.uint64,
    )
    tid = np.asarray(track_id, dtype=np.int64).view(np.uint64)
    return splitmix64(scen[inverse] ^ splitmix64(tid))


@dataclass(frozen=True, eq=False)
class Assignment:
    """Split codes of ``N`` agents.

    Attributes:
        code: (N,) int8 index into ``SPLITS`` (train 0, val 1, test_seen 2, test_unseen 3).
        repaired: agents moved into train by the repair step, as rows.
    """

    code: np.ndarray
    repaired: Int64Array

    @property
    def names(self) -> StrArray:
        """(N,) split names."""
        return np.asarray(SPLITS)[self.code]


def seen_split_sizes(n_agents: int, n_seen: int, config: SplitConfig) -> tuple[int, int, int]:
    """``(train, val, test_seen)`` sizes of the uniform draw; raises when train would be empty."""
    n_val = int(round(config.val_fraction * n_agents))
    n_test_seen = int(round(config.test_seen_fraction * n_agents))
    n_train = n_seen - n_val - n_test_seen
    if n_train < 1:
        raise ConfigError(
            f"{n_seen} seen agents cannot supply {n_val} val and {n_test_seen} test_seen agents and "
            f"still leave a train set; lower val_fraction/test_seen_fraction or test_unseen_fraction"
        )
    return n_train, n_val, n_test_seen


def assign_splits(
    scenario_id: StrArray,
    track_id: Int64Array,
    c_e: StrArray,
    c_s: StrArray,
    unseen: BoolArray,
    config: SplitConfig,
    group: Int64Array | None = None,
) -> Assignment:
    """Deal the seen agents uniformly to train/val/test_seen; the unseen ones form test_unseen.

    Args:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        c_e: (N,) ego context labels.
        c_s: (N,) social context labels.
        unseen: (N,) held-out agents (``Holdout.unseen``).
        config: fractions and seed.
        group: (N,) group of every agent (``splits.groups.overlap_groups``: one track of one log
            in overlapping windows); a group is dealt, and repaired, as a whole, under the key of
            its first member in (scenario_id, track_id) order. None = every agent its own group,
            which is the plain per-agent draw.

    Returns:
        The split of every agent and the rows the train repair moved (see the module docstring).
    """
    n = len(unseen)
    key = agent_keys(scenario_id, track_id, config.seed)
    seen_rows = np.flatnonzero(~unseen)
    _, n_val, n_test_seen = seen_split_sizes(n, len(seen_rows), config)
    # Secondary sort keys make the order total even if two keys ever collided.
    sid_rank = np.unique(np.asarray(scenario_id).astype(str), return_inverse=True)[1]
    code = np.full(n, SPLIT_CODE[TEST_UNSEEN], dtype=np.int8)
    if group is None:
        order = seen_rows[np.lexsort((track_id[seen_rows], sid_rank[seen_rows], key[seen_rows]))]
        code[order] = SPLIT_CODE[TRAIN]
        code[order[:n_val]] = SPLIT_CODE[VAL]
        code[order[n_val : n_val + n_test_seen]] = SPLIT_CODE[TEST_SEEN]
    else:
        group = np.asarray(group, dtype=np.int64)
        first = np.lexsort((track_id, sid_rank, group))  # rows by group, then (scenario, track)
        is_first = np.r_[True, group[first][1:] != group[first][:-1]]
        group_key = np.empty(int(group.max()) + 1, dtype=np.uint64)
        group_key[group[first][is_first]] = key[first][is_first]
        order = seen_rows[
            np.lexsort(
                (track_id[seen_rows], sid_rank[seen_rows], group[seen_rows], group_key[group[seen_rows]])
            )
        ]
        # A group goes where its first member's position in the dealing order falls.
        starts = np.r_[True, group[order][1:] != group[order][:-1]]
        position = np.maximum.accumulate(np.where(starts, np.arange(len(order)), 0))
        dealt = np.where(
            position < n_val,
            SPLIT_CODE[VAL],
            np.where(position < n_val + n_test_seen, SPLIT_CODE[TEST_SEEN], SPLIT_CODE[TRAIN]),
        )
        code[order] = dealt.astype(np.int8)

    repaired: list[np.ndarray] = []
    seen = ~unseen
    for labels in (c_e, c_s):
        _, ctx = np.unique(np.asarray(labels).astype(str), return_inverse=True)
        n_ctx = int(ctx.max()) + 1
        in_train = np.bincount(ctx[code == SPLIT_CODE[TRAIN]], minlength=n_ctx) > 0
        candidates = np.flatnonzero(seen & (code != SPLIT_CODE[TRAIN]) & ~in_train[ctx])
        if candidates.size == 0:
            continue
        by_ctx = candidates[np.lexsort((key[candidates], ctx[candidates]))]
        _, first_of_ctx = np.unique(ctx[by_ctx], return_index=True)
        moved = by_ctx[first_of_ctx]
        if group is not None:  # the moved agents' whole groups follow them
            moved = np.flatnonzero(np.isin(group, group[moved]) & seen & (code != SPLIT_CODE[TRAIN]))
        code[moved] = SPLIT_CODE[TRAIN]
        repaired.append(moved)
    rows = np.sort(np.concatenate(repaired)) if repaired else np.zeros(0, dtype=np.int64)
    return Assignment(code=code, repaired=rows.astype(np.int64))
