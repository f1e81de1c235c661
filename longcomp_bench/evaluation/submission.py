"""The submission format: predictions of K = 6 futures per agent, in ``.npz`` (optionally sharded) or parquet.

A submission holds, for ``N`` agents:

* ``scenario_id`` (N,) str and ``track_id`` (N,) int64, the agent keys of the split manifest;
* ``trajectories`` (N, 6, 80, 2) float32, x/y in metres in the dataset's global frame, future steps
  1..80 after the current step;
* ``probabilities`` (N, 6), one per mode, non-negative, summing to 1;
* a JSON ``meta``: format_version, dataset, setting, split, method and the manifest sha256.

Writing an ``.npz`` needs only numpy (no torch, no TensorFlow, no pyarrow): this module imports
pyarrow only inside the parquet functions. Readers stream a file in batches of agents, so a
submission of any size is scored in bounded memory. See ``docs/submission_format.md``.
"""

from __future__ import annotations

import abc
import json
import os
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.constants import FUTURE_STEPS, NUM_MODES, SUBMISSION_FORMAT_VERSION
from longcomp_bench.evaluation.npzio import NpyMember, write_npz
from longcomp_bench.evaluation.validation import TRAJECTORY_DTYPES_MEMORY, check_batch
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.typing import Float32Array, FloatArray, Int64Array, StrArray

if TYPE_CHECKING:
    import pyarrow as pa

ARRAY_NAMES: Final = ("scenario_id", "track_id", "trajectories", "probabilities")
META_NAME: Final = "meta"  # npz member holding the JSON meta as a 0-d str array
PARQUET_META_KEY: Final = b"longcomp_meta"  # parquet schema metadata key holding the JSON meta
# Flat parquet trajectories (K * 80 * 2 values per agent) must declare their order under this key.
PARQUET_LAYOUT_KEY: Final = b"longcomp_trajectories_layout"
# The one flat order read: C order of (mode, step, xy), i.e. x0, y0, x1, y1, ... mode by mode.
FLAT_LAYOUT: Final = "mode,step,xy"
SHARD_PATTERN: Final = "part-{index:05d}.{suffix}"
DEFAULT_BATCH_AGENTS: Final = 32_768  # agents per streamed batch: 126 MB of float32 trajectories
DEFAULT_ROW_GROUP: Final = 8_192  # agents per parquet row group
SubmissionFormat = Literal["npz", "parquet"]
_META_FIELDS: Final = ("format_version", "dataset", "setting", "split", "method", "manifest_sha256")


@dataclass(frozen=True)
class SubmissionMeta:
    """The JSON meta of a submission.

    Attributes:
        dataset: dataset name of the split (``longcomp-synth``, ``waymo``, ...).
        setting: ``closed_world`` or ``open_world``.
        split: the split predicted (``test_seen``, ``test_unseen``, ``val``, ...).
        method: free-form name of the method, shown in result tables.
        manifest_sha256: hex sha256 of the setting's manifest the predictions were made for.
        format_version: version of this format (1).
        extra: any further JSON-serialisable fields, kept as written.
    """

    dataset: str
    setting: str
    split: str
    method: str
    manifest_sha256: str
    format_version: int = SUBMISSION_FORMAT_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The meta as sorted, compact JSON (deterministic bytes)."""
        data = asdict(self)
        extra = data.pop("extra")
        data.update({k: v for k, v in extra.items() if k not in data})
        return json.dumps(data, sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str, source: str = "<meta>") -> SubmissionMeta:
        """Parse the meta; ``SubmissionError`` naming ``source`` when it is malformed or incomplete."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SubmissionError(f"{source}: meta is not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise SubmissionError(f"{source}: meta must be a JSON object, got {type(data).__name__}")
        missing = [name for name in _META_FIELDS if name not in data]
        if missing:
            raise SubmissionError(f"{source}: meta lacks the fields {', '.join(missing)}")
        if not isinstance(data["format_version"], int):
            raise SubmissionError(
                f"{source}: meta format_version must be an integer, got {data['format_version']!r}"
            )
        for name in _META_FIELDS[1:]:
            if not isinstance(data[name], str):
                raise SubmissionError(f"{source}: meta {name} must be a string, got {data[name]!r}")
        extra = {k: v for k, v in data.items() if k not in _META_FIELDS}
        return cls(
            dataset=data["dataset"],
            setting=data["setting"],
            split=data["split"],
            method=data["method"],
            manifest_sha256=data["manifest_sha256"],
            format_version=data["format_version"],
            extra=extra,
        )


