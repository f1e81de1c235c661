from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from longcomp_bench.errors import SplitInvariantError
from longcomp_bench.splits.invariants import (
    CLOSED_CONTEXTS_IN_TRAIN,
    OPEN_CONTEXT_ABSENT,
    PAIRS_DISJOINT,
    check_invariants,
    check_manifest_invariants,
)

SID = np.array(["s0", "s0", "s1", "s1", "s2", "s2"])
TID = np.array([1, 2, 1, 2, 1, 2], dtype=np.int64)


def run(setting: str, c_e: list[str], c_s: list[str], split: list[str], sid=SID, tid=TID) -> tuple[str, ...]:
    return check_invariants(setting, sid, tid, np.array(c_e), np.array(c_s), np.array(split))


def test_valid_closed_world_passes() -> None:
    # Unseen (A, y): A and y both occur in train, never together.
    checked = run(
        "closed_world",
        ["A", "B", "A", "B", "A", "B"],
        ["x", "y", "x", "x", "y", "y"],
        ["train", "train", "val", "test_seen", "test_unseen", "train"],
    )
    assert CLOSED_CONTEXTS_IN_TRAIN in checked and PAIRS_DISJOINT in checked


def test_valid_open_world_passes() -> None:
    checked = run(
        "open_world",
        ["A", "A", "B", "B", "C", "C"],
        ["x", "y", "x", "y", "x", "z"],
        ["train", "train", "train", "val", "test_unseen", "test_unseen"],
    )
    assert OPEN_CONTEXT_ABSENT in checked


def test_pair_in_seen_and_unseen_raises() -> None:
    with pytest.raises(SplitInvariantError, match=r"both seen and unseen.*\(A, x\)"):
        run(
            "closed_world",
            ["A", "A", "B", "B", "A", "B"],
            ["x", "y", "x", "y", "x", "y"],
            ["train", "train", "train", "train", "test_unseen", "val"],
        )


def test_closed_world_context_only_in_val_raises() -> None:
    # Unseen (B, y): y occurs among the seen agents, but only in val, never in train.
    with pytest.raises(
        SplitInvariantError, match=r"closed_world: unseen pair \(B, y\) has context y absent from train"
    ):
        run(
            "closed_world",
            ["A", "A", "B", "B", "A", "B"],
            ["x", "y", "x", "y", "x", "x"],
            ["train", "val", "train", "test_unseen", "train", "train"],
        )


def test_closed_world_new_context_raises() -> None:
    with pytest.raises(SplitInvariantError, match="context C absent from train"):
        run(
            "closed_world",
            ["A", "A", "B", "B", "C", "B"],
            ["x", "y", "x", "x", "x", "x"],
            ["train", "train", "train", "train", "test_unseen", "train"],
        )


def test_open_world_pair_of_known_contexts_raises() -> None:
    with pytest.raises(
        SplitInvariantError, match=r"open_world: unseen pair \(A, y\) has both contexts in train"
    ):
        run(
            "open_world",
            ["A", "B", "A", "B", "A", "B"],
            ["x", "y", "x", "x", "y", "y"],
            ["train", "train", "val", "test_seen", "test_unseen", "train"],
        )


def test_agent_in_two_splits_raises() -> None:
    sid = SID.copy()
    tid = TID.copy()
    tid[5] = 1  # (s2, 1) now appears twice, once in train and once in test_unseen
    with pytest.raises(SplitInvariantError, match=r"more than once.*\(s2, 1\)"):
        run(
            "closed_world",
            ["A", "B", "A", "B", "A", "B"],
            ["x", "y", "x", "x", "y", "y"],
            ["train", "train", "val", "test_seen", "test_unseen", "train"],
            sid=sid,
            tid=tid,
        )


def test_unknown_split_and_empty_sets_raise() -> None:
    with pytest.raises(SplitInvariantError, match="outside"):
        run("open_world", list("AAAAAA"), list("xxxxxx"), ["train"] * 5 + ["test"])
    with pytest.raises(SplitInvariantError, match="non-empty"):
        run("open_world", list("AAAAAA"), list("xxxxxx"), ["train"] * 6)


def test_manifest_table_variant() -> None:
    table = pa.table(
        {
            "scenario_id": SID,
            "track_id": TID,
            "c_e": ["A", "B", "A", "B", "A", "B"],
            "c_s": ["x", "y", "x", "x", "y", "y"],
            "split": ["train", "train", "val", "test_seen", "test_unseen", "train"],
        }
    )
    assert CLOSED_CONTEXTS_IN_TRAIN in check_manifest_invariants(table, "closed_world")
    with pytest.raises(SplitInvariantError):
        check_manifest_invariants(table, "open_world")
