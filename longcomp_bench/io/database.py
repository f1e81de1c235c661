"""ScenarioNet databases on disk: lazy reading, atomic deterministic writing, merging.

Layout (ScenarioNet's): a folder with one pickled SD dict per scenario
(``sd_{dataset}_{version}_{id}.pkl``, or legacy ``0.pkl``, ``1.pkl``), ``dataset_summary.pkl``
(``{file_name: metadata}``) and ``dataset_mapping.pkl`` (``{file_name: relative_dir}``, ``""``
for the same folder). A scenario's path is ``folder / mapping[file] / file``.

How ``read_database`` finds the scenarios of a folder:
    1. A folder with a summary and/or a mapping is one database: its scenarios are the keys
       of the summary (in that order; the mapping, ``{f: ""}`` when absent, says where each
       lives) or, without a summary, the keys of the mapping. Nothing else in it is scanned.
    2. A folder with neither is scanned: its own scenario files first (numeric order when
       every name is a number, else by name, as MetaDrive does), then each sub-folder in
       name order, recursively by the same two rules. Hidden entries are skipped.
    3. A path to a single scenario file is a database of that one scenario.

An unfinished output of a sharded job is refused, never read in part: a folder holding
``longcomp_incomplete.json`` (written by ``convert_womd`` when it starts, removed once its root
summary is written), or a folder without a summary whose sub-folders carry a job's done marker
(``longcomp_done.json``; a job killed before its root summary). The message says how to resume.

Writing: ``write_database`` pickles each SD dict as built (``scenarionet.scenario_to_sd`` builds
it canonical, so plain pickling is deterministic; ``dumps_sd`` gives the same bytes for any
other object by rebuilding it first), with ``pickle_canonical``, which pickles numpy arrays
without numpy's per-array module import. Each file is renamed into place at once; all of them
are flushed to disk in one pass before the mapping and summary are written.
"""

from __future__ import annotations

import copyreg
import hashlib
import io
import json
import os
import pickle
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, overload

import numpy as np
from tqdm.auto import tqdm

from longcomp_bench.core.hashing import sha256_file
from longcomp_bench.errors import ManifestError, ScenarioFormatError
from longcomp_bench.io.atomic import atomic_write_bytes, fsync_files
from longcomp_bench.io.objects import relaxed_gc
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.io.scenarionet import (
    PICKLE_PROTOCOL,
    check_sd,
    scenario_to_sd,
    sd_filename,
    sd_to_scenario,
)
from longcomp_bench.io.validate import validate_scenario

__all__ = [
    "INCOMPLETE_MARKER",
    "MAPPING_FILE",
    "SHARD_DONE_MARKER",
    "SUMMARY_FILE",
    "ScenarioDatabase",
    "database_fingerprint",
    "dumps_sd",
    "is_scenario_file",
    "load_sd",
    "merge_databases",
    "pickle_canonical",
    "read_database",
    "summary_entry",
    "write_database",
]

SUMMARY_FILE: Final = "dataset_summary.pkl"
MAPPING_FILE: Final = "dataset_mapping.pkl"
# Written by a sharded job (``convert womd``) at the start, removed once its root summary is written.
INCOMPLETE_MARKER: Final = "longcomp_incomplete.json"
# Written last into each finished sub-database of a sharded job.
SHARD_DONE_MARKER: Final = "longcomp_done.json"
_MISSING_SHOWN: Final = 10  # missing scenario ids named in an error
_UNPICKLE_ERRORS: Final = (
    pickle.UnpicklingError,
    EOFError,
    AttributeError,
    ImportError,
    IndexError,
    KeyError,
    TypeError,
    ValueError,
    MemoryError,
)


def is_scenario_file(name: str) -> bool:
    """ScenarioNet's rule: ``*.pkl`` named ``sd_*`` or all digits (legacy ``0.pkl``)."""
    if not name.endswith(".pkl") or name in (SUMMARY_FILE, MAPPING_FILE):
        return False
    stem = name[: -len(".pkl")]
    return stem.startswith("sd_") or (stem.isdigit() and stem.isascii())