@dataclass(frozen=True, eq=False)
class Submission:
    """Predictions for ``N`` agents, held in memory.

    The constructor stores the arrays as given, so that validation sees exactly what was read;
    build one from model outputs with ``Submission.from_arrays``, which casts.

    Attributes:
        scenario_id: (N,) str scenario ids.
        track_id: (N,) int64 track ids (``longcomp_bench.io.scenario.track_id_to_int``).
        trajectories: (N, 6, 80, 2) float32 x/y in metres, global frame, future steps 1..80.
        probabilities: (N, 6) float32 or float64 mode probabilities.
        meta: the JSON meta.
    """

    scenario_id: StrArray
    track_id: Int64Array
    trajectories: Float32Array
    probabilities: FloatArray
    meta: SubmissionMeta

    @classmethod
    def from_arrays(
        cls,
        scenario_id: Sequence[str] | np.ndarray,
        track_id: Sequence[int] | np.ndarray,
        trajectories: np.ndarray,
        probabilities: np.ndarray,
        *,
        dataset: str,
        setting: str,
        split: str,
        method: str,
        manifest_sha256: str,
        extra: Mapping[str, Any] | None = None,
    ) -> Submission:
        """Build a submission from model outputs, casting to the stored dtypes.

        Args:
            scenario_id: (N,) scenario ids.
            track_id: (N,) integer track ids.
            trajectories: (N, 6, 80, 2) float x/y in metres (cast to float32).
            probabilities: (N, 6) mode probabilities (cast to float32).
            dataset: meta field: the dataset of the frozen split.
            setting: meta field: ``closed_world`` or ``open_world``.
            split: meta field: the split predicted.
            method: meta field: the method's name.
            manifest_sha256: meta field: the sha256 of the split's manifest.
            extra: further JSON-serialisable meta fields.
        """
        track = np.asarray(track_id)
        if track.dtype.kind not in "iu":
            raise SubmissionError(f"track_id must be integers, got dtype {track.dtype}")
        meta = SubmissionMeta(
            dataset=dataset,
            setting=setting,
            split=split,
            method=method,
            manifest_sha256=manifest_sha256,
            extra=dict(extra or {}),
        )
        return cls(
            scenario_id=np.asarray(scenario_id).astype(str),
            track_id=track.astype(np.int64),
            trajectories=np.ascontiguousarray(trajectories, dtype=np.float32),
            probabilities=np.ascontiguousarray(probabilities, dtype=np.float32),
            meta=meta,
        )

    def __len__(self) -> int:
        return len(self.scenario_id)

    def take(self, rows: np.ndarray | slice) -> Submission:
        """A new submission with the given rows (indices, boolean mask or slice) and the same meta."""
        return Submission(
            scenario_id=self.scenario_id[rows],
            track_id=self.track_id[rows],
            trajectories=self.trajectories[rows],
            probabilities=self.probabilities[rows],
            meta=self.meta,
        )

    def validate(self, source: str = "<submission>") -> None:
        """Check shapes, dtypes, K, finiteness and probabilities (not the keys against a split)."""
        check_batch(self, source, trajectory_dtypes=TRAJECTORY_DTYPES_MEMORY)

    def write(
        self,
        path: str | os.PathLike[str],
        *,
        shard_size: int | None = None,
        format: SubmissionFormat | None = None,
        overwrite: bool = False,
    ) -> Path:
        """Write the submission (atomically, file by file).

        Args:
            path: ``x.npz`` or ``x.parquet`` for one file; a folder when ``shard_size`` is given
                (``part-00000.npz``, ...).
            shard_size: agents per shard file (npz) or per row group (parquet).
            format: ``npz`` or ``parquet``; inferred from the suffix when omitted (folders: npz).
            overwrite: replace an existing file or the part files of an existing folder.

        Returns:
            The path written.
        """
        with SubmissionWriter(
            path, self.meta, shard_size=shard_size, format=format, overwrite=overwrite
        ) as writer:
            writer.add(self.scenario_id, self.track_id, self.trajectories, self.probabilities)
        return writer.path

    @classmethod
    def read(cls, path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> Submission:
        """Read a whole submission (all shards) into memory; prefer ``open_submission`` for large ones."""
        return open_submission(path).read()


class SubmissionWriter:
    """Writes a submission batch by batch, so a model can stream its predictions to disk.

    Single ``.npz`` files are written when the writer closes (numpy needs the whole array);
    with ``shard_size`` a part file is written every ``shard_size`` agents. Parquet is streamed
    in row groups either way. Use as a context manager; nothing is left behind on an exception
    except the part files already complete.

    Args:
        path: target file or folder, as for ``Submission.write``.
        meta: the meta stored in every file.
        shard_size: agents per part file (npz folder) or per row group (parquet).
        format: ``npz`` or ``parquet``; inferred from the suffix when omitted.
        overwrite: replace what is there.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: SubmissionMeta,
        *,
        shard_size: int | None = None,
        format: SubmissionFormat | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        self.meta = meta
        self.format: SubmissionFormat = format or ("parquet" if self.path.suffix == ".parquet" else "npz")
        if self.format not in ("npz", "parquet"):
            raise ConfigError(f"unknown submission format {self.format!r}; expected npz or parquet")
        if shard_size is not None and shard_size < 1:
            raise ConfigError(f"shard_size must be >= 1, got {shard_size}")
        self.shard_size = shard_size
        self.sharded = self.path.suffix not in (".npz", ".parquet")
        if self.sharded and shard_size is None:
            raise ConfigError(
                f"{self.path}: a folder needs shard_size; name a .npz or .parquet file for one file"
            )
        self._prepare_target(overwrite)
        self._buffer: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._buffered = 0
        self._shards = 0
        self._parquet: Any = None
        self._parquet_tmp: Any = None
        self._closed = False

    def _prepare_target(self, overwrite: bool) -> None:
        if self.sharded:
            old = sorted(self.path.glob("part-*.npz")) + sorted(self.path.glob("part-*.parquet"))
            if old and not overwrite:
                raise ConfigError(f"{self.path} already holds {len(old)} part files; pass overwrite=True")
            for stale in old:
                stale.unlink()
            self.path.mkdir(parents=True, exist_ok=True)
        elif self.path.exists() and not overwrite:
            raise ConfigError(f"{self.path} exists; pass overwrite=True to replace it")

    def add(
        self,
        scenario_id: np.ndarray,
        track_id: np.ndarray,
        trajectories: np.ndarray,
        probabilities: np.ndarray,
    ) -> None:
        """Append the predictions of a batch of agents (arrays as in ``Submission``); checked on the way."""
        batch = Submission(
            scenario_id=np.asarray(scenario_id).astype(str),
            track_id=np.asarray(track_id),
            trajectories=np.asarray(trajectories),
            probabilities=np.asarray(probabilities),
            meta=self.meta,
        )
        check_batch(batch, f"{self.path} (batch being written)", trajectory_dtypes=TRAJECTORY_DTYPES_MEMORY)
        # Copies: the caller may reuse its arrays for the next batch before this one is written.
        self._buffer.append(
            (
                batch.scenario_id.copy(),
                batch.track_id.astype(np.int64),
                batch.trajectories.astype(np.float32, copy=True),
                batch.probabilities.astype(np.float32, copy=True),
            )
        )
        self._buffered += len(batch)
        limit = self.shard_size if self.shard_size is not None else DEFAULT_ROW_GROUP
        if self.format == "parquet" or self.sharded:
            while self._buffered >= limit:
                self._flush(limit)

    def _take_buffer(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The first ``count`` buffered agents; only the pieces taken are concatenated."""
        taken: list[tuple[np.ndarray, ...]] = []
        need = count
        while need > 0:
            piece = self._buffer[0]
            size = len(piece[0])
            if size <= need:
                taken.append(self._buffer.pop(0))
                need -= size
            else:
                taken.append(tuple(a[:need] for a in piece))
                self._buffer[0] = tuple(a[need:] for a in piece)  # type: ignore[assignment]
                need = 0
        self._buffered -= count
        if not taken:
            return (
                np.zeros(0, dtype=str),
                np.zeros(0, dtype=np.int64),
                np.zeros((0, NUM_MODES, FUTURE_STEPS, 2), dtype=np.float32),
                np.zeros((0, NUM_MODES), dtype=np.float32),
            )
        if len(taken) == 1:
            return taken[0]  # type: ignore[return-value]
        return tuple(np.concatenate([t[i] for t in taken]) for i in range(4))  # type: ignore[return-value]

    def _flush(self, count: int) -> None:
        arrays = self._take_buffer(count)
        if self.format == "parquet" and not self.sharded:
            self._write_row_group(arrays)
            return
        name = SHARD_PATTERN.format(index=self._shards, suffix=self.format)
        self._shards += 1
        writer = _write_npz if self.format == "npz" else _write_parquet_file
        writer(self.path / name, arrays, self.meta)

    def _write_row_group(self, arrays: tuple[np.ndarray, ...]) -> None:
        import pyarrow.parquet as pq

        table = _to_arrow(arrays, self.meta)
        if self._parquet is None:
            self._parquet_tmp = atomic_path(self.path)
            tmp = self._parquet_tmp.__enter__()
            self._parquet = pq.ParquetWriter(tmp, table.schema)
        self._parquet.write_table(table)

    def close(self) -> Path:
        """Write what is buffered and finish the file(s); returns the path written."""
        if self._closed:
            return self.path
        self._closed = True
        if self.sharded:
            if self._buffered or self._shards == 0:
                self._flush(self._buffered)
        elif self.format == "npz":
            _write_npz(self.path, self._take_buffer(self._buffered), self.meta)
        else:
            if self._buffered or self._parquet is None:
                self._write_row_group(self._take_buffer(self._buffered))
            self._parquet.close()
            self._parquet_tmp.__exit__(None, None, None)
        return self.path

    def __enter__(self) -> SubmissionWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        elif self._parquet is not None:
            self._parquet.close()
            self._parquet_tmp.__exit__(exc_type, exc, tb)


def _write_npz(path: Path, arrays: tuple[np.ndarray, ...], meta: SubmissionMeta) -> None:
    members = dict(zip(ARRAY_NAMES, arrays))
    members[META_NAME] = np.array(meta.to_json())
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write_npz(fh, members)


def _to_arrow(arrays: tuple[np.ndarray, ...], meta: SubmissionMeta) -> pa.Table:
    import pyarrow as pa

    sid, tid, traj, prob = arrays
    n = len(sid)
    leaves = pa.array(np.ascontiguousarray(traj, dtype=np.float32).reshape(-1))
    nested = pa.FixedSizeListArray.from_arrays(leaves, 2)
    nested = pa.FixedSizeListArray.from_arrays(nested, FUTURE_STEPS)
    nested = pa.FixedSizeListArray.from_arrays(nested, NUM_MODES)
    probs = pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(prob).reshape(-1)), NUM_MODES)
    table = pa.table(
        {
            "scenario_id": pa.array(sid.tolist() if n else [], type=pa.string()),
            "track_id": pa.array(tid, type=pa.int64()),
            "trajectories": nested,
            "probabilities": probs,
        }
    )
    return table.replace_schema_metadata({PARQUET_META_KEY: meta.to_json().encode("utf-8")})


