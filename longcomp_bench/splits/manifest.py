"""Split manifests (parquet) and their JSON cards.

A manifest holds one row per agent of one (dataset, setting, version), all four splits together,
sorted by ``(scenario_id, track_id)``. It is written byte-deterministically: fixed row order,
fixed writer options, no Arrow schema or pandas metadata, no timestamps; the same table always
gives the same bytes with the same pyarrow version. (The parquet footer names the writing library
version, so bytes may differ across pyarrow versions; ``content_sha256`` identifies the content
independently of the file encoding.)
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from longcomp_bench.core.hashing import sha256_bytes, sha256_file  # noqa: F401 (sha256_file: part of this API)
from longcomp_bench.errors import ManifestError
from longcomp_bench.io.atomic import atomic_write_bytes, atomic_write_text
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.typing import StrArray

MANIFEST_SCHEMA: Final = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.int64(), nullable=False),
        pa.field("object_type", pa.string(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("c_e", pa.string(), nullable=False),
        pa.field("c_s", pa.string(), nullable=False),
        pa.field("kalman_2s", pa.float64(), nullable=False),
        pa.field("kalman_4s", pa.float64(), nullable=False),
        pa.field("kalman_6s", pa.float64(), nullable=False),
        pa.field("kalman_mean", pa.float64(), nullable=False),
        pa.field("difficulty_class", pa.string(), nullable=False),
    ]
)
MANIFEST_COLUMNS: Final = tuple(MANIFEST_SCHEMA.names)
CARD_FORMAT: Final = "longcomp-split-card/1"
# Fixed writer options: changing any of them changes the bytes of every manifest.
_WRITE_OPTIONS: Final = {
    "version": "2.6",
    "compression": "zstd",
    "compression_level": 9,
    "use_dictionary": True,
    "write_statistics": True,
    "data_page_version": "1.0",
    "store_schema": False,
    "row_group_size": 1 << 20,
}


def manifest_table(agents: SplitAgents, split: StrArray) -> pa.Table:
    """The manifest of one setting: ``agents`` with their ``split``, in canonical key order.

    Args:
        agents: N agents.
        split: (N,) split name of every agent.

    Returns:
        A table with ``MANIFEST_SCHEMA``, sorted by ``(scenario_id, track_id)``.
    """
    order = agents.canonical_order()
    a = agents.take(order)
    split = np.asarray(split).astype(str)[order]
    columns = {
        "scenario_id": a.scenario_id,
        "track_id": a.track_id,
        "object_type": a.object_type,
        "split": split,
        "c_e": a.c_e,
        "c_s": a.c_s,
        "kalman_2s": a.kalman[:, 0],
        "kalman_4s": a.kalman[:, 1],
        "kalman_6s": a.kalman[:, 2],
        "kalman_mean": a.kalman_mean,
        "difficulty_class": a.difficulty_class,
    }
    arrays = [pa.array(columns[f.name], type=f.type) for f in MANIFEST_SCHEMA]
    return pa.Table.from_arrays(arrays, schema=MANIFEST_SCHEMA)


def manifest_bytes(table: pa.Table) -> bytes:
    """The parquet encoding of a manifest table, deterministic for a given pyarrow version."""
    validate_manifest_table(table, "<table>")
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata(None), sink, **_WRITE_OPTIONS)
    return sink.getvalue().to_pybytes()


def content_sha256(table: pa.Table) -> str:
    """Hex sha256 of a manifest's values, independent of the parquet encoding.

    Hashes, column by column in schema order: the column name, then for strings the int64 byte
    lengths followed by the concatenated UTF-8 bytes, for numbers the little-endian values.
    """
    digest = hashlib.sha256()
    for field in MANIFEST_SCHEMA:
        digest.update(field.name.encode("utf-8") + b"\x00")
        column = table.column(field.name)
        if pa.types.is_string(field.type):
            arr = column.combine_chunks() if column.num_chunks else pa.array([], type=pa.string())
            # Read the Arrow buffers directly: offsets give the lengths, the data buffer the bytes.
            offsets = np.frombuffer(arr.buffers()[1], dtype=np.int32)[arr.offset : arr.offset + len(arr) + 1]
            digest.update(np.diff(offsets).astype("<i8").tobytes())
            if len(arr):
                data = arr.buffers()[2]
                digest.update(memoryview(data)[int(offsets[0]) : int(offsets[-1])])
        else:
            dtype = "<i8" if field.type == pa.int64() else "<f8"
            digest.update(np.asarray(column.to_numpy(), dtype=dtype).tobytes())
    return digest.hexdigest()


def validate_manifest_table(table: pa.Table, source: str) -> None:
    """Raise ``ManifestError`` naming ``source`` unless ``table`` has exactly the manifest columns."""
    if tuple(table.schema.names) != MANIFEST_COLUMNS:
        raise ManifestError(
            f"manifest {source} has columns {table.schema.names}, expected {list(MANIFEST_COLUMNS)}"
        )
    for field in MANIFEST_SCHEMA:
        got = table.schema.field(field.name).type
        if got != field.type:
            raise ManifestError(
                f"manifest {source}: column {field.name} has type {got}, expected {field.type}"
            )
        if table.column(field.name).null_count:
            raise ManifestError(f"manifest {source}: column {field.name} has missing values")


def write_manifest(table: pa.Table, path: str | os.PathLike[str]) -> str:
    """Write a manifest atomically and return the hex sha256 of the bytes written."""
    data = manifest_bytes(table)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def parse_manifest(data: bytes, source: str) -> pa.Table:
    """Decode manifest bytes and check their schema; ``ManifestError`` naming ``source`` if unreadable."""
    try:
        table = pq.read_table(pa.BufferReader(data))
    except (pa.ArrowException, OSError) as exc:
        raise ManifestError(f"manifest {source} is not a readable parquet file: {exc}") from exc
    table = table.replace_schema_metadata(None)
    validate_manifest_table(table, source)
    return table


def read_manifest(path: str | os.PathLike[str], expected_sha256: str | None = None) -> pa.Table:
    """Read a manifest; with ``expected_sha256``, refuse a file whose bytes differ.

    Raises:
        ManifestError: the file is missing, modified (sha256 mismatch) or malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"manifest {path} does not exist")
    data = path.read_bytes()
    if expected_sha256 is not None:
        actual = sha256_bytes(data)
        if actual != expected_sha256:
            raise ManifestError(
                f"manifest {path} was modified: its sha256 is {actual}, the card and registry record "
                f"{expected_sha256}; restore the file or rebuild the split under a new version"
            )
    return parse_manifest(data, str(path))


def card_text(card: dict[str, Any]) -> str:
    """Canonical JSON of a card: sorted keys, two-space indent, trailing newline."""
    return json.dumps(card, indent=2, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n"


def write_card(card: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write ``card`` to ``path`` as canonical JSON, atomically."""
    atomic_write_text(path, card_text(card))


def read_card(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a card; ``ManifestError`` when missing, not JSON, or not a split card."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"split card {path} does not exist")
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"split card {path} is not valid JSON: {exc}") from exc
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise ManifestError(f"{path} is not a split card (expected format {CARD_FORMAT!r})")
    for key in ("dataset", "setting", "version", "sha256", "manifest"):
        if key not in card:
            raise ManifestError(f"split card {path} lacks the field {key!r}")
    return card