def _unpickle(path: Path, what: str) -> Any:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ScenarioFormatError(f"{path}: cannot read {what}: {exc}") from exc
    try:
        return pickle.loads(data)
    except _UNPICKLE_ERRORS as exc:
        raise ScenarioFormatError(f"{path}: cannot unpickle {what}: {type(exc).__name__}: {exc}") from exc


def load_sd(path: str | os.PathLike[str]) -> dict:
    """The raw SD dict stored in a scenario file.

    Raises:
        ScenarioFormatError: unreadable, not a pickle, or not a dict with ``tracks``.
    """
    path = Path(path)
    sd = _unpickle(path, "scenario file")
    if not isinstance(sd, dict):
        raise ScenarioFormatError(f"{path}: expected a scenario dict, got {type(sd).__name__}")
    if "tracks" not in sd:
        raise ScenarioFormatError(f"{path}: field tracks: missing")
    return sd


def _canonical(value: Any, dtypes: dict[np.dtype, np.dtype]) -> Any:
    """A rebuilt copy of ``value`` whose object sharing depends only on its values.

    Pickle's memo refers back to objects already written *by identity*, so the bytes of two
    equal objects differ when their parts are shared differently (an unpickled dict shares
    strings and dtype instances that a freshly built one does not). Rebuilding every
    container, interning every string, giving every array a fresh view and all arrays of one
    dtype a single dtype instance removes that dependence while keeping the memo's savings.
    Scalar subclasses (``np.float64``, ``np.str_``) become plain Python scalars.
    """
    kind = type(value)
    if kind is str:
        return sys.intern(value)
    if kind is dict:
        return {
            sys.intern(k) if type(k) is str else _canonical(k, dtypes): _canonical(v, dtypes)
            for k, v in value.items()
        }
    if kind is list:
        return [_canonical(v, dtypes) for v in value]
    if kind is float or kind is int or kind is bool or value is None:
        return value
    if kind is np.ndarray:
        if value.dtype.hasobject:
            raise ScenarioFormatError("object arrays cannot be written to a scenario file")
        if not value.flags.c_contiguous:
            value = np.ascontiguousarray(value)
        return value.view(dtypes.setdefault(value.dtype, value.dtype))
    # Subclasses and numpy scalars: normalise to the plain type, then as above.
    if isinstance(value, str):
        return sys.intern(str(value))
    if isinstance(value, bool):
        return bool(value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, dict):
        return _canonical(dict(value), dtypes)
    if isinstance(value, list):
        return _canonical(list(value), dtypes)
    if isinstance(value, tuple):
        return tuple(_canonical(v, dtypes) for v in value)
    if isinstance(value, np.ndarray):
        return _canonical(np.asarray(value), dtypes)
    if isinstance(value, np.generic):
        return _canonical(value.item(), dtypes)
    raise ScenarioFormatError(f"values of type {type(value).__name__} cannot be written to a scenario file")


# What ``ndarray.__reduce__`` returns, taken from numpy itself: the reconstructor and the dummy
# type code, and the state layout version.
_REDUCED: Any = np.zeros(0).__reduce__()
_RECONSTRUCT, (_, _, _DUMMY_TYPECODE), (_ARRAY_STATE_VERSION, *_) = _REDUCED


def _reduce_array(array: np.ndarray) -> Any:
    """``ndarray.__reduce__`` for C-ordered numeric arrays, built without its per-call import.

    The tuple equals numpy's own, part for part (fresh tuples where numpy builds fresh ones, the
    same shared objects where it shares), so the pickle bytes are the same; every other array
    goes to numpy's reducer.
    """
    flags = array.flags
    if (
        type(array) is np.ndarray
        and flags.c_contiguous
        and not array.dtype.hasobject
        and (array.ndim < 2 or not flags.f_contiguous)
    ):
        zero = 0
        return (
            _RECONSTRUCT,
            (np.ndarray, (zero,), _DUMMY_TYPECODE),
            (_ARRAY_STATE_VERSION, array.shape, array.dtype, False, array.tobytes()),
        )
    return array.__reduce_ex__(PICKLE_PROTOCOL)