def _write_parquet_file(path: Path, arrays: tuple[np.ndarray, ...], meta: SubmissionMeta) -> None:
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:
        pq.write_table(_to_arrow(arrays, meta), tmp)


# ---------------------------------------------------------------------------------------------- reading


class _Shard(abc.ABC):
    """One file of a submission: its meta, its keys, and a batch iterator over its arrays."""

    source: str
    meta: SubmissionMeta
    num_agents: int

    @abc.abstractmethod
    def keys(self) -> tuple[StrArray, np.ndarray]:
        """(N,) scenario ids and (N,) track ids of the shard, in file order."""

    @abc.abstractmethod
    def iter_batches(self, batch_size: int) -> Iterator[Submission]:
        """The shard's agents as in-memory submissions of at most ``batch_size`` agents."""


class _MemoryShard(_Shard):
    def __init__(self, submission: Submission, source: str) -> None:
        self.submission = submission
        self.source = source
        self.meta = submission.meta
        self.num_agents = len(submission.scenario_id)

    def keys(self) -> tuple[StrArray, np.ndarray]:
        return self.submission.scenario_id, self.submission.track_id

    def iter_batches(self, batch_size: int) -> Iterator[Submission]:
        for start in range(0, self.num_agents, batch_size):
            yield self.submission.take(slice(start, start + batch_size))


