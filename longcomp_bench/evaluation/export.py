"""Export a submission to the Argoverse 2 motion-forecasting challenge parquet layout.

The AV2 layout (``av2.datasets.motion_forecasting.eval.submission.ChallengeSubmission``) has one
row per (scenario, track, mode) with the columns

* ``scenario_id`` (string), ``track_id`` (string: AV2 track ids are strings),
* ``probability`` (double), the mode's probability,
* ``predicted_trajectory_x`` and ``predicted_trajectory_y`` (list<double>), one value per future step.

AV2 scores 60 future steps (6 s at 10 Hz); the default ``horizon`` keeps the first 60 of our 80.
Modes are written in submission order. The file is written atomically, row group by row group,
so the export streams in bounded memory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import FUTURE_STEPS, NUM_MODES
from longcomp_bench.evaluation.submission import (
    DEFAULT_BATCH_AGENTS,
    Submission,
    SubmissionLike,
    open_submission,
)
from longcomp_bench.evaluation.validation import TRAJECTORY_DTYPES_FILE, TRAJECTORY_DTYPES_MEMORY, check_batch
from longcomp_bench.io.atomic import atomic_path

if TYPE_CHECKING:
    import pyarrow as pa

AV2_PRED_TIMESTEPS: Final = 60  # AV2 forecast horizon, steps at 10 Hz
AV2_COLUMNS: Final = (
    "scenario_id",
    "track_id",
    "probability",
    "predicted_trajectory_x",
    "predicted_trajectory_y",
)


def _av2_table(batch: Submission, horizon: int) -> pa.Table:
    import pyarrow as pa

    n = len(batch)
    rows = n * NUM_MODES
    traj = np.asarray(batch.trajectories[:, :, :horizon], dtype=np.float64).reshape(rows, horizon, 2)
    offsets = pa.array(np.arange(0, rows * horizon + 1, horizon, dtype=np.int32))
    xs = pa.ListArray.from_arrays(offsets, pa.array(np.ascontiguousarray(traj[:, :, 0]).reshape(-1)))
    ys = pa.ListArray.from_arrays(offsets, pa.array(np.ascontiguousarray(traj[:, :, 1]).reshape(-1)))
    return pa.table(
        {
            "scenario_id": pa.array(
                np.repeat(batch.scenario_id.astype(str), NUM_MODES).tolist(), type=pa.string()
            ),
            "track_id": pa.array(np.repeat(batch.track_id, NUM_MODES).astype(str).tolist(), type=pa.string()),
            "probability": pa.array(np.asarray(batch.probabilities, dtype=np.float64).reshape(-1)),
            "predicted_trajectory_x": xs,
            "predicted_trajectory_y": ys,
        }
    )


def export_av2(
    predictions: SubmissionLike,
    out: str | os.PathLike[str],
    *,
    horizon: int = AV2_PRED_TIMESTEPS,
    batch_agents: int = DEFAULT_BATCH_AGENTS,
) -> Path:
    """Write ``predictions`` as an AV2 challenge parquet file.

    Args:
        predictions: a submission (file, folder of parts, or ``Submission``).
        out: the parquet file to write.
        horizon: future steps kept per mode, 1..80 (AV2: 60).
        batch_agents: agents converted at a time.

    Returns:
        The path written.

    Raises:
        SubmissionError: the submission is malformed.
        ConfigError: a horizon outside 1..80.
    """
    import pyarrow.parquet as pq

    if not 1 <= horizon <= FUTURE_STEPS:
        raise ConfigError(f"horizon must lie in 1..{FUTURE_STEPS}, got {horizon}")
    reader = open_submission(predictions)
    dtypes = TRAJECTORY_DTYPES_MEMORY if reader.in_memory else TRAJECTORY_DTYPES_FILE
    target = Path(out)
    with atomic_path(target) as tmp:
        writer = None
        try:
            for source, batch in reader.iter_batches(batch_agents):
                check_batch(batch, source, trajectory_dtypes=dtypes)
                table = _av2_table(batch, horizon)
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
                table = _av2_table(empty, horizon)
                writer = pq.ParquetWriter(tmp, table.schema)
                writer.write_table(table)
        finally:
            if writer is not None:
                writer.close()
    return target
