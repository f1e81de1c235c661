"""The contexts parquet: columns, types, round trip, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from longcomp_bench.contexts import (
    CONTEXTS_FILE,
    ContextModelError,
    ContextTable,
    read_contexts,
    write_contexts,
)


def _table(n: int = 7, latent: int = 16) -> ContextTable:
    rng = np.random.default_rng(0)
    return ContextTable(
        scenario_id=np.array([f"s{i // 3}" for i in range(n)]),
        track_id=np.arange(n, dtype=np.int64) + 2**62,
        object_type=np.array(["VEHICLE"] * (n - 1) + ["CYCLIST"]),
        c_e=np.array([f"VEHICLE/{i % 11}" for i in range(n - 1)] + ["CYCLIST/0"]),
        c_s=np.array([f"VEHICLE/{(i * 3) % 11}" for i in range(n - 1)] + ["CYCLIST/2"]),
        z_e=rng.normal(size=(n, latent)).astype(np.float32),
        z_s=rng.normal(size=(n, latent)).astype(np.float32),
    )


def test_round_trip_and_arrow_types(tmp_path: Path) -> None:
    table = _table()
    path = write_contexts(table, tmp_path)
    assert path == tmp_path / CONTEXTS_FILE
    schema = pq.read_schema(path)
    assert schema.field("track_id").type == pa.int64()
    assert schema.field("z_e").type == pa.list_(pa.float32(), 16)
    assert schema.names == ["scenario_id", "track_id", "object_type", "c_e", "c_s", "z_e", "z_s"]
    again = read_contexts(tmp_path)
    for name in ("scenario_id", "track_id", "object_type", "c_e", "c_s", "z_e", "z_s"):
        np.testing.assert_array_equal(getattr(again, name), getattr(table, name))
    assert again.z_e.dtype == np.float32


def test_written_bytes_are_deterministic(tmp_path: Path) -> None:
    write_contexts(_table(), tmp_path / "a.parquet")
    write_contexts(_table(), tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_take_and_validation() -> None:
    table = _table()
    sub = table.take(np.array([0, 6]))
    assert len(sub) == 2 and sub.c_e.tolist() == ["VEHICLE/0", "CYCLIST/0"]
    with pytest.raises(ContextModelError, match="rows"):
        ContextTable(
            table.scenario_id,
            table.track_id[:2],
            table.object_type,
            table.c_e,
            table.c_s,
            table.z_e,
            table.z_s,
        )


def test_missing_file_and_columns(tmp_path: Path) -> None:
    with pytest.raises(ContextModelError, match="no contexts parquet"):
        read_contexts(tmp_path / "nothing.parquet")
    pq.write_table(pa.table({"scenario_id": ["a"]}), tmp_path / "bad.parquet")
    with pytest.raises(ContextModelError, match="lacks columns"):
        read_contexts(tmp_path / "bad.parquet")