class _NpzShard(_Shard):
    def __init__(self, path: Path) -> None:
        self.path = path
        self.source = str(path)
        try:
            with zipfile.ZipFile(path) as zf:
                names = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
        except (OSError, zipfile.BadZipFile) as exc:
            raise SubmissionError(f"{path}: not a readable .npz file ({exc})") from exc
        missing = [n for n in (*ARRAY_NAMES, META_NAME) if n not in names]
        if missing:
            raise SubmissionError(f"{path}: lacks the arrays {', '.join(missing)} (has {sorted(names)})")
        try:
            self._members = {name: NpyMember(path, name) for name in (*ARRAY_NAMES, META_NAME)}
            self._scenario_id = self._members["scenario_id"].read()
            self._track_id = self._members["track_id"].read()
            meta_array = self._members[META_NAME].read()
        except ValueError as exc:
            raise SubmissionError(f"{path}: {exc}") from exc
        if meta_array.shape != () or meta_array.dtype.kind not in "US":
            raise SubmissionError(f"{path}: meta must be a 0-d str array holding JSON")
        text = meta_array.item()
        self.meta = SubmissionMeta.from_json(
            text.decode("utf-8") if isinstance(text, bytes) else text, str(path)
        )
        if self._scenario_id.ndim != 1:
            raise SubmissionError(f"{path}: scenario_id has shape {self._scenario_id.shape}, expected (N,)")
        self.num_agents = len(self._scenario_id)
        for name in ("track_id", "trajectories", "probabilities"):
            shape = self._members[name].shape
            if not shape or shape[0] != self.num_agents:
                raise SubmissionError(
                    f"{path}: {name} has shape {shape} but scenario_id has {self.num_agents} agents"
                )

    def keys(self) -> tuple[StrArray, np.ndarray]:
        return self._scenario_id, self._track_id

    def iter_batches(self, batch_size: int) -> Iterator[Submission]:
        streams = zip(
            self._members["trajectories"].iter_rows(batch_size),
            self._members["probabilities"].iter_rows(batch_size),
        )
        start = 0
        try:
            for traj, prob in streams:
                count = len(traj)
                yield Submission(
                    scenario_id=self._scenario_id[start : start + count],
                    track_id=self._track_id[start : start + count],
                    trajectories=traj,
                    probabilities=prob,
                    meta=self.meta,
                )
                start += count
        except ValueError as exc:
            raise SubmissionError(f"{self.path}: {exc}") from exc