_DISPATCH: Final = {**copyreg.dispatch_table, np.ndarray: _reduce_array}


def pickle_canonical(obj: Any) -> bytes:
    """``pickle.dumps(obj, protocol=PICKLE_PROTOCOL)``, the same bytes, with arrays pickled faster.

    For an object that is already canonical (``scenarionet.scenario_to_sd`` output; see
    ``dumps_sd``) this is the deterministic pickle without ``dumps_sd``'s rebuild.
    """
    buffer = io.BytesIO()
    pickler = pickle.Pickler(buffer, protocol=PICKLE_PROTOCOL)
    pickler.dispatch_table = _DISPATCH
    pickler.dump(obj)
    return buffer.getvalue()


def dumps_sd(obj: Any) -> bytes:
    """Pickle bytes (protocol ``PICKLE_PROTOCOL``) that depend only on the values of ``obj``.

    Raises:
        ScenarioFormatError: ``obj`` holds something other than dict, list, tuple, str, int,
            float, bool, None, numeric ndarrays and numpy scalars.
    """
    return pickle_canonical(_canonical(obj, {}))


def summary_entry(metadata: Any) -> Any:
    """A deep copy of SD ``metadata`` with ndarrays turned into lists, as ScenarioNet's summary."""
    if isinstance(metadata, np.ndarray):
        return metadata.tolist()
    if isinstance(metadata, dict):
        return {k: summary_entry(v) for k, v in metadata.items()}
    if isinstance(metadata, list):
        return [summary_entry(v) for v in metadata]
    if isinstance(metadata, tuple):
        return tuple(summary_entry(v) for v in metadata)
    if isinstance(metadata, (set, frozenset)):
        return tuple(summary_entry(v) for v in metadata)
    return metadata


# --------------------------------------------------------------------------------------------
# reading


@dataclass(frozen=True)
class _Entry:
    file_name: str
    path: Path
    summary: dict | None  # the summary's metadata; None when the database has no summary


def _read_index(folder: Path) -> list[_Entry]:
    """Entries of a folder that holds a summary and/or a mapping (rule 1)."""
    summary_path, mapping_path = folder / SUMMARY_FILE, folder / MAPPING_FILE
    summary = _unpickle(summary_path, "dataset summary") if summary_path.is_file() else None
    mapping = _unpickle(mapping_path, "dataset mapping") if mapping_path.is_file() else None
    if summary is not None and not isinstance(summary, dict):
        raise ScenarioFormatError(f"{summary_path}: expected a dict, got {type(summary).__name__}")
    if mapping is not None and not isinstance(mapping, dict):
        raise ScenarioFormatError(f"{mapping_path}: expected a dict, got {type(mapping).__name__}")
    if not mapping:
        mapping = {name: "" for name in (summary or {})}
    names = list(summary) if summary is not None else list(mapping)
    entries = []
    for name in names:
        if not isinstance(name, str) or not is_scenario_file(name):
            where = summary_path if summary is not None else mapping_path
            raise ScenarioFormatError(f"{where}: entry {name!r} is not a scenario file name")
        if name not in mapping:
            raise ScenarioFormatError(f"{mapping_path}: no entry for {name!r}, which the summary lists")
        rel = mapping[name]
        if not isinstance(rel, str):
            raise ScenarioFormatError(
                f"{mapping_path}: entry {name!r} maps to {rel!r}, expected a folder str"
            )
        meta = summary.get(name) if summary is not None else None
        if meta is not None and not isinstance(meta, dict):
            raise ScenarioFormatError(
                f"{summary_path}: entry {name!r} is a {type(meta).__name__}, expected a dict"
            )
        entries.append(_Entry(name, folder / rel / name, meta))
    return entries


