"""Feature folders on disk: sharded parquet ``part-*.parquet`` plus side files named ``_*``.

Columns of every part file (one row per focal agent, keyed by ``(scenario_id, track_id)``):
``scenario_id`` (string), ``track_id`` (int64), ``object_type`` (string), ``v_e`` and ``v_s``
(``fixed_size_list<float32>``, columns as in the schemas), ``kalman_2s``, ``kalman_4s``,
``kalman_6s``, ``kalman_mean`` (float64, metres, -1 = undefined) and ``difficulty_class`` (string).
``_schema.json`` holds both vector schemas and the configuration that produced them; a folder
written by ``characterize_database`` also holds its job (``_characterize.json``) and one done
marker per part (``_part-*.parquet.done.json``). Every side file starts with ``_``, the prefix
pyarrow and pandas skip, so the folder is a parquet dataset: ``pd.read_parquet(folder)`` and
``pyarrow.dataset.dataset(folder)`` read its rows.

Folders of the older layout (``schema.json``, ``characterize.json``, ``part-*.parquet.done``)
are still read; a ``characterize`` job does not resume into one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from longcomp_bench.core.shards import marker_path, read_marker
from longcomp_bench.errors import FeatureStoreError as FeatureStoreError  # re-exported: its old home
from longcomp_bench.features.config import FeatureConfig
from longcomp_bench.features.schema import VectorSchema
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.io.atomic import atomic_path, atomic_write_text

SCHEMA_FILE: Final = "_schema.json"
JOB_FILE: Final = "_characterize.json"
PART_GLOB: Final = "part-*.parquet"
KALMAN_COLUMNS: Final = ("kalman_2s", "kalman_4s", "kalman_6s")
ROWS_PER_PART: Final = 100_000
STORE_FORMAT: Final = 2  # 2: side files named _*, markers pinned to the content of each shard's scenarios
# The older layout, still read: side files that pyarrow and pandas mistook for parts.
LEGACY_SCHEMA_FILE: Final = "schema.json"
LEGACY_JOB_FILE: Final = "characterize.json"
LEGACY_DONE_SUFFIX: Final = ".done"


def part_name(index: int) -> str:
    """File name of part ``index`` of a feature folder."""
    return f"part-{index:05d}.parquet"


def part_marker(folder: str | os.PathLike[str], index: int) -> Path:
    """The done marker of part ``index`` of a ``characterize`` folder (``_part-00000.parquet.done.json``)."""
    return marker_path(Path(folder) / part_name(index))


def is_legacy_layout(folder: str | os.PathLike[str]) -> bool:
    """Whether a feature folder has the older layout (``schema.json`` instead of ``_schema.json``)."""
    folder = Path(folder)
    return not (folder / SCHEMA_FILE).is_file() and (folder / LEGACY_SCHEMA_FILE).is_file()


def empty_table(ego_schema: VectorSchema, social_schema: VectorSchema) -> FeatureTable:
    """A table with no rows and the given schemas."""
    return FeatureTable(
        scenario_id=np.zeros(0, dtype=str),
        track_id=np.zeros(0, dtype=np.int64),
        object_type=np.zeros(0, dtype=str),
        ego=np.zeros((0, ego_schema.dim), dtype=np.float32),
        social=np.zeros((0, social_schema.dim), dtype=np.float32),
        kalman=np.zeros((0, 3)),
        kalman_mean=np.zeros(0),
        difficulty_class=np.zeros(0, dtype=str),
        ego_schema=ego_schema,
        social_schema=social_schema,
    )


def concat_tables(
    tables: Sequence[FeatureTable], ego_schema: VectorSchema, social_schema: VectorSchema
) -> FeatureTable:
    """Rows of ``tables`` in order; every table must have the given schemas."""
    for t in tables:
        if t.ego_schema != ego_schema or t.social_schema != social_schema:
            raise FeatureStoreError("cannot concatenate feature tables with different schemas")
    tables = [t for t in tables if len(t)]
    if not tables:
        return empty_table(ego_schema, social_schema)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(t, name) for t in tables])

    return FeatureTable(
        scenario_id=cat("scenario_id").astype(str),
        track_id=cat("track_id"),
        object_type=cat("object_type").astype(str),
        ego=cat("ego"),
        social=cat("social"),
        kalman=cat("kalman"),
        kalman_mean=cat("kalman_mean"),
        difficulty_class=cat("difficulty_class").astype(str),
        ego_schema=ego_schema,
        social_schema=social_schema,
    )


def _arrow_table(table: FeatureTable) -> pa.Table:
    def vectors(values: np.ndarray, dim: int) -> pa.Array:
        flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1), type=pa.float32())
        return pa.FixedSizeListArray.from_arrays(flat, dim)

    columns = {
        "scenario_id": pa.array(table.scenario_id.astype(str).tolist(), type=pa.string()),
        "track_id": pa.array(table.track_id.astype(np.int64), type=pa.int64()),
        "object_type": pa.array(table.object_type.astype(str).tolist(), type=pa.string()),
        "v_e": vectors(table.ego, table.ego_schema.dim),
        "v_s": vectors(table.social, table.social_schema.dim),
    }
    for j, name in enumerate(KALMAN_COLUMNS):
        columns[name] = pa.array(np.asarray(table.kalman[:, j], dtype=np.float64), type=pa.float64())
    columns["kalman_mean"] = pa.array(np.asarray(table.kalman_mean, dtype=np.float64), type=pa.float64())
    columns["difficulty_class"] = pa.array(table.difficulty_class.astype(str).tolist(), type=pa.string())
    return pa.table(columns)


def write_part(table: FeatureTable, path: str | os.PathLike[str]) -> None:
    """Write one part file atomically."""
    with atomic_path(path) as tmp:
        pq.write_table(_arrow_table(table), tmp, compression="zstd")


def write_schema(
    out_dir: str | os.PathLike[str],
    ego_schema: VectorSchema,
    social_schema: VectorSchema,
    config: FeatureConfig | None = None,
) -> None:
    """Write ``_schema.json``: both vector schemas and the producing configuration."""
    payload = {
        "format": STORE_FORMAT,
        "ego": ego_schema.to_dict(),
        "social": social_schema.to_dict(),
        "config": config.to_dict() if config is not None else None,
    }
    atomic_write_text(Path(out_dir) / SCHEMA_FILE, json.dumps(payload, indent=1, sort_keys=True) + "\n")


def read_schema(path: str | os.PathLike[str]) -> tuple[VectorSchema, VectorSchema, FeatureConfig | None]:
    """Ego schema, social schema and configuration of a feature folder (either layout)."""
    schema_path = Path(path) / (LEGACY_SCHEMA_FILE if is_legacy_layout(path) else SCHEMA_FILE)
    if not schema_path.is_file():
        raise FeatureStoreError(f"{schema_path}: missing (not a feature folder)")
    try:
        payload = json.loads(schema_path.read_text(encoding="utf-8"))
        ego = VectorSchema.from_dict(payload["ego"])
        social = VectorSchema.from_dict(payload["social"])
        config = FeatureConfig.from_dict(payload["config"]) if payload.get("config") else None
    except (ValueError, KeyError, TypeError) as exc:
        raise FeatureStoreError(f"{schema_path}: unreadable schema: {exc}") from exc
    return ego, social, config


def write_features(
    table: FeatureTable,
    out_dir: str | os.PathLike[str],
    *,
    rows_per_part: int = ROWS_PER_PART,
    config: FeatureConfig | None = None,
) -> Path:
    """Write a feature table as a feature folder (``part-*.parquet`` of ``rows_per_part`` rows + schema).

    Part files already in ``out_dir`` beyond the new ones are removed, so the folder holds exactly
    ``table``.
    """
    if rows_per_part < 1:
        raise FeatureStoreError(f"rows_per_part must be positive, got {rows_per_part}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_schema(out, table.ego_schema, table.social_schema, config)
    (out / LEGACY_SCHEMA_FILE).unlink(missing_ok=True)  # a folder of the older layout becomes the new one
    count = max(1, -(-len(table) // rows_per_part))
    for k in range(count):
        rows = np.arange(k * rows_per_part, min((k + 1) * rows_per_part, len(table)))
        write_part(table.take(rows), out / part_name(k))
    for stale in sorted(out.glob(PART_GLOB)):
        if stale.name not in {part_name(k) for k in range(count)}:
            stale.unlink()
    return out


def check_complete(path: str | os.PathLike[str]) -> None:
    """Raise ``FeatureStoreError`` when a folder written by ``characterize_database`` misses a shard.

    Folders written by ``write_features`` (no job file) are complete by construction.
    """
    folder = Path(path)
    legacy = is_legacy_layout(folder)
    job_path = folder / (LEGACY_JOB_FILE if legacy else JOB_FILE)
    if not job_path.is_file():
        return
    job = json.loads(job_path.read_text(encoding="utf-8"))
    shards = -(-int(job["num_scenarios"]) // int(job["scenarios_per_shard"]))

    def done(k: int) -> bool:
        if legacy:
            return (folder / (part_name(k) + LEGACY_DONE_SUFFIX)).is_file()
        return read_marker(part_marker(folder, k)) is not None

    missing = [k for k in range(shards) if not done(k) or not (folder / part_name(k)).is_file()]
    if missing:
        raise FeatureStoreError(
            f"{folder}: {len(missing)} of {shards} shards are not finished "
            f"(e.g. {part_name(missing[0])}); rerun characterize to resume"
        )


_check_complete = check_complete  # older name, kept for callers that import it


def _column_vectors(column: pa.ChunkedArray, dim: int, path: Path, name: str) -> np.ndarray:
    arr = column.combine_chunks()
    if not pa.types.is_fixed_size_list(arr.type) or arr.type.list_size != dim:
        raise FeatureStoreError(
            f"{path}: column {name} has type {arr.type}, expected fixed_size_list of {dim}"
        )
    return arr.flatten().to_numpy(zero_copy_only=False).astype(np.float32).reshape(-1, dim)


def read_part(
    path: str | os.PathLike[str], ego_schema: VectorSchema, social_schema: VectorSchema
) -> FeatureTable:
    """One part file as a table."""
    path = Path(path)
    try:
        data = pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise FeatureStoreError(f"{path}: unreadable part file: {exc}") from exc
    needed = (
        "scenario_id",
        "track_id",
        "object_type",
        "v_e",
        "v_s",
        *KALMAN_COLUMNS,
        "kalman_mean",
        "difficulty_class",
    )
    absent = [c for c in needed if c not in data.column_names]
    if absent:
        raise FeatureStoreError(f"{path}: missing columns {absent}")
    kalman = (
        np.stack([data.column(c).to_numpy().astype(np.float64) for c in KALMAN_COLUMNS], axis=1)
        if data.num_rows
        else np.zeros((0, 3))
    )
    return FeatureTable(
        scenario_id=np.asarray(data.column("scenario_id").to_pylist(), dtype=str).reshape(-1),
        track_id=data.column("track_id").to_numpy().astype(np.int64),
        object_type=np.asarray(data.column("object_type").to_pylist(), dtype=str).reshape(-1),
        ego=_column_vectors(data.column("v_e"), ego_schema.dim, path, "v_e"),
        social=_column_vectors(data.column("v_s"), social_schema.dim, path, "v_s"),
        kalman=kalman,
        kalman_mean=data.column("kalman_mean").to_numpy().astype(np.float64),
        difficulty_class=np.asarray(data.column("difficulty_class").to_pylist(), dtype=str).reshape(-1),
        ego_schema=ego_schema,
        social_schema=social_schema,
    )


def read_features(path: str | os.PathLike[str]) -> FeatureTable:
    """Read a feature folder (every part file, in name order) into one table.

    Raises:
        FeatureStoreError: no schema, an unfinished ``characterize`` job, or a part file that does
            not match the schema.
    """
    folder = Path(path)
    ego_schema, social_schema, _ = read_schema(folder)
    check_complete(folder)
    parts = sorted(folder.glob(PART_GLOB))
    tables = [read_part(p, ego_schema, social_schema) for p in parts]
    return concat_tables(tables, ego_schema, social_schema)