def _arrow_to_numpy(array: pa.Array, source: str, name: str) -> np.ndarray:
    """A list-typed column (nested fixed-size or variable lists) as an (n, d1, d2, ...) array."""
    import pyarrow as pa
    import pyarrow.compute as pc

    n = len(array)
    dims: list[int] = []
    current = array
    while (
        pa.types.is_fixed_size_list(current.type)
        or pa.types.is_list(current.type)
        or pa.types.is_large_list(current.type)
    ):
        if current.null_count:
            raise SubmissionError(f"{source}: {name} has {current.null_count} null entries")
        if pa.types.is_fixed_size_list(current.type):
            size = current.type.list_size
        else:
            lengths = pc.list_value_length(current).to_numpy(zero_copy_only=False)
            size = int(lengths[0]) if len(lengths) else 0
            if (lengths != size).any():
                raise SubmissionError(
                    f"{source}: {name} has lists of unequal lengths ({sorted(set(lengths.tolist()))[:5]})"
                )
        dims.append(size)
        current = current.flatten()
    if current.null_count:
        raise SubmissionError(f"{source}: {name} has {current.null_count} null values")
    values = current.to_numpy(zero_copy_only=False)
    return values.reshape((n, *dims))


def _check_flat_layout(layout: str | None, values_per_agent: int, source: str) -> None:
    """Refuse flat trajectories whose order is not declared as ``FLAT_LAYOUT``.

    A flat list of K * 80 * 2 values per agent reads the same whether it holds x0, y0, x1, y1, ...
    or all x then all y: nothing in the data tells the two apart, and the wrong guess scores
    kilometres of error without a warning. So the order must be declared.
    """
    if layout == FLAT_LAYOUT:
        return
    key = PARQUET_LAYOUT_KEY.decode()
    if layout is not None:
        raise SubmissionError(
            f"{source}: trajectories layout {layout!r} is not supported; flat trajectories are read only in the "
            f"order {FLAT_LAYOUT!r} (x0, y0, x1, y1, ... for each mode in turn): reorder them, or write nested "
            "lists of shape (6, 80, 2)"
        )
    raise SubmissionError(
        f"{source}: trajectories is a flat list of {values_per_agent} values per agent, whose order cannot be "
        "told from the data. Write nested lists of shape (6, 80, 2) per agent (modes, future steps, x/y), e.g. "
        "pa.array(trajectories.reshape(N, 6, 80, 2).tolist()) or Submission.write(); or keep the flat list in "
        f"the order x0, y0, x1, y1, ... mode by mode and declare it with the parquet schema metadata "
        f"{key}={FLAT_LAYOUT!r} (docs/submission_format.md)"
    )