def _unfinished(folder: Path, done: int, total: int, job: dict | None = None) -> ScenarioFormatError:
    """The error for a sharded job's output that was interrupted before its root summary."""
    job = job or {}
    name = str(job.get("job", "longcomp convert womd"))
    resume = str(job.get("resume", f"run the same `{name} ... --output {folder}` command again"))
    return ScenarioFormatError(
        f"{folder}: an unfinished `{name}` output (no {SUMMARY_FILE} at its root; {done} of {total} shards "
        f"finished): it is not read in part. Resume it: {resume}"
    )


def _check_finished(folder: Path) -> None:
    """Refuse a folder a sharded job is writing or was interrupted in (see the module docstring)."""
    marker = folder / INCOMPLETE_MARKER
    if not marker.is_file():
        return
    try:
        job = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        job = {}
    job = job if isinstance(job, dict) else {}
    shards = [c for c in folder.iterdir() if c.is_dir() and not c.name.startswith(".")]
    done = sum((c / SHARD_DONE_MARKER).is_file() for c in shards)
    raise _unfinished(folder, done, int(job.get("shards", len(shards))), job)


def _sorted_scenario_files(names: list[str]) -> list[str]:
    stems = [n[: -len(".pkl")] for n in names]
    if stems and all(s.isdigit() for s in stems):
        return [n for _, n in sorted(zip((int(s) for s in stems), names))]
    return sorted(names)


def _scan(folder: Path, visited: set[Path]) -> list[_Entry]:
    real = folder.resolve()
    if real in visited:  # a symlink loop
        return []
    visited.add(real)
    _check_finished(folder)
    if (folder / SUMMARY_FILE).is_file() or (folder / MAPPING_FILE).is_file():
        return _read_index(folder)
    try:
        children = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as exc:
        raise ScenarioFormatError(f"{folder}: cannot list folder: {exc}") from exc
    visible = [c for c in children if not c.name.startswith(".")]
    shard_dirs = [c for c in visible if c.is_dir()]
    done = sum((folder / c.name / SHARD_DONE_MARKER).is_file() for c in shard_dirs)
    if done:
        # Sub-databases of a sharded job, but no root summary: the job did not finish.
        raise _unfinished(folder, done, len(shard_dirs))
    files = _sorted_scenario_files([c.name for c in visible if c.is_file() and is_scenario_file(c.name)])
    entries = [_Entry(name, folder / name, None) for name in files]
    for child in visible:
        if child.is_dir():
            entries.extend(_scan(folder / child.name, visited))
    return entries


