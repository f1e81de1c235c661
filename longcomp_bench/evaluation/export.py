"""Export a submission to the Argoverse 2 motion-forecasting parquet layouts, exact or refused.

Both layouts are the file of ``av2.datasets.motion_forecasting.eval.submission.ChallengeSubmission``:
one row per (scenario, track, mode) with the columns

* ``scenario_id`` (string), ``track_id`` (string: AV2 track ids are strings),
* ``probability`` (double), the mode's probability,
* ``predicted_trajectory_x`` and ``predicted_trajectory_y`` (list<double>), one value per future step.

What differs is how av2's reader (``ChallengeSubmission.from_parquet``) rebuilds the probabilities:

* ``av2-0.2`` (av2 0.2.x, the single-agent challenge): one probability vector per track. Every
  agent of a submission is represented exactly.
* ``av2-0.3`` (av2 0.3.x, the multi-agent challenge): one probability vector per *scenario*,
  taken from its last track, with mode ``k`` of every track forming world ``k``. A scenario is
  represented exactly only when its agents share one probability vector, and, when it has more
  than one agent, that vector has no two equal values (the reader orders each track's modes by
  probability, so equal values would let it pair different modes of different tracks). Other
  scenarios are refused with their ids; ``av2-0.2`` represents them.

Both readers check each probability vector with ``numpy.isclose(1, sum)`` (about 1e-5) and each
trajectory against exactly 60 future steps. The export therefore writes each agent's
probabilities divided by their sum in float64 (this package accepts sums within 1e-3 of 1 and
scores Brier with the given values; the division changes them by at most that much) and keeps the
first 60 of the 80 steps; any other horizon is refused. Modes are written in descending
probability (ties in submission order), the order av2's reader gives them back. The file is
written atomically, batch by batch, so the export streams in bounded memory. Each layout is
tested by reading it back with that av2 version's own reader (``docs/submission_format.md``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.constants import FUTURE_STEPS, NUM_MODES
from longcomp_bench.evaluation.submission import (
    DEFAULT_BATCH_AGENTS,
    Submission,
    SubmissionLike,
    open_submission,
)
from longcomp_bench.evaluation.validation import TRAJECTORY_DTYPES_FILE, TRAJECTORY_DTYPES_MEMORY, check_batch
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.typing import Float64Array

if TYPE_CHECKING:
    import pyarrow as pa

AV2_PRED_TIMESTEPS: Final = 60  # AV2 forecast horizon, steps at 10 Hz (av2's AV2_SCENARIO_PRED_TIMESTEPS)
AV2_LAYOUTS: Final = {
    "av2-0.2": "av2 0.2.x reader: one probability vector per track (single-agent challenge)",
    "av2-0.3": "av2 0.3.x reader: one probability vector per scenario (multi-agent challenge)",
}
DEFAULT_AV2_LAYOUT: Final = "av2-0.3"  # the layout of the av2 release a `pip install av2` gives today
AV2_COLUMNS: Final = (
    "scenario_id",
    "track_id",
    "probability",
    "predicted_trajectory_x",
    "predicted_trajectory_y",
)
_SHOWN: Final = 5  # scenarios named in a refusal


def normalized_probabilities(probabilities: np.ndarray) -> Float64Array:
    """(N, K) probabilities divided by their sum in float64, so each row sums to 1 within 1e-15."""
    p = np.asarray(probabilities, dtype=np.float64)
    return p / p.sum(axis=1, keepdims=True)


def _descending_modes(probabilities: Float64Array) -> np.ndarray:
    """(N, K) mode order by descending probability, ties in submission order."""
    return np.argsort(-probabilities, axis=1, kind="stable")


class _ScenarioProbabilities:
    """The av2-0.3 check: every agent of a scenario carries the scenario's one probability vector.

    Scenarios may span batches, so the first vector seen for each scenario is kept (``K`` floats
    per scenario) and every later agent of that scenario is compared with it.
    """

    def __init__(self, source: str) -> None:
        self.source = source
        self.first: dict[str, bytes] = {}
        self.tied: dict[str, bool] = {}

    def check(self, scenario_id: np.ndarray, track_id: np.ndarray, probabilities: Float64Array) -> None:
        order = np.argsort(scenario_id, kind="stable")
        sid, tid, prob = scenario_id[order], track_id[order], probabilities[order]
        starts = np.flatnonzero(np.r_[True, sid[1:] != sid[:-1]])
        sizes = np.diff(np.r_[starts, len(sid)])
        head = np.repeat(starts, sizes)  # row of each row's scenario's first agent in this batch
        reference = prob[head].copy()
        first_rows = {str(sid[s]): s for s in starts}
        seen_before = np.zeros(len(sid), dtype=bool)
        for name, row in first_rows.items():  # one dict lookup per scenario, not per agent
            known = self.first.get(name)
            if known is not None:
                block = head == row
                reference[block] = np.frombuffer(known, dtype=np.float64)
                seen_before[block] = True
        differs = np.any(reference != prob, axis=1)
        if differs.any():
            bad = np.unique(sid[differs])
            shown = ", ".join(f"{s} (tracks {', '.join(map(str, tid[sid == s][:4]))})" for s in bad[:_SHOWN])
            more = "" if bad.size <= _SHOWN else f", ... ({bad.size - _SHOWN} more)"
            raise SubmissionError(
                f"{self.source}: {bad.size} scenarios have agents with different probabilities, which the "
                f"av2-0.3 layout cannot hold (av2 0.3 reads one probability vector per scenario): {shown}{more}; "
                f"export them with layout av2-0.2 (one vector per track)"
            )
        sorted_p = np.sort(prob, axis=1)
        has_tie = np.any(sorted_p[:, 1:] == sorted_p[:, :-1], axis=1)
        multi = np.repeat(sizes > 1, sizes) | seen_before
        clash = has_tie & multi
        if clash.any():
            bad = np.unique(sid[clash])
            shown = ", ".join(bad[:_SHOWN].tolist())
            more = "" if bad.size <= _SHOWN else f", ... ({bad.size - _SHOWN} more)"
            raise SubmissionError(
                f"{self.source}: {bad.size} scenarios with several agents have equal probabilities for two "
                f"modes, so av2 0.3 (which orders each track's modes by probability) could pair different "
                f"modes of different tracks into one world: {shown}{more}; export them with layout av2-0.2"
            )
        for name, row in first_rows.items():
            self.first.setdefault(name, prob[row].tobytes())


def _av2_table(batch: Submission, probabilities: Float64Array) -> pa.Table:
    import pyarrow as pa

    n = len(batch)
    rows = n * NUM_MODES
    order = _descending_modes(probabilities)
    agents = np.arange(n)[:, None]
    prob = probabilities[agents, order].reshape(-1)
    traj = np.asarray(batch.trajectories, dtype=np.float64)[agents, order, :AV2_PRED_TIMESTEPS]
    traj = traj.reshape(rows, AV2_PRED_TIMESTEPS, 2)
    offsets = pa.array(np.arange(0, rows * AV2_PRED_TIMESTEPS + 1, AV2_PRED_TIMESTEPS, dtype=np.int32))
    xs = pa.ListArray.from_arrays(offsets, pa.array(np.ascontiguousarray(traj[:, :, 0]).reshape(-1)))
    ys = pa.ListArray.from_arrays(offsets, pa.array(np.ascontiguousarray(traj[:, :, 1]).reshape(-1)))
    return pa.table(
        {
            "scenario_id": pa.array(np.repeat(batch.scenario_id.astype(str), NUM_MODES), type=pa.string()),
            "track_id": pa.array(
                np.repeat(batch.track_id.astype(np.int64), NUM_MODES).astype(str), type=pa.string()
            ),
            "probability": pa.array(prob, type=pa.float64()),
            "predicted_trajectory_x": xs,
            "predicted_trajectory_y": ys,
        }
    )


def check_av2_options(layout: str, horizon: int) -> None:
    """Refuse a layout this module does not write, or a horizon av2 would refuse.

    Raises:
        ConfigError: naming the layouts known, or the one horizon av2 reads.
    """
    if layout not in AV2_LAYOUTS:
        raise ConfigError(f"unknown av2 layout {layout!r}; expected one of {', '.join(AV2_LAYOUTS)}")
    if horizon != AV2_PRED_TIMESTEPS:
        raise ConfigError(
            f"the {layout} layout holds exactly {AV2_PRED_TIMESTEPS} future steps (av2 refuses a file with "
            f"any other, 'expected (*, {AV2_PRED_TIMESTEPS}, 2)'); got horizon {horizon} of the submission's "
            f"{FUTURE_STEPS}"
        )


def export_av2(
    predictions: SubmissionLike,
    out: str | os.PathLike[str],
    *,
    layout: str = DEFAULT_AV2_LAYOUT,
    horizon: int = AV2_PRED_TIMESTEPS,
    batch_agents: int = DEFAULT_BATCH_AGENTS,
) -> Path:
    """Write ``predictions`` as an Argoverse 2 challenge parquet file that av2's reader rebuilds exactly.

    Args:
        predictions: a submission (file, folder of parts, or ``Submission``).
        out: the parquet file to write.
        layout: ``av2-0.3`` (one probability vector per scenario, av2 0.3.x) or ``av2-0.2`` (one
            per track, av2 0.2.x); see the module docstring.
        horizon: future steps kept per mode; av2 reads exactly 60, anything else is refused.
        batch_agents: agents converted at a time.

    Returns:
        The path written.

    Raises:
        SubmissionError: the submission is malformed, or (``av2-0.3``) holds scenarios that layout
            cannot represent, named in the message; nothing is written then.
        ConfigError: an unknown layout or a horizon other than 60.
    """
    import pyarrow.parquet as pq

    check_av2_options(layout, horizon)
    reader = open_submission(predictions)
    dtypes = TRAJECTORY_DTYPES_MEMORY if reader.in_memory else TRAJECTORY_DTYPES_FILE
    scenario_check = _ScenarioProbabilities(reader.source) if layout == "av2-0.3" else None
    target = Path(out)
    with atomic_path(target) as tmp:
        writer = None
        try:
            for source, batch in reader.iter_batches(batch_agents):
                check_batch(batch, source, trajectory_dtypes=dtypes)
                probabilities = normalized_probabilities(batch.probabilities)
                if scenario_check is not None:
                    scenario_check.check(batch.scenario_id.astype(str), batch.track_id, probabilities)
                table = _av2_table(batch, probabilities)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, table.schema)
                writer.write_table(table)
            if writer is None:
                empty = Submission(
                    np.zeros(0, dtype=str),
                    np.zeros(0, dtype=np.int64),
                    np.zeros((0, NUM_MODES, FUTURE_STEPS, 2), dtype=np.float32),
                    np.zeros((0, NUM_MODES), dtype=np.float32),
                    reader.meta,
                )
                table = _av2_table(empty, np.zeros((0, NUM_MODES)))
                writer = pq.ParquetWriter(tmp, table.schema)
                writer.write_table(table)
        finally:
            if writer is not None:
                writer.close()
    return target


__all__ = [
    "AV2_COLUMNS",
    "AV2_LAYOUTS",
    "AV2_PRED_TIMESTEPS",
    "DEFAULT_AV2_LAYOUT",
    "check_av2_options",
    "export_av2",
    "normalized_probabilities",
]
