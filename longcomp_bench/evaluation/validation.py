"""Checks of a submission at the boundary. Every message names the file and the agents at fault.

Numpy only (no pyarrow, no torch), so a submission can be checked wherever it can be written.
The checks, in the order they run:

* ``check_meta``: the JSON meta has every field, a known format version, the expected dataset,
  setting and split, and the manifest sha256 of this split;
* ``check_batch``: shapes, dtypes, K = 6, finite trajectories, probabilities non-negative and
  summing to 1 within 1e-3;
* ``check_keys``: no duplicate agents, no agent missing from the split, no agent outside it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Final

import numpy as np

from longcomp_bench.errors import SubmissionError
from longcomp_bench.evaluation.constants import (
    FUTURE_STEPS,
    NUM_MODES,
    PROBABILITY_TOLERANCE,
    SUBMISSION_FORMAT_VERSION,
)
from longcomp_bench.evaluation.keys import AgentIndex, describe_agents, duplicate_mask, repeated_rows
from longcomp_bench.typing import BoolArray, Int64Array, IntArray, StrArray

if TYPE_CHECKING:
    from longcomp_bench.evaluation.submission import Submission, SubmissionMeta

# Files store float32 trajectories; in memory (Evaluator.update) float64 model outputs are fine too.
TRAJECTORY_DTYPES_FILE: Final[tuple[type[np.floating], ...]] = (np.float32,)
TRAJECTORY_DTYPES_MEMORY: Final[tuple[type[np.floating], ...]] = (np.float32, np.float64)
PROBABILITY_DTYPES: Final[tuple[type[np.floating], ...]] = (np.float32, np.float64)


def _agents(batch: Submission, mask: BoolArray | np.bool_) -> str:
    """The first agents of ``batch`` where ``mask`` (N,) holds (numpy's reductions are typed as maybe-scalar)."""
    rows = np.asarray(mask, dtype=bool)
    return describe_agents(batch.scenario_id[rows], batch.track_id[rows])


def check_meta(
    meta: SubmissionMeta,
    source: str,
    *,
    dataset: str | None = None,
    setting: str | None = None,
    split: str | None = None,
    manifest_sha256: str | None = None,
) -> None:
    """Check the JSON meta against what the evaluation expects; ``None`` skips a comparison.

    Raises:
        SubmissionError: naming ``source``, the field and both values.
    """
    if meta.format_version != SUBMISSION_FORMAT_VERSION:
        raise SubmissionError(
            f"{source}: meta format_version {meta.format_version} is not supported "
            f"(this evaluator reads version {SUBMISSION_FORMAT_VERSION})"
        )
    for field_name, expected in (("dataset", dataset), ("setting", setting), ("split", split)):
        got = getattr(meta, field_name)
        if expected is not None and got != expected:
            raise SubmissionError(
                f"{source}: meta {field_name} is {got!r}, but {expected!r} is being evaluated"
            )
    if manifest_sha256 is not None and meta.manifest_sha256 != manifest_sha256:
        label = "/".join(x for x in (meta.setting, meta.split) if x) or "the split"
        raise SubmissionError(
            f"{source}: meta manifest_sha256 {meta.manifest_sha256[:16]}... is not the manifest hash of "
            f"{label} ({manifest_sha256[:16]}...); the predictions were made for another version of the split"
        )


def check_batch(
    batch: Submission,
    source: str,
    *,
    tolerance: float = PROBABILITY_TOLERANCE,
    trajectory_dtypes: tuple[type[np.floating], ...] = TRAJECTORY_DTYPES_FILE,
    check_finite: bool = True,
) -> None:
    """Check the arrays of a submission (or of one batch of it).

    Args:
        batch: the agents to check; arrays as stored (no casting has happened).
        source: file or batch name quoted in messages.
        tolerance: allowed |sum of probabilities - 1| per agent.
        trajectory_dtypes: accepted dtypes of ``trajectories`` (files: float32 only).
        check_finite: whether to scan the trajectories for NaN/inf here; the evaluator skips it
            because its metric kernel detects non-finite values as a by-product.

    Raises:
        SubmissionError: naming ``source`` and, for value errors, the agents at fault.
    """
    sid, tid = batch.scenario_id, batch.track_id
    traj, prob = batch.trajectories, batch.probabilities
    if not isinstance(sid, np.ndarray) or sid.ndim != 1:
        raise SubmissionError(
            f"{source}: scenario_id must be a 1-D array of strings, got {type(sid).__name__}"
        )
    n = len(sid)
    if sid.dtype.kind not in "UO":
        raise SubmissionError(f"{source}: scenario_id has dtype {sid.dtype}, expected str (numpy 'U')")
    if not isinstance(tid, np.ndarray) or tid.shape != (n,):
        raise SubmissionError(f"{source}: track_id has shape {np.shape(tid)}, expected ({n},)")
    if tid.dtype != np.int64:
        raise SubmissionError(f"{source}: track_id has dtype {tid.dtype}, expected int64")
    if not isinstance(traj, np.ndarray) or traj.ndim != 4:
        raise SubmissionError(
            f"{source}: trajectories has shape {np.shape(traj)}, "
            f"expected ({n}, {NUM_MODES}, {FUTURE_STEPS}, 2)"
        )
    if traj.shape[1] != NUM_MODES and traj.shape[0] == n:
        raise SubmissionError(
            f"{source}: trajectories has K = {traj.shape[1]} modes per agent, expected K = {NUM_MODES} "
            f"for every agent, e.g. {describe_agents(sid, tid)}"
        )
    if traj.shape != (n, NUM_MODES, FUTURE_STEPS, 2):
        raise SubmissionError(
            f"{source}: trajectories has shape {traj.shape}, expected ({n}, {NUM_MODES}, {FUTURE_STEPS}, 2) "
            f"(agents, modes, future steps 1..{FUTURE_STEPS}, x/y)"
        )
    if traj.dtype.type not in trajectory_dtypes:
        accepted = " or ".join(np.dtype(d).name for d in trajectory_dtypes)
        raise SubmissionError(f"{source}: trajectories has dtype {traj.dtype}, expected {accepted}")
    if not isinstance(prob, np.ndarray) or prob.ndim != 2 or prob.shape[0] != n:
        raise SubmissionError(
            f"{source}: probabilities has shape {np.shape(prob)}, expected ({n}, {NUM_MODES})"
        )
    if prob.shape[1] != NUM_MODES:
        raise SubmissionError(
            f"{source}: probabilities has K = {prob.shape[1]} modes per agent, expected K = {NUM_MODES}, "
            f"e.g. {describe_agents(sid, tid)}"
        )
    if prob.dtype.type not in PROBABILITY_DTYPES:
        raise SubmissionError(f"{source}: probabilities has dtype {prob.dtype}, expected float32 or float64")
    if check_finite:
        bad = ~np.isfinite(traj).all(axis=(1, 2, 3))
        if bad.any():
            raise SubmissionError(
                f"{source}: {int(bad.sum())} agents have non-finite trajectories (NaN or inf), "
                f"e.g. {_agents(batch, bad)}"
            )
    check_probabilities(batch, source, tolerance=tolerance)


def check_probabilities(batch: Submission, source: str, *, tolerance: float = PROBABILITY_TOLERANCE) -> None:
    """Probabilities finite, non-negative and summing to 1 within ``tolerance``, per agent.

    Raises:
        SubmissionError: with the count and the first agents at fault.
    """
    prob = np.asarray(batch.probabilities)
    # One pass decides the usual case: a finite float64 row sum means every entry is finite (an
    # inf or NaN entry makes the sum inf or NaN; float32 entries cannot overflow it).
    total = prob.sum(axis=1, dtype=np.float64)
    if np.isfinite(total).all() and (np.abs(total - 1.0) <= tolerance).all() and not (prob < 0).any():
        return
    prob = prob.astype(np.float64)
    bad = ~np.isfinite(prob).all(axis=1)
    if bad.any():
        raise SubmissionError(
            f"{source}: {int(bad.sum())} agents have non-finite probabilities, e.g. {_agents(batch, bad)}"
        )
    bad = (prob < 0).any(axis=1)
    if bad.any():
        raise SubmissionError(
            f"{source}: {int(bad.sum())} agents have negative probabilities, e.g. {_agents(batch, bad)}"
        )
    total = prob.sum(axis=1)
    bad = np.abs(total - 1.0) > tolerance
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SubmissionError(
            f"{source}: {int(bad.sum())} agents have probabilities that do not sum to 1 "
            f"within {tolerance:g}, "
            f"e.g. {_agents(batch, bad)}; the first sums to {total[first]:.6f}"
        )


def rows_in_reference_order(
    scenario_id: StrArray,
    track_id: Int64Array,
    expected_scenario_id: StrArray,
    expected_track_id: IntArray,
    eligible: BoolArray | None,
) -> Int64Array | None:
    """Rows of a submission listing exactly the eligible reference agents in reference order, else None.

    Predictions are usually written in manifest order; recognising that takes two array
    comparisons instead of a sorted lookup of every key.
    """
    rows = np.arange(len(expected_track_id), dtype=np.int64) if eligible is None else np.flatnonzero(eligible)
    if len(rows) != len(track_id):
        return None
    every = len(rows) == len(expected_track_id)  # all reference agents: compare without gathering
    ref_tid = np.asarray(expected_track_id)
    if not np.array_equal(ref_tid if every else ref_tid[rows], track_id):
        return None
    ref_sid = np.asarray(expected_scenario_id)
    if not np.array_equal(ref_sid if every else ref_sid[rows], scenario_id):
        return None
    return rows


def check_keys(
    scenario_id: StrArray,
    track_id: IntArray,
    expected: AgentIndex,
    expected_scenario_id: StrArray,
    expected_track_id: IntArray,
    source: str,
    label: str,
    *,
    allow_missing: bool = False,
    eligible: BoolArray | None = None,
) -> IntArray:
    """Duplicates, agents outside the split and agents missing from it, with counts and first ids.

    Args:
        scenario_id: (M,) the submission's scenario ids, all shards together.
        track_id: (M,) the submission's track ids, in the same order.
        expected: index over (N,) reference agents (a split, or a ground truth of several splits).
        expected_scenario_id: (N,) scenario ids of the expected agents, to name the missing ones.
        expected_track_id: (N,) their track ids.
        source: submission name quoted in messages.
        label: the split, e.g. ``"closed_world/test_unseen"``.
        allow_missing: accept a submission that covers only part of the split.
        eligible: (N,) which reference agents belong to the split (default all).

    Returns:
        (M,) the reference row of each submitted agent (all known and distinct once this returns).

    Raises:
        SubmissionError: for the first failing check.
    """
    scenario_id = np.asarray(scenario_id).astype(str, copy=False)
    track_id = np.asarray(track_id)
    if track_id.dtype.kind not in "iu":
        raise SubmissionError(f"{source}: track_id has dtype {track_id.dtype}, expected int64")
    track_id = track_id.astype(np.int64)
    in_order = rows_in_reference_order(
        scenario_id, track_id, expected_scenario_id, expected_track_id, eligible
    )
    if in_order is not None:
        return in_order  # exactly the split's agents, each once: nothing else to check
    rows = expected.lookup(scenario_id, track_id)
    known = rows >= 0
    dup = np.zeros(len(rows), dtype=bool)
    dup[known] = repeated_rows(rows[known])
    dup[~known] = duplicate_mask(scenario_id[~known], track_id[~known])
    if dup.any():
        raise SubmissionError(
            f"{source}: {int(dup.sum())} duplicate agent keys (scenario_id, track_id), "
            f"e.g. {describe_agents(scenario_id[dup], track_id[dup])}"
        )
    extra = ~known
    if eligible is not None:
        extra[known] = ~eligible[rows[known]]
    if extra.any():
        raise SubmissionError(
            f"{source}: {int(extra.sum())} agents are not in split {label}, "
            f"e.g. {describe_agents(scenario_id[extra], track_id[extra])}"
        )
    if allow_missing:
        return rows
    wanted = np.ones(len(expected), dtype=bool) if eligible is None else eligible
    covered = np.zeros(len(expected), dtype=bool)
    covered[rows] = True
    missing = wanted & ~covered
    if missing.any():
        ref_sid, ref_tid = np.asarray(expected_scenario_id), np.asarray(expected_track_id)
        raise SubmissionError(
            f"{source}: {int(missing.sum())} of the {int(wanted.sum())} agents of split {label} are missing, "
            f"e.g. {describe_agents(ref_sid[missing], ref_tid[missing])}"
        )
    return rows