class ScenarioDatabase(Sequence[Scenario]):
    """A lazy, indexable collection of the scenarios of a ScenarioNet database.

    ``db[i]`` reads and converts one file; nothing is cached, so memory stays bounded.
    Slicing gives another (lazy) database.
    """

    def __init__(self, root: Path, entries: Sequence[_Entry], *, validate: bool = True) -> None:
        self._root = root
        self._entries = list(entries)
        self._validate = validate
        self._ids: list[str] | None = None
        self._index: dict[str, int] | None = None

    @property
    def root(self) -> Path:
        """The folder (or file) the database was read from."""
        return self._root

    @property
    def paths(self) -> list[Path]:
        """Path of every scenario file, in database order."""
        return [e.path for e in self._entries]

    @property
    def file_names(self) -> list[str]:
        """File name of every scenario (the summary keys), in database order."""
        return [e.file_name for e in self._entries]

    @property
    def scenario_ids(self) -> list[str]:
        """Scenario id of every entry: from the summary when it has one, else read from the file."""
        if self._ids is None:
            ids = []
            for entry in self._entries:
                known = _summary_id(entry.summary)
                ids.append(known if known is not None else _file_id(entry.path))
            self._ids = ids
        return list(self._ids)

    def __len__(self) -> int:
        return len(self._entries)

    @overload
    def __getitem__(self, index: int) -> Scenario: ...

    @overload
    def __getitem__(self, index: slice) -> ScenarioDatabase: ...

    def __getitem__(self, index: int | slice) -> Scenario | ScenarioDatabase:
        if isinstance(index, slice):
            return ScenarioDatabase(self._root, self._entries[index], validate=self._validate)
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"database indices must be int or slice, not {type(index).__name__}")
        count = len(self._entries)
        position = int(index) + count if index < 0 else int(index)
        if not 0 <= position < count:
            raise IndexError(f"scenario index {index} out of range for {count} scenarios in {self._root}")
        return self._load(self._entries[position])

    def __iter__(self) -> Iterator[Scenario]:
        for entry in self._entries:
            yield self._load(entry)

    def __repr__(self) -> str:
        return f"ScenarioDatabase({str(self._root)!r}, {len(self)} scenarios)"

    def _load(self, entry: _Entry) -> Scenario:
        with relaxed_gc():
            scenario = sd_to_scenario(load_sd(entry.path), source=str(entry.path), validate=self._validate)
        expected = _summary_id(entry.summary)
        if expected is not None and scenario.scenario_id != expected:
            raise ScenarioFormatError(
                f"{entry.path}: holds scenario {scenario.scenario_id!r} but the summary lists {expected!r}"
            )
        return scenario

    def index_of(self, scenario_id: str) -> int:
        """Position of ``scenario_id``; ``KeyError`` when absent.

        Raises:
            ScenarioFormatError: the id appears in two files.
        """
        if self._index is None:
            index: dict[str, int] = {}
            ids = self.scenario_ids
            for i, sid in enumerate(ids):
                if sid in index:
                    raise ScenarioFormatError(
                        f"{self._root}: scenario {sid!r} appears in both "
                        f"{self._entries[index[sid]].path} and {self._entries[i].path}"
                    )
                index[sid] = i
            self._index = index
        if scenario_id not in self._index:
            raise KeyError(f"scenario {scenario_id!r} is not in database {self._root}")
        return self._index[scenario_id]

    def get(self, scenario_id: str) -> Scenario:
        """The scenario with id ``scenario_id``; ``KeyError`` when absent."""
        return self._load(self._entries[self.index_of(scenario_id)])

    def path_of(self, scenario_id: str) -> Path:
        """The file holding ``scenario_id`` (what a resumable job fingerprints); ``KeyError`` when absent."""
        return self._entries[self.index_of(scenario_id)].path

    def load_sd(self, index: int) -> dict:
        """The raw SD dict of entry ``index``."""
        return load_sd(self._entries[index].path)

    def summary(self, scenario_id: str) -> dict:
        """Summary metadata of ``scenario_id`` (from the summary file, else from the scenario file)."""
        entry = self._entries[self.index_of(scenario_id)]
        if entry.summary is not None:
            return entry.summary
        return summary_entry(load_sd(entry.path).get("metadata", {}))


def _summary_id(meta: dict | None) -> str | None:
    if not meta:
        return None
    value = meta.get("id", meta.get("scenario_id"))
    return None if value is None else str(value)


def _file_id(path: Path) -> str:
    sd = load_sd(path)
    value = sd.get("id", (sd.get("metadata") or {}).get("id"))
    if value is None:
        raise ScenarioFormatError(f"{path}: field id: missing")
    return str(value)


def read_database(
    path: str | os.PathLike[str], *, validate: bool = True, check_files: bool = True
) -> ScenarioDatabase:
    """Open a ScenarioNet database (see the module docstring for how folders are scanned).

    Args:
        path: database folder, a folder of databases, or one scenario file.
        validate: run ``validate_scenario`` on every scenario read.
        check_files: check now that every listed scenario file exists.

    Raises:
        ScenarioFormatError: no scenario found, unreadable summary/mapping, or a missing file.
    """
    root = Path(path)
    if root.is_file():
        if not root.name.endswith(".pkl"):
            raise ScenarioFormatError(f"{root}: not a scenario file (expected *.pkl)")
        entries = [_Entry(root.name, root, None)]
    elif root.is_dir():
        entries = _scan(root, set())
    else:
        raise ScenarioFormatError(f"{root}: no such database folder or file")
    if not entries:
        raise ScenarioFormatError(f"{root}: no scenario files found")
    if check_files:
        for entry in entries:
            if not entry.path.is_file():
                raise ScenarioFormatError(f"{entry.path}: scenario file listed in {root} does not exist")
    return ScenarioDatabase(root, entries, validate=validate)


