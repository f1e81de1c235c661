"""The ground-truth cache: the futures and labels of a split's agents, so evaluation never reparses scenarios.

``build_gt_cache`` reads each scenario of a manifest once, takes the focal agents' 80 future
positions in the dataset's global frame, and joins the manifest's labels (object type, Kalman
difficulty and class, ego and social contexts, split). The cache records the sha256 of the
manifest it was built from; loading it for a split with another hash fails.

File layout (``.npz``, uncompressed, no pickles): one array per ``GroundTruth`` field and a
``meta`` JSON string (format_version, manifest_sha256, setting, dataset, version, extra).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from longcomp_bench.core.shards import Fingerprint, marker_path, run_shard
from longcomp_bench.errors import ManifestError
from longcomp_bench.evaluation.constants import (
    COMPOSITION_SEPARATOR,
    FUTURE_STEPS,
    GT_FORMAT_VERSION,
    SPLIT_NAMES,
)
from longcomp_bench.evaluation.keys import AgentIndex, describe_agents, encode_labels, key_digest
from longcomp_bench.evaluation.npzio import NpyMember, write_npz
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.typing import BoolArray, Float64Array, Int64Array, StrArray

if TYPE_CHECKING:
    import pyarrow as pa

    from longcomp_bench.parallel import Executor

MANIFEST_COLUMNS: Final = (
    "scenario_id",
    "track_id",
    "object_type",
    "split",
    "c_e",
    "c_s",
    "kalman_2s",
    "kalman_4s",
    "kalman_6s",
    "kalman_mean",
    "difficulty_class",
)
_STR_FIELDS: Final = ("scenario_id", "object_type", "split", "c_e", "c_s", "difficulty_class")
# Few distinct values: stored dictionary-encoded (``name.codes`` int32 + ``name.names``), which keeps the
# cache compact and gives the evaluator integer group codes without sorting strings.
LABEL_FIELDS: Final = ("object_type", "split", "c_e", "c_s", "difficulty_class")
SCENARIOS_PER_SHARD: Final = 256  # scenarios per parallel extraction task
# Version of the extraction shards of a work folder; bump it when the same inputs would give other parts.
GT_SHARD_FORMAT: Final = 2


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Futures and labels of ``N`` agents, in manifest order.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track ids.
        object_type: (N,) ``VEHICLE`` / ``PEDESTRIAN`` / ``CYCLIST``.
        split: (N,) split of each agent (``test_seen``, ``test_unseen``, ...).
        c_e: (N,) ego context labels, e.g. ``VEHICLE/7``.
        c_s: (N,) social context labels.
        kalman: (N, 3) float64 Kalman difficulty in metres at 2, 4 and 6 s; -1 where undefined.
        kalman_mean: (N,) float64 mean of the valid horizons; -1 when none.
        difficulty_class: (N,) ``easy`` / ``medium`` / ``hard`` / ``none``.
        future: (N, 80, 2) float64 x/y in metres, global frame, future steps 1..80; 0 where invalid.
        future_valid: (N, 80) validity of each future step.
        manifest_sha256: hex sha256 of the manifest the cache was built from.
        setting: setting name (``closed_world`` / ``open_world``), "" when unknown.
        dataset: dataset name; version: dataset version.
        extra: further JSON-serialisable facts (e.g. the database fingerprint).
    """

    scenario_id: StrArray
    track_id: Int64Array
    object_type: StrArray
    split: StrArray
    c_e: StrArray
    c_s: StrArray
    kalman: Float64Array
    kalman_mean: Float64Array
    difficulty_class: StrArray
    future: Float64Array
    future_valid: BoolArray
    manifest_sha256: str
    setting: str = ""
    dataset: str = ""
    version: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.scenario_id)
        expected = {
            "track_id": (n,),
            "object_type": (n,),
            "split": (n,),
            "c_e": (n,),
            "c_s": (n,),
            "kalman": (n, 3),
            "kalman_mean": (n,),
            "difficulty_class": (n,),
            "future": (n, FUTURE_STEPS, 2),
            "future_valid": (n, FUTURE_STEPS),
        }
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ManifestError(f"ground truth {name} has shape {got}, expected {shape}")
        if self.future_valid.dtype != np.bool_:
            raise ManifestError(
                f"ground truth future_valid has dtype {self.future_valid.dtype}, expected bool"
            )

    def __len__(self) -> int:
        return len(self.scenario_id)

    @cached_property
    def index(self) -> AgentIndex:
        """Row lookup by (scenario_id, track_id)."""
        try:
            return AgentIndex(self.scenario_id, self.track_id)
        except ValueError as exc:
            raise ManifestError(f"ground truth ({self.manifest_sha256[:16]}...): {exc}") from exc

    @cached_property
    def has_future(self) -> BoolArray:
        """(N,) whether an agent has at least one valid future step (others are excluded and counted)."""
        return np.asarray(self.future_valid.any(axis=1))

    @cached_property
    def _codes_cache(self) -> dict[str, tuple[StrArray, np.ndarray]]:
        return {}

    def codes(self, name: str) -> tuple[StrArray, np.ndarray]:
        """Dictionary encoding of a label field: (sorted distinct values (G,), (N,) int codes into them)."""
        cache = self._codes_cache
        if name not in cache:
            cache[name] = encode_labels(np.asarray(getattr(self, name)).astype(str, copy=False))
        return cache[name]

    def composition_codes(self) -> tuple[StrArray, np.ndarray]:
        """Dictionary encoding of the compositions ``f"{c_e}|{c_s}"``, ordered by (c_e, c_s)."""
        cache = self._codes_cache
        if "composition" not in cache:
            e_names, e_codes = self.codes("c_e")
            s_names, s_codes = self.codes("c_s")
            pair = e_codes * max(len(s_names), 1) + s_codes
            present, inverse = encode_labels(pair)
            e_part, s_part = e_names[present // max(len(s_names), 1)], s_names[present % max(len(s_names), 1)]
            names = np.char.add(np.char.add(e_part.astype(str), COMPOSITION_SEPARATOR), s_part.astype(str))
            cache["composition"] = (names, inverse)
        return cache["composition"]

    @cached_property
    def digest(self) -> str:
        """sha256 over the ordered agent keys; two evaluators merge only over the same ground truth."""
        return f"{self.manifest_sha256}:{key_digest(self.scenario_id, self.track_id)}"

    @cached_property
    def _split_names(self) -> tuple[str, ...]:
        present = set(self.codes("split")[0].tolist())
        ordered = [s for s in SPLIT_NAMES if s in present]
        return tuple(ordered + sorted(present - set(ordered)))

    def splits(self) -> tuple[str, ...]:
        """Splits present, the standard ones first in pipeline order (computed once)."""
        return self._split_names

    def take(self, rows: np.ndarray) -> GroundTruth:
        """A new ground truth with the given rows (indices or boolean mask)."""
        return GroundTruth(
            **{name: getattr(self, name)[rows] for name in _ARRAY_FIELDS},
            manifest_sha256=self.manifest_sha256,
            setting=self.setting,
            dataset=self.dataset,
            version=self.version,
            extra=dict(self.extra),
        )

    def for_split(self, split: str) -> GroundTruth:
        """The agents of one split; ``ManifestError`` when it has none."""
        mask = self.split == split
        if not mask.any():
            raise ManifestError(
                f"ground truth has no agents of split {split!r} (has {', '.join(self.splits())})"
            )
        return self.take(mask)

    def check_manifest(self, manifest_sha256: str, source: str = "ground truth") -> None:
        """Raise ``ManifestError`` unless the cache was built from the manifest with this hash."""
        if self.manifest_sha256 != manifest_sha256:
            raise ManifestError(
                f"{source} was built from manifest {self.manifest_sha256[:16]}..., not from this split's "
                f"manifest {manifest_sha256[:16]}...; rebuild it with `longcomp gt-cache`"
            )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the cache atomically as an uncompressed ``.npz``; returns the path."""
        target = Path(path)
        meta = {
            "format_version": GT_FORMAT_VERSION,
            "manifest_sha256": self.manifest_sha256,
            "setting": self.setting,
            "dataset": self.dataset,
            "version": self.version,
            "extra": self.extra,
        }
        arrays = {name: getattr(self, name) for name in _ARRAY_FIELDS if name not in LABEL_FIELDS}
        arrays["scenario_id"] = np.asarray(self.scenario_id).astype(str)
        for name in LABEL_FIELDS:
            names, codes = self.codes(name)
            arrays[f"{name}.names"] = names
            arrays[f"{name}.codes"] = codes.astype(np.int32)
        arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
        with atomic_path(target) as tmp, open(tmp, "wb") as fh:
            write_npz(fh, arrays)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str], expected_sha256: str | None = None) -> GroundTruth:
        """Read a cache written by ``save``.

        Args:
            path: the ``.npz`` file.
            expected_sha256: the split's manifest hash; a cache built from another manifest is refused.

        Raises:
            ManifestError: unreadable or incomplete file, or a manifest hash that differs.
        """
        source = Path(path)
        try:
            with zipfile.ZipFile(source) as zf:
                names = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
            stored = [n for n in _ARRAY_FIELDS if n not in LABEL_FIELDS]
            stored += [f"{n}.{part}" for n in LABEL_FIELDS for part in ("names", "codes")]
            missing = [n for n in (*stored, "meta") if n not in names]
            if missing:
                raise ManifestError(f"{source}: not a ground-truth cache, lacks {', '.join(missing)}")
            arrays = {name: NpyMember(source, name).read() for name in stored}
            meta = json.loads(str(NpyMember(source, "meta").read().item()))
            encoded = {}
            for name in LABEL_FIELDS:
                label_names, codes = arrays.pop(f"{name}.names"), arrays.pop(f"{name}.codes").astype(np.int64)
                if len(codes) and (codes.min() < 0 or codes.max() >= len(label_names)):
                    raise ManifestError(f"{source}: {name}.codes point outside {name}.names")
                arrays[name] = label_names[codes]
                encoded[name] = (label_names, codes)
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise ManifestError(f"{source}: not a readable ground-truth cache ({exc})") from exc
        if meta.get("format_version") != GT_FORMAT_VERSION:
            raise ManifestError(
                f"{source}: ground-truth format_version {meta.get('format_version')} "
                f"is not {GT_FORMAT_VERSION}"
            )
        try:
            gt = cls(
                **arrays,
                manifest_sha256=str(meta["manifest_sha256"]),
                setting=str(meta.get("setting", "")),
                dataset=str(meta.get("dataset", "")),
                version=str(meta.get("version", "")),
                extra=dict(meta.get("extra", {})),
            )
        except ManifestError as exc:
            raise ManifestError(f"{source}: {exc}") from exc
        gt._codes_cache.update(encoded)
        if expected_sha256 is not None:
            gt.check_manifest(expected_sha256, source=f"ground-truth cache {source}")
        return gt


_ARRAY_FIELDS: Final = (
    "scenario_id",
    "track_id",
    "object_type",
    "split",
    "c_e",
    "c_s",
    "kalman",
    "kalman_mean",
    "difficulty_class",
    "future",
    "future_valid",
)


def save_gt(gt: GroundTruth, path: str | os.PathLike[str]) -> Path:
    """Write ``gt`` to ``path`` (see ``GroundTruth.save``)."""
    return gt.save(path)


def load_gt(path: str | os.PathLike[str], expected_sha256: str | None = None) -> GroundTruth:
    """Read a ground-truth cache (see ``GroundTruth.load``)."""
    return GroundTruth.load(path, expected_sha256)


def manifest_column_arrays(manifest: pa.Table, source: str = "manifest") -> dict[str, np.ndarray]:
    """The manifest's columns as numpy arrays: str columns as str, ``track_id`` int64, Kalman float64.

    Raises:
        ManifestError: a column is missing, or an agent key repeats.
    """
    missing = [c for c in MANIFEST_COLUMNS if c not in manifest.column_names]
    if missing:
        raise ManifestError(f"{source} lacks the columns {', '.join(missing)} (has {manifest.column_names})")
    out: dict[str, np.ndarray] = {}
    for name in MANIFEST_COLUMNS:
        values = manifest.column(name).to_numpy(zero_copy_only=False)
        if name in _STR_FIELDS:
            out[name] = np.asarray(values).astype(str)
        elif name == "track_id":
            out[name] = np.asarray(values, dtype=np.int64)
        else:
            out[name] = np.asarray(values, dtype=np.float64)
    try:
        AgentIndex(out["scenario_id"], out["track_id"])
    except ValueError as exc:
        raise ManifestError(f"{source}: {exc}") from exc
    return out


def extract_futures(
    scenario: Scenario, track_ids: Int64Array, future_steps: int = FUTURE_STEPS
) -> tuple[Float64Array, BoolArray, StrArray]:
    """The future positions of some tracks of a scenario.

    Args:
        scenario: the scenario (a 91-step window for WOMD-like data).
        track_ids: (M,) int64 track identities to extract.
        future_steps: steps after the current one (80); a shorter log is padded as invalid.

    Returns:
        future: (M, future_steps, 2) float64 x/y in metres, 0 at invalid steps.
        valid: (M, future_steps) validity.
        object_types: (M,) the tracks' object types.

    Raises:
        ManifestError: a track is not in the scenario.
    """
    ids = scenario.tracks.int_ids()
    order = np.argsort(ids, kind="stable")
    pos = np.minimum(np.searchsorted(ids[order], track_ids), max(len(ids) - 1, 0))
    found = (ids[order][pos] == track_ids) if len(ids) else np.zeros(len(track_ids), dtype=bool)
    if not found.all():
        absent = np.asarray(track_ids)[~found]
        raise ManifestError(
            f"scenario {scenario.scenario_id}: {len(absent)} manifest agents are not tracks of it, "
            f"e.g. track ids {absent[:5].tolist()}"
        )
    rows = order[pos]
    start = scenario.current_time_index + 1
    stop = min(start + future_steps, scenario.num_steps)
    available = max(stop - start, 0)
    future = np.zeros((len(rows), future_steps, 2), dtype=np.float64)
    valid = np.zeros((len(rows), future_steps), dtype=bool)
    if available:
        future[:, :available] = scenario.tracks.position[rows, start:stop, :2]
        valid[:, :available] = scenario.tracks.valid[rows, start:stop]
    # Values at invalid steps are meaningless (maybe NaN); zeros keep the metric kernel finite.
    future[~valid] = 0.0
    if not np.isfinite(future).all():
        bad = ~np.isfinite(future).all(axis=(1, 2))
        raise ManifestError(
            f"scenario {scenario.scenario_id}: non-finite future positions at valid steps for track ids "
            f"{np.asarray(track_ids)[bad][:5].tolist()}"
        )
    return future, valid, scenario.tracks.object_types[rows].astype(str)


class _ScenarioLookup:
    """Uniform ``get(scenario_id)`` over a database path, a ScenarioDatabase, a mapping or scenarios."""

    def __init__(self, db: Any) -> None:
        self.path: Path | None = None
        if isinstance(db, (str, os.PathLike)):
            from longcomp_bench.io.database import read_database

            self.path = Path(db)
            self._db: Any = read_database(self.path)
        elif isinstance(db, Mapping) or hasattr(db, "get"):
            self._db = db
        else:
            self._db = {s.scenario_id: s for s in db}

    def _absent(self, scenario_id: str) -> ManifestError:
        where = f" {self.path}" if self.path else ""
        return ManifestError(f"scenario {scenario_id} of the manifest is not in the database{where}")

    def get(self, scenario_id: str) -> Scenario:
        try:
            scenario = self._db.get(scenario_id)
        except KeyError:
            scenario = None
        if scenario is None:
            raise self._absent(scenario_id)
        return scenario

    def files(self, scenario_ids: Sequence[str]) -> list[Path] | None:
        """The files holding the scenarios, when the database is backed by files (else None)."""
        path_of = getattr(self._db, "path_of", None)
        if path_of is None:
            return None
        try:
            return [path_of(sid) for sid in scenario_ids]
        except KeyError as exc:
            raise self._absent(str(exc.args[0]) if exc.args else "?") from None


@dataclass(frozen=True)
class _ShardTask:
    """One extraction shard: its scenarios and agents, and where its part goes (None: not kept)."""

    source: Any  # a database path (opened in the worker) or a _ScenarioLookup
    scenario_ids: list[str]
    track_lists: list[np.ndarray]
    part: Path | None
    manifest_sha256: str


def _shard_fingerprint(task: _ShardTask, lookup: _ScenarioLookup) -> tuple[str, list[Scenario] | None]:
    """What a shard's part is built from: manifest, agents, and the content of its scenarios.

    A file-backed database is fingerprinted by its scenario files (streamed); other sources by
    the arrays the extraction reads, so those scenarios are loaded here (and returned for reuse).
    """
    fp = Fingerprint("gt-cache-shard", GT_SHARD_FORMAT, {"future_steps": FUTURE_STEPS})
    fp.add_text("manifest_sha256", task.manifest_sha256).add_json("scenario_ids", task.scenario_ids)
    fp.add_array("counts", np.array([len(t) for t in task.track_lists], dtype=np.int64))
    fp.add_array("track_ids", np.concatenate([np.asarray(t, dtype=np.int64) for t in task.track_lists]))
    files = lookup.files(task.scenario_ids)
    if files is not None:
        fp.add_files(files)
        return fp.hexdigest(), None
    scenarios = [lookup.get(sid) for sid in task.scenario_ids]
    for scenario in scenarios:
        tracks = scenario.tracks
        fp.add_json("steps", [scenario.current_time_index, scenario.num_steps])
        fp.add_array("ids", tracks.int_ids()).add_array("types", np.asarray(tracks.object_types).astype(str))
        fp.add_array("position", np.asarray(tracks.position[:, :, :2])).add_array("valid", tracks.valid)
    return fp.hexdigest(), scenarios


def _read_part(path: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    arrays = {name: NpyMember(path, name).read() for name in ("future", "valid", "types", "counts")}
    bounds = np.concatenate([[0], np.cumsum(arrays["counts"])])
    return [
        (arrays["future"][a:b], arrays["valid"][a:b], arrays["types"][a:b])
        for a, b in zip(bounds[:-1], bounds[1:])
    ]


def _extract_shard(task: _ShardTask) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    lookup = task.source if isinstance(task.source, _ScenarioLookup) else _ScenarioLookup(task.source)
    if task.part is None:
        return [
            extract_futures(lookup.get(sid), tracks)
            for sid, tracks in zip(task.scenario_ids, task.track_lists)
        ]
    part = task.part
    # Fingerprinted here, in the worker: hashing parallelizes with the extraction.
    fingerprint, loaded = _shard_fingerprint(task, lookup)
    results: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def build() -> dict[str, int]:
        nonlocal results
        scenarios = loaded if loaded is not None else [lookup.get(sid) for sid in task.scenario_ids]
        results = [extract_futures(s, tracks) for s, tracks in zip(scenarios, task.track_lists)]
        arrays = {
            "future": np.concatenate([r[0] for r in results]),
            "valid": np.concatenate([r[1] for r in results]),
            "types": np.concatenate([r[2] for r in results]).astype(str),
            "counts": np.array([len(r[0]) for r in results], dtype=np.int64),
        }
        with atomic_path(part) as tmp, open(tmp, "wb") as fh:
            write_npz(fh, arrays)
        return {"scenarios": len(results), "agents": int(arrays["counts"].sum())}

    marker = marker_path(part)
    run_shard(marker, fingerprint, build, outputs=[part], label=f"ground-truth part {part}")
    if results is None:
        try:
            results = _read_part(part)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            print(f"ground-truth part {part}: unreadable ({exc}); rebuilding it", file=sys.stderr, flush=True)
            marker.unlink(missing_ok=True)
            run_shard(marker, fingerprint, build, outputs=[part])
    assert results is not None
    return results


def _shard_name(
    index: int, manifest_sha256: str, scenario_ids: list[str], track_lists: list[np.ndarray]
) -> str:
    # The name pins the shard's agents, so parts of several manifests can share a work folder;
    # the marker beside it pins the content of the scenarios too.
    digest = hashlib.sha256(manifest_sha256.encode("ascii"))
    digest.update("\x00".join(scenario_ids).encode("utf-8"))
    for tracks in track_lists:
        digest.update(np.asarray(tracks, dtype="<i8").tobytes())
    return f"shard-{index:05d}-{digest.hexdigest()[:16]}.npz"


def build_gt_cache(
    manifest_table: pa.Table,
    manifest_sha256: str,
    db: str | os.PathLike[str] | Mapping[str, Scenario] | Iterable[Scenario] | Any,
    *,
    setting: str = "",
    dataset: str = "",
    version: str = "",
    executor: Executor | None = None,
    work_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> GroundTruth:
    """Extract the futures of a manifest's agents and join their labels.

    Args:
        manifest_table: pyarrow table with the manifest columns (``MANIFEST_COLUMNS``), one row per
            agent, any subset of splits; the cache keeps this row order.
        manifest_sha256: hex sha256 of the setting's manifest file, recorded in the cache.
        db: a ScenarioNet database folder (read with ``longcomp_bench.io.database.read_database``),
            an object with ``get(scenario_id)``, a mapping from id to ``Scenario``, or scenarios.
        setting: recorded in the cache.
        dataset: recorded in the cache.
        version: recorded in the cache.
        executor: runs shards of scenarios in parallel; needs ``db`` to be a path (sequential otherwise).
        work_dir: folder for finished shards and their done markers. A rerun after an interruption
            reuses a shard only when its manifest, agents and scenario content (the files of a
            database folder, streamed; the extracted arrays of other sources) are those it was
            built from; other shards are rebuilt, with a note on stderr.
        progress: show a progress bar on stderr.

    Returns:
        The ground truth, rows in manifest order.

    Raises:
        ManifestError: missing columns, repeated agents, a scenario or track absent from the database,
            or an object type that differs between manifest and scenario.
    """
    cols = manifest_column_arrays(manifest_table)
    n = len(cols["scenario_id"])
    order = np.argsort(cols["scenario_id"], kind="stable")
    unique, starts = np.unique(cols["scenario_id"][order], return_index=True)
    bounds = np.append(starts, n)
    row_groups = [order[bounds[i] : bounds[i + 1]] for i in range(len(unique))]
    track_lists = [cols["track_id"][rows] for rows in row_groups]

    parallel = executor is not None and isinstance(db, (str, os.PathLike))
    lookup: Any = str(db) if parallel else _ScenarioLookup(db)
    work = Path(work_dir) if work_dir is not None else None
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
    tasks = []
    for index, start in enumerate(range(0, len(unique), SCENARIOS_PER_SHARD)):
        ids = unique[start : start + SCENARIOS_PER_SHARD].tolist()
        tracks = track_lists[start : start + SCENARIOS_PER_SHARD]
        part = work / _shard_name(index, manifest_sha256, ids, tracks) if work is not None else None
        tasks.append(_ShardTask(lookup, ids, tracks, part, manifest_sha256))
    future = np.zeros((n, FUTURE_STEPS, 2), dtype=np.float64)
    valid = np.zeros((n, FUTURE_STEPS), dtype=bool)
    types = np.empty(n, dtype=object)
    results: Iterable[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]
    if parallel:
        assert executor is not None
        results = executor.map(_extract_shard, tasks, desc="ground truth")
    else:
        from tqdm.auto import tqdm

        results = (
            _extract_shard(task)
            for task in tqdm(tasks, desc="ground truth", disable=not progress, leave=False)
        )
    group = 0
    for shard in results:
        for fut, val, obj in shard:
            rows = row_groups[group]
            future[rows], valid[rows], types[rows] = fut, val, obj
            group += 1
    types = types.astype(str)
    wrong = types != cols["object_type"]
    if wrong.any():
        raise ManifestError(
            f"{int(wrong.sum())} manifest agents have another object type in the database, e.g. "
            f"{describe_agents(cols['scenario_id'][wrong], cols['track_id'][wrong])} "
            f"(manifest {cols['object_type'][wrong][0]}, scenario {types[wrong][0]})"
        )
    extra: dict[str, Any] = {}
    if isinstance(db, (str, os.PathLike)):
        extra["database"] = Path(db).name
    return _ground_truth(cols, future, valid, manifest_sha256, setting, dataset, version, extra)


def ground_truth_from_arrays(
    manifest_table: pa.Table,
    manifest_sha256: str,
    future: Float64Array,
    future_valid: BoolArray,
    *,
    setting: str = "",
    dataset: str = "",
    version: str = "",
) -> GroundTruth:
    """A ground truth from a manifest table and futures already in manifest row order.

    Args:
        manifest_table: the manifest columns, ``N`` rows.
        manifest_sha256: the manifest hash recorded in the result.
        future: (N, 80, 2) x/y in metres, global frame.
        future_valid: (N, 80) validity.
        setting: the setting recorded in the ground truth ("" when unknown).
        dataset: the dataset recorded in the ground truth ("" when unknown).
        version: the split version recorded in the ground truth ("" when unknown).
    """
    cols = manifest_column_arrays(manifest_table)
    future = np.array(future, dtype=np.float64)
    future_valid = np.asarray(future_valid, dtype=bool)
    future[~future_valid] = 0.0
    return _ground_truth(cols, future, future_valid, manifest_sha256, setting, dataset, version, {})


def _ground_truth(
    cols: dict[str, Any],
    future: Float64Array,
    future_valid: BoolArray,
    manifest_sha256: str,
    setting: str,
    dataset: str,
    version: str,
    extra: dict[str, Any],
) -> GroundTruth:
    """A ``GroundTruth`` from manifest columns (``manifest_column_arrays``) and futures in the same row order."""
    return GroundTruth(
        scenario_id=cols["scenario_id"],
        track_id=cols["track_id"],
        object_type=cols["object_type"],
        split=cols["split"],
        c_e=cols["c_e"],
        c_s=cols["c_s"],
        kalman=np.stack([cols["kalman_2s"], cols["kalman_4s"], cols["kalman_6s"]], axis=1),
        kalman_mean=cols["kalman_mean"],
        difficulty_class=cols["difficulty_class"],
        future=future,
        future_valid=future_valid,
        manifest_sha256=manifest_sha256,
        setting=setting,
        dataset=dataset,
        version=version,
        extra=extra,
    )


def concat_gt(parts: Sequence[GroundTruth]) -> GroundTruth:
    """Stack ground truths of the same manifest (e.g. the test_seen and test_unseen caches)."""
    if not parts:
        raise ManifestError("no ground truth to combine")
    first = parts[0]
    for part in parts[1:]:
        part.check_manifest(first.manifest_sha256, source=f"ground truth of {', '.join(part.splits())}")
    return GroundTruth(
        **{name: np.concatenate([getattr(p, name) for p in parts]) for name in _ARRAY_FIELDS},
        manifest_sha256=first.manifest_sha256,
        setting=first.setting,
        dataset=first.dataset,
        version=first.version,
        extra=dict(first.extra),
    )