def _parquet_to_batch(
    table: pa.Table, meta: SubmissionMeta, source: str, layout: str | None = None
) -> Submission:
    import pyarrow as pa

    sid_col = table.column("scenario_id").combine_chunks()
    if not (pa.types.is_string(sid_col.type) or pa.types.is_large_string(sid_col.type)):
        raise SubmissionError(f"{source}: scenario_id has type {sid_col.type}, expected string")
    tid_col = table.column("track_id").combine_chunks()
    traj = _arrow_to_numpy(table.column("trajectories").combine_chunks(), source, "trajectories")
    if traj.ndim == 2 and traj.shape[1] % (FUTURE_STEPS * 2) == 0:
        _check_flat_layout(layout, traj.shape[1], source)
        traj = traj.reshape(len(traj), -1, FUTURE_STEPS, 2)  # a flat list of K * 80 * 2 values, declared
    return Submission(
        scenario_id=np.asarray(sid_col.to_numpy(zero_copy_only=False)).astype(str),
        track_id=tid_col.to_numpy(zero_copy_only=False),
        trajectories=traj,
        probabilities=_arrow_to_numpy(
            table.column("probabilities").combine_chunks(), source, "probabilities"
        ),
        meta=meta,
    )


class _ParquetShard(_Shard):
    def __init__(self, path: Path) -> None:
        import pyarrow.parquet as pq

        self.path = path
        self.source = str(path)
        try:
            self._file = pq.ParquetFile(path)
        except Exception as exc:  # pyarrow raises several unrelated types for unreadable files
            raise SubmissionError(f"{path}: not a readable parquet file ({exc})") from exc
        schema = self._file.schema_arrow
        missing = [n for n in ARRAY_NAMES if n not in schema.names]
        if missing:
            raise SubmissionError(f"{path}: lacks the columns {', '.join(missing)} (has {schema.names})")
        raw = (schema.metadata or {}).get(PARQUET_META_KEY)
        if raw is None:
            raise SubmissionError(
                f"{path}: parquet schema metadata lacks the {PARQUET_META_KEY.decode()} JSON meta"
            )
        self.meta = SubmissionMeta.from_json(raw.decode("utf-8"), str(path))
        layout = (schema.metadata or {}).get(PARQUET_LAYOUT_KEY)
        self.layout = None if layout is None else layout.decode("utf-8", errors="replace")
        self.num_agents = self._file.metadata.num_rows

    def keys(self) -> tuple[StrArray, np.ndarray]:
        table = self._file.read(columns=["scenario_id", "track_id"])
        batch = _parquet_to_batch_keys(table, self.source)
        return batch

    def iter_batches(self, batch_size: int) -> Iterator[Submission]:
        import pyarrow as pa

        for record_batch in self._file.iter_batches(batch_size=batch_size, columns=list(ARRAY_NAMES)):
            yield _parquet_to_batch(
                pa.Table.from_batches([record_batch]), self.meta, self.source, self.layout
            )


def _parquet_to_batch_keys(table: pa.Table, source: str) -> tuple[StrArray, np.ndarray]:
    import pyarrow as pa

    sid_col = table.column("scenario_id").combine_chunks()
    if not (pa.types.is_string(sid_col.type) or pa.types.is_large_string(sid_col.type)):
        raise SubmissionError(f"{source}: scenario_id has type {sid_col.type}, expected string")
    sid = np.asarray(sid_col.to_numpy(zero_copy_only=False)).astype(str)
    return sid, table.column("track_id").combine_chunks().to_numpy(zero_copy_only=False)