# --------------------------------------------------------------------------------------------
# writing


_NAME_MAX_FALLBACK: Final = 255  # bytes per file name on the usual file systems
# ``atomic_write_bytes`` writes ``.<name>.<8 random characters>.tmp`` first: that name must fit too.
_TEMPORARY_NAME_EXTRA: Final = len("..") + 8 + len(".tmp")


def _name_limit(folder: Path) -> int:
    """The longest file name (bytes) a scenario file in ``folder`` can have, temporary name included."""
    try:
        name_max = int(os.pathconf(folder, "PC_NAME_MAX"))
    except (AttributeError, OSError, ValueError):
        name_max = _NAME_MAX_FALLBACK
    return name_max - _TEMPORARY_NAME_EXTRA


def _check_name_length(name: str, scenario: Scenario, limit: int, folder: Path) -> None:
    size = len(os.fsencode(name))
    if size > limit:
        sid = scenario.scenario_id
        shown = sid if len(sid) <= 40 else f"{sid[:40]}..."
        raise ScenarioFormatError(
            f"scenario {shown!r} ({len(sid)} characters): its file name {name[:48]}... is {size} bytes, over "
            f"the {limit} bytes a scenario file name can have in {folder} (the file system's limit less the "
            "temporary name of the atomic write); shorten the scenario id"
        )


def write_database(
    scenarios: Iterable[Scenario],
    path: str | os.PathLike[str],
    *,
    float_dtype: type | np.dtype = np.float64,
    progress: bool = True,
    validate: bool = True,
    durable: bool = True,
) -> Path:
    """Write ``scenarios`` as a ScenarioNet database in folder ``path``.

    Each scenario file, then the mapping, then the summary is written atomically (temporary
    file + rename), so the summary appears only once every file it lists is complete; with
    ``durable``, the scenario files are flushed to disk together (one pass once all are
    written, not one wait per file) before the mapping and summary are written and flushed.
    The same scenarios always give byte-identical files. Scenario files already in the folder
    but not written now are left alone and are not listed.

    Args:
        scenarios: the scenarios, streamed (one in memory at a time, plus its summary).
        path: output folder, created if needed.
        float_dtype: dtype of float arrays (``np.float64``: lossless).
        progress: show a tqdm bar on stderr.
        validate: run ``validate_scenario`` on each scenario first.
        durable: flush everything to disk before returning (off: faster, for scratch output).

    Returns:
        ``path`` as a ``Path``.

    Raises:
        ScenarioFormatError: an invalid scenario, two scenarios with the same file name, or a
            scenario id too long for a file name (naming the scenario).
    """
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    limit = _name_limit(root)
    summary: dict[str, dict] = {}
    mapping: dict[str, str] = {}
    with relaxed_gc():
        for scenario in tqdm(
            scenarios, desc=f"writing {root.name}", unit="scenario", disable=not progress, leave=False
        ):
            if validate:
                validate_scenario(scenario)
            name = sys.intern(sd_filename(scenario))
            _check_name_length(name, scenario, limit, root)
            if name in summary:
                raise ScenarioFormatError(f"{root / name}: two scenarios have the file name {name!r}")
            sd = scenario_to_sd(scenario, float_dtype=float_dtype)
            # scenario_to_sd builds only plain types, so the type walk is not needed.
            check_sd(sd, source=name, check_types=False)
            # The dict is canonical by construction, so plain pickling is deterministic.
            atomic_write_bytes(root / name, pickle_canonical(sd), fsync=False)
            summary[name] = summary_entry(sd["metadata"])
            mapping[name] = ""
    if durable:
        fsync_files([root / name for name in summary], [root])
    atomic_write_bytes(root / MAPPING_FILE, dumps_sd(mapping), fsync=durable)
    # Entries copied from canonical metadata under interned names: canonical as well.
    atomic_write_bytes(root / SUMMARY_FILE, pickle_canonical(summary), fsync=durable)
    if durable:
        fsync_files([], [root])
    return root


