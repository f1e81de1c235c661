"""The contexts parquet: one row per focal agent with its labels and latents.

Columns: ``scenario_id`` (string), ``track_id`` (int64), ``object_type`` (string), ``c_e`` and
``c_s`` (string labels ``"<TYPE>/<cluster>"``), ``z_e`` and ``z_s`` (fixed_size_list<float32>[L]).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from longcomp_bench.contexts.model import ContextModelError
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.typing import Float32Array, Int64Array, StrArray

CONTEXTS_FILE: Final = "contexts.parquet"
CONTEXT_COLUMNS: Final = ("scenario_id", "track_id", "object_type", "c_e", "c_s", "z_e", "z_s")


@dataclass(frozen=True, eq=False)
class ContextTable:
    """Context labels and latents of N focal agents.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        object_type: (N,) object types.
        c_e / c_s: (N,) ego / social context labels, e.g. ``"VEHICLE/7"``.
        z_e / z_s: (N, L) float32 ego / social latents.
    """

    scenario_id: StrArray
    track_id: Int64Array
    object_type: StrArray
    c_e: StrArray
    c_s: StrArray
    z_e: Float32Array
    z_s: Float32Array

    def __post_init__(self) -> None:
        n = len(self.scenario_id)
        for name in CONTEXT_COLUMNS[1:]:
            if len(getattr(self, name)) != n:
                raise ContextModelError(
                    f"ContextTable.{name} has {len(getattr(self, name))} rows, expected {n}"
                )
        if self.z_e.ndim != 2 or self.z_s.shape != self.z_e.shape:
            raise ContextModelError(
                f"ContextTable latents must be (N, L) alike, got {self.z_e.shape} and {self.z_s.shape}"
            )

    def __len__(self) -> int:
        return len(self.scenario_id)

    def take(self, rows: np.ndarray) -> ContextTable:
        """A new table with the given rows (indices or a boolean mask)."""
        return ContextTable(*(getattr(self, name)[rows] for name in CONTEXT_COLUMNS))

    def to_arrow(self) -> pa.Table:
        """The table as a pyarrow Table with the documented context columns."""
        latent = self.z_e.shape[1]
        return pa.table(
            {
                "scenario_id": pa.array(self.scenario_id.astype(str), pa.string()),
                "track_id": pa.array(self.track_id.astype(np.int64), pa.int64()),
                "object_type": pa.array(self.object_type.astype(str), pa.string()),
                "c_e": pa.array(self.c_e.astype(str), pa.string()),
                "c_s": pa.array(self.c_s.astype(str), pa.string()),
                "z_e": pa.FixedSizeListArray.from_arrays(
                    pa.array(np.ascontiguousarray(self.z_e, dtype=np.float32).ravel(), pa.float32()), latent
                ),
                "z_s": pa.FixedSizeListArray.from_arrays(
                    pa.array(np.ascontiguousarray(self.z_s, dtype=np.float32).ravel(), pa.float32()), latent
                ),
            }
        )

    @classmethod
    def from_arrow(cls, table: pa.Table, source: str = "<table>") -> ContextTable:
        """Inverse of ``to_arrow``; ``ContextModelError`` naming ``source`` when a column is missing."""
        missing = [c for c in CONTEXT_COLUMNS if c not in table.column_names]
        if missing:
            raise ContextModelError(f"{source}: contexts table lacks columns {missing}")

        def latents(name: str) -> Float32Array:
            column = table.column(name).combine_chunks()
            if not pa.types.is_fixed_size_list(column.type):
                raise ContextModelError(
                    f"{source}: column {name} must be fixed_size_list<float32>, got {column.type}"
                )
            width = column.type.list_size
            return column.flatten().to_numpy(zero_copy_only=False).astype(np.float32).reshape(-1, width)

        def strings(name: str) -> StrArray:
            return np.asarray(table.column(name).to_pylist(), dtype=str)

        return cls(
            scenario_id=strings("scenario_id"),
            track_id=table.column("track_id").to_numpy().astype(np.int64),
            object_type=strings("object_type"),
            c_e=strings("c_e"),
            c_s=strings("c_s"),
            z_e=latents("z_e"),
            z_s=latents("z_s"),
        )


def _resolve(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    return path / CONTEXTS_FILE if path.is_dir() or path.suffix != ".parquet" else path


def write_contexts(table: ContextTable, path: str | os.PathLike[str]) -> Path:
    """Write ``table`` atomically to ``path`` (a ``.parquet`` file, or a folder that gets ``contexts.parquet``)."""
    target = _resolve(path)
    with atomic_path(target) as tmp:
        pq.write_table(table.to_arrow(), tmp, compression="zstd")
    return target


def read_contexts(path: str | os.PathLike[str]) -> ContextTable:
    """Read a contexts parquet written by ``write_contexts`` (a file, or the folder holding it)."""
    target = _resolve(path)
    if not target.is_file():
        raise ContextModelError(f"no contexts parquet at {target}")
    return ContextTable.from_arrow(pq.read_table(target), source=str(target))