class SubmissionReader:
    """A submission on disk (one file, a folder of part files, or a list of files) or in memory.

    Opening reads only the metas and array headers. ``keys`` reads the (small) key arrays of every
    shard; ``iter_batches`` streams the predictions in batches of agents, so memory stays bounded
    whatever the submission's size.

    Attributes:
        source: readable name of the submission (its path).
        meta: the meta, identical in every shard.
        num_agents: total agents over all shards.
        in_memory: whether every shard is an in-memory ``Submission`` (files must hold float32).
    """

    def __init__(self, shards: Sequence[_Shard], source: str) -> None:
        if not shards:
            raise SubmissionError(f"{source}: no submission files (*.npz or *.parquet) found")
        self.shards = tuple(shards)
        self.source = source
        self.meta = self.shards[0].meta
        for shard in self.shards[1:]:
            if shard.meta != self.meta:
                raise SubmissionError(
                    f"{shard.source}: meta {shard.meta.to_json()} differs from that of "
                    f"{self.shards[0].source} "
                    f"({self.meta.to_json()}); every shard of a submission carries the same meta"
                )
        self.num_agents = sum(s.num_agents for s in self.shards)
        self.in_memory = all(isinstance(s, _MemoryShard) for s in self.shards)

    def keys(self) -> tuple[StrArray, np.ndarray]:
        """(scenario_id (N,), track_id (N,)) of every agent, shards in order."""
        parts = [shard.keys() for shard in self.shards]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def iter_batches(self, batch_size: int = DEFAULT_BATCH_AGENTS) -> Iterator[tuple[str, Submission]]:
        """Yield (shard source, batch) with at most ``batch_size`` agents per batch."""
        for shard in self.shards:
            for batch in shard.iter_batches(batch_size):
                yield shard.source, batch

    def read(self) -> Submission:
        """All agents in memory (concatenated shards)."""
        batches = [batch for _, batch in self.iter_batches(max(self.num_agents, 1))]
        if len(batches) == 1:
            return batches[0]
        if not batches:
            return Submission(
                np.zeros(0, dtype=str),
                np.zeros(0, dtype=np.int64),
                np.zeros((0, NUM_MODES, FUTURE_STEPS, 2), dtype=np.float32),
                np.zeros((0, NUM_MODES), dtype=np.float32),
                self.meta,
            )
        return Submission(
            scenario_id=np.concatenate([b.scenario_id for b in batches]),
            track_id=np.concatenate([b.track_id for b in batches]),
            trajectories=np.concatenate([b.trajectories for b in batches]),
            probabilities=np.concatenate([b.probabilities for b in batches]),
            meta=self.meta,
        )


SubmissionLike = Submission | SubmissionReader | str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


def _open_file(path: Path) -> _Shard:
    if path.suffix == ".npz":
        return _NpzShard(path)
    if path.suffix == ".parquet":
        return _ParquetShard(path)
    raise SubmissionError(f"{path}: unknown submission file type {path.suffix!r}; expected .npz or .parquet")


def open_submission(source: SubmissionLike) -> SubmissionReader:
    """Open a submission for streaming.

    Args:
        source: a ``Submission``; a ``.npz`` or ``.parquet`` file; a folder of ``*.npz`` or
            ``*.parquet`` part files (read in name order); or a sequence of such files.

    Raises:
        SubmissionError: unreadable files, missing arrays or meta, or shards whose metas differ.
    """
    if isinstance(source, SubmissionReader):
        return source
    if isinstance(source, Submission):
        return SubmissionReader([_MemoryShard(source, "<in-memory submission>")], "<in-memory submission>")
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if path.is_dir():
            files = sorted(path.glob("*.npz"))
            parquet = sorted(path.glob("*.parquet"))
            if files and parquet:
                raise SubmissionError(f"{path}: mixes .npz and .parquet files; a submission uses one format")
            return SubmissionReader([_open_file(f) for f in files or parquet], str(path))
        if not path.exists():
            raise SubmissionError(f"{path}: no such submission file or folder")
        return SubmissionReader([_open_file(path)], str(path))
    paths = [Path(p) for p in source]
    for path in paths:
        if not path.is_file():
            raise SubmissionError(f"{path}: no such submission file")
    return SubmissionReader([_open_file(p) for p in paths], ", ".join(str(p) for p in paths) or "<no files>")