def merge_databases(root: str | os.PathLike[str], sub_dirs: Sequence[str | os.PathLike[str]]) -> None:
    """Write a root summary and mapping in ``root`` that list the scenarios of ``sub_dirs``.

    ScenarioNet's multi-worker layout: each sub-database keeps its files; the root mapping
    points into them with paths relative to ``root``. Order: ``sub_dirs`` as given, each in its
    own summary order, so the same call always writes the same bytes.

    Raises:
        ScenarioFormatError: a sub-database is unreadable, or a file name appears twice.
    """
    root_path = Path(root)
    root_path.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {}
    mapping: dict[str, str] = {}
    origin: dict[str, Path] = {}
    for sub in sub_dirs:
        sub_path = Path(sub)
        if not sub_path.is_dir():
            raise ScenarioFormatError(f"{sub_path}: sub-database folder does not exist")
        for entry in _scan(sub_path, set()):
            if entry.file_name in summary:
                raise ScenarioFormatError(
                    f"{entry.path}: file name {entry.file_name!r} is also in {origin[entry.file_name]}"
                )
            rel = Path(os.path.relpath(entry.path.parent, root_path)).as_posix()
            meta = (
                entry.summary
                if entry.summary is not None
                else summary_entry(load_sd(entry.path).get("metadata", {}))
            )
            summary[entry.file_name] = meta
            mapping[entry.file_name] = "" if rel == "." else rel
            origin[entry.file_name] = entry.path
    atomic_write_bytes(root_path / MAPPING_FILE, dumps_sd(mapping))
    atomic_write_bytes(root_path / SUMMARY_FILE, dumps_sd(summary))
    fsync_files([], [root_path])


def _file_sha256(path: Path) -> str:
    try:
        return sha256_file(path)
    except OSError as exc:
        raise ScenarioFormatError(f"{path}: cannot read scenario file: {exc}") from exc


def require_scenarios(source: Any, scenario_ids: Iterable[str], *, needed_by: str, hint: str = "") -> None:
    """Check that ``source`` holds every scenario in ``scenario_ids``, before any work starts on them.

    Args:
        source: a ``ScenarioDatabase`` or anything with a ``scenario_ids`` list (other sources are
            not checked here; their ``get`` is trusted to raise for an absent id).
        scenario_ids: the ids needed (repeats are fine).
        needed_by: what needs them, for the message (``"longcomp-synth closed_world/test_seen"``).
        hint: a sentence appended to the message (how to get the right database).

    Raises:
        ManifestError: naming how many scenarios are missing and the first few of them.
    """
    known = getattr(source, "scenario_ids", None)
    if known is None or callable(known):
        return
    wanted = np.unique(np.asarray(list(scenario_ids), dtype=str))
    missing = wanted[~np.isin(wanted, np.asarray(list(known), dtype=str))]
    if missing.size:
        shown = ", ".join(missing[:_MISSING_SHOWN].tolist())
        more = "" if missing.size <= _MISSING_SHOWN else f", ... ({missing.size - _MISSING_SHOWN} more)"
        where = getattr(source, "root", None) or type(source).__name__
        raise ManifestError(
            f"{missing.size} of {wanted.size} scenarios of {needed_by} are missing from database {where}: "
            f"{shown}{more}{'; ' + hint if hint else ''}"
        )


def database_fingerprint(path: str | os.PathLike[str]) -> str:
    """Hex sha256 identifying a database's content: over sorted (file name, file sha256).

    Independent of the folder layout (flat or merged sub-databases) and of the summary.
    """
    db = read_database(path, validate=False)
    pairs = sorted((entry.file_name, _file_sha256(entry.path)) for entry in db._entries)
    digest = hashlib.sha256()
    for name, file_digest in pairs:
        digest.update(f"{name}\t{file_digest}\n".encode())
    return digest.hexdigest()
