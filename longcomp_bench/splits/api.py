"""``load_split``: the public way to get a split, verified against its card and registry.

Where manifests are looked for, in order:

1. ``splits_dir=`` when given (and nothing else);
2. otherwise the folders in the ``LONGCOMP_SPLITS`` environment variable (``os.pathsep``
   separated), for manifests a user built for their own data;
3. then the frozen manifests shipped with the package (``longcomp_bench.resources.splits_dir()``).

The first folder whose registry holds the requested (dataset, setting[, version]) wins. A
folder other than the shipped one that holds a shipped (dataset, setting, version) with another
manifest shadows the frozen benchmark: it is refused unless ``allow_shadowing=True`` or its card
records that its builder allowed it (``make-splits --allow-shadowing``); then a
``ShadowedSplitWarning`` is issued and ``Split.shadowed`` describes it, so evaluations record it.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from longcomp_bench import resources
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.atomic import atomic_write_bytes
from longcomp_bench.io.scenario import Scenario, track_id_to_int
from longcomp_bench.io.source import ScenarioCatalog, ScenarioFileSource
from longcomp_bench.splits.config import DEFAULT_DATASET, check_setting, check_split
from longcomp_bench.splits.manifest import parse_manifest, read_card, sha256_bytes
from longcomp_bench.splits.registry import (
    REGISTRY_FILE,
    RegistryEntry,
    check_shadowing,
    is_shipped_dir,
    lookup,
    normalize_version,
    read_registry,
    shadow_record,
)

if TYPE_CHECKING:
    import datasets
    import pandas

    from longcomp_bench.splits.torch_data import SplitAgentDataset

SPLITS_ENV: Final = "LONGCOMP_SPLITS"
SCENARIONET_SUMMARY: Final = "dataset_summary.pkl"
SCENARIONET_MAPPING: Final = "dataset_mapping.pkl"
VIRTUAL_DB_AGENTS: Final = "longcomp_split.parquet"
_PICKLE_PROTOCOL: Final = 4  # fixed, so virtual databases are byte-identical across Python versions


def search_dirs(splits_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """The folders ``load_split`` searches, in order."""
    if splits_dir is not None:
        return [Path(splits_dir)]
    env = os.environ.get(SPLITS_ENV, "")
    return [*(Path(p) for p in env.split(os.pathsep) if p), resources.splits_dir()]


def available_splits(splits_dir: str | os.PathLike[str] | None = None) -> list[tuple[Path, RegistryEntry]]:
    """Every registered manifest in the searched folders, as ``(folder, entry)``."""
    return [(d, e) for d in search_dirs(splits_dir) for e in read_registry(d)]


def _resolve(
    dataset: str, setting: str, version: int | str | None, splits_dir: str | os.PathLike[str] | None
) -> tuple[Path, RegistryEntry]:
    dirs = search_dirs(splits_dir)
    for d in dirs:
        entry = lookup(d, dataset, setting, version)
        if entry is not None:
            return d, entry
    known = sorted({f"{e.dataset}/{e.setting}/v{e.version}" for d in dirs for e in read_registry(d)})
    wanted = f"{dataset}/{setting}" + ("" if version is None else f"/v{normalize_version(version)}")
    raise ManifestError(
        f"no split {wanted} in {', '.join(str(d / REGISTRY_FILE) for d in dirs)}; available: "
        f"{', '.join(known) if known else 'none'} (build one with `longcomp make-splits`, then pass "
        f"splits_dir= or set {SPLITS_ENV})"
    )


def load_setting(
    setting: str,
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    *,
    allow_shadowing: bool = False,
) -> tuple[pa.Table, dict[str, Any], Path]:
    """The whole-setting manifest, its card and its path, after checking the sha256.

    Args:
        setting: ``closed_world`` or ``open_world``.
        dataset: the dataset name.
        version: the split version (the latest registered when None).
        splits_dir: the splits folder (default: ``LONGCOMP_SPLITS`` or the shipped splits).
        allow_shadowing: accept a folder that holds a shipped (dataset, setting, version) with
            another manifest (with a ``ShadowedSplitWarning``).

    Raises:
        ManifestError: not found, the file's bytes, the card and the registry disagree, or the
            split shadows a shipped one without consent.
    """
    table, card, path, _ = _load_setting(setting, dataset, version, splits_dir, allow_shadowing)
    return table, card, path


def _load_setting(
    setting: str,
    dataset: str,
    version: int | str | None,
    splits_dir: str | os.PathLike[str] | None,
    allow_shadowing: bool,
) -> tuple[pa.Table, dict[str, Any], Path, dict[str, str] | None]:
    check_setting(setting)
    root, entry = _resolve(dataset, setting, version, splits_dir)
    manifest_path = root / entry.manifest
    card_path = root / entry.card
    card = read_card(card_path)
    for key in ("dataset", "setting", "version", "sha256"):
        if str(card[key]) != str(getattr(entry, key)):
            raise ManifestError(
                f"split card {card_path} records {key}={card[key]!r} but the registry {root / REGISTRY_FILE} "
                f"records {getattr(entry, key)!r}"
            )
    if not manifest_path.is_file():
        raise ManifestError(f"manifest {manifest_path} listed in {root / REGISTRY_FILE} does not exist")
    data = manifest_path.read_bytes()
    actual = sha256_bytes(data)
    if actual != entry.sha256:
        raise ManifestError(
            f"manifest {manifest_path} was modified: its sha256 is {actual}, but its card and the registry "
            f"record {entry.sha256}; restore the file, or rebuild the split under a new version"
        )
    shadow = None
    if not is_shipped_dir(root):
        shadow = shadow_record(
            entry.dataset, entry.setting, entry.version, entry.sha256, f"splits folder {root}"
        )
    declared = (
        isinstance(card.get("shadows"), dict)
        and shadow is not None
        and (card["shadows"].get("shipped_sha256") == shadow["shipped_sha256"])
    )
    check_shadowing(shadow, allow_shadowing=allow_shadowing, declared=declared)
    return parse_manifest(data, str(manifest_path)), card, manifest_path, shadow


def load_split(
    setting: str,
    split: str,
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    *,
    allow_shadowing: bool = False,
) -> Split:
    """One split of one setting, verified on load.

    Args:
        setting: ``closed_world`` or ``open_world``.
        split: ``train``, ``val``, ``test_seen`` or ``test_unseen``.
        dataset: dataset name in the registry (the shipped benchmark is ``longcomp-synth``).
        version: a positive integer version; the latest when None.
        splits_dir: a splits folder to use instead of the search path.
        allow_shadowing: accept a split that claims a shipped (dataset, setting, version) with
            another manifest; it warns, and ``Split.shadowed`` records it.

    Returns:
        The split.

    Raises:
        ManifestError: the split is not found, the manifest was tampered with, or it shadows a
            shipped split without consent.
    """
    check_split(split)
    return load_splits(setting, (split,), dataset, version, splits_dir, allow_shadowing=allow_shadowing)[
        split
    ]


def _open_database(db: str | os.PathLike[str] | ScenarioCatalog) -> ScenarioCatalog:
    if isinstance(db, (str, os.PathLike)):
        from longcomp_bench.io.database import read_database

        return read_database(db)
    return db


def _database_name(db: object) -> str:
    return str(db) if isinstance(db, (str, os.PathLike)) else type(db).__name__


@dataclass(frozen=True, eq=False)
class Split:
    """One split of a compositional setting.

    Attributes:
        setting: ``closed_world`` or ``open_world``.
        split: ``train``, ``val``, ``test_seen`` or ``test_unseen``.
        dataset: dataset name (``longcomp-synth``, ``waymo``, ...).
        version: manifest version (``"1"``).
        sha256: hex sha256 of the manifest parquet of the whole setting, verified on load.
        card: the manifest's JSON card.
        manifest: the rows of this split, sorted by ``(scenario_id, track_id)``.
        manifest_path: the manifest file.
        shadowed: when the split claims a shipped (dataset, setting, version) with another
            manifest (loaded with consent), how (``splits.registry.shadow_record``); else None.
    """

    setting: str
    split: str
    dataset: str
    version: str
    sha256: str
    card: dict[str, Any]
    manifest: pa.Table
    manifest_path: Path
    shadowed: dict[str, str] | None = None

    def __len__(self) -> int:
        return self.manifest.num_rows

    def __repr__(self) -> str:
        return (
            f"Split({self.dataset} v{self.version} {self.setting}/{self.split}: {len(self)} agents in "
            f"{len(self.scenario_ids)} scenarios)"
        )

    def to_pandas(self) -> pandas.DataFrame:
        """The manifest rows as a pandas DataFrame (needs pandas)."""
        return self.manifest.to_pandas()

    @property
    def keys(self) -> list[tuple[str, int]]:
        """The agents as ``(scenario_id, track_id)`` tuples, in manifest order."""
        return list(
            zip(self.manifest.column("scenario_id").to_pylist(), self.manifest.column("track_id").to_pylist())
        )

    @property
    def scenario_ids(self) -> list[str]:
        """Sorted ids of the scenarios with at least one agent in this split."""
        return [str(s) for s in np.unique(self.manifest.column("scenario_id").to_numpy(zero_copy_only=False))]

    def check_database(self, db: str | os.PathLike[str] | ScenarioCatalog) -> ScenarioCatalog:
        """Open ``db`` and check it holds every scenario of the split.

        Raises:
            ManifestError: listing (the first few of) the missing scenarios.
        """
        from longcomp_bench.frozen import materialize_hint
        from longcomp_bench.io.database import require_scenarios

        database = _open_database(db)
        require_scenarios(
            database,
            self.scenario_ids,
            needed_by=f"{self.dataset} {self.setting}/{self.split}",
            hint=materialize_hint(self.dataset, self.version),
        )
        return database

    def scenarios(self, db: str | os.PathLike[str] | ScenarioCatalog) -> Iterator[Scenario]:
        """The split's scenarios from a user's database, in ``scenario_ids`` order.

        Args:
            db: a ScenarioNet database folder or an opened ``ScenarioDatabase``.

        Raises:
            ManifestError: (at the call, before any iteration) the database lacks scenarios.
        """
        database = self.check_database(db)
        return (database.get(s) for s in self.scenario_ids)

    def to_hf(
        self,
        db: str | os.PathLike[str] | ScenarioCatalog | None = None,
        *,
        future: bool = False,
        map_radius_m: float | None = None,
        out: str | os.PathLike[str] | None = None,
        progress: bool = False,
    ) -> datasets.Dataset:
        """The split as a Hugging Face ``datasets.Dataset``, one row per agent in manifest order.

        Without ``db`` the rows hold the manifest columns only. With ``db`` they also hold the
        agent's history (``history_xy`` (11, 2), ``history_velocity`` (11, 2), ``history_heading``
        (11,), ``history_valid`` (11,)), with ``future=True`` its ground-truth future
        (``future_xy`` (80, 2), ``future_valid`` (80,)), and with ``map_radius_m`` the map
        polylines within that radius (``map_polylines``, ``map_polyline_type``); global frame,
        metres. The schema is in ``longcomp_bench.splits.hf`` and ``docs/splits.md``.

        Args:
            db: the scenario database (folder or opened ``ScenarioDatabase``).
            future: add the future (for training; never give it to a model at test time).
            map_radius_m: add the map around each agent's current position, e.g. 50.0.
            out: write the rows to this Arrow file and memory-map it (bounded memory); default in memory.
            progress: progress bar on stderr.

        Raises:
            ManifestError: the database lacks scenarios of the split, named (before any is read).
            ConfigError: ``future`` or ``map_radius_m`` without ``db``.
        """
        import datasets
        from datasets.table import InMemoryTable

        info = datasets.DatasetInfo(
            description=(
                f"longcomp_bench {self.dataset} v{self.version} {self.setting}/{self.split}: one row per focal "
                f"agent (manifest sha256 {self.sha256})"
            )
        )
        if db is None:
            if future or map_radius_m is not None:
                raise ConfigError("to_hf(future=..., map_radius_m=...) reads the agents' data: pass db=")
            return datasets.Dataset(InMemoryTable(self.manifest), info=info)
        from longcomp_bench.splits.hf import to_hf_dataset

        return to_hf_dataset(
            self.manifest,
            self.check_database(db),
            info,
            future=future,
            map_radius_m=map_radius_m,
            out=out,
            progress=progress,
        )

    def torch_dataset(
        self,
        db: str | os.PathLike[str] | ScenarioCatalog,
        transform: Any = None,
        cache_size: int = 8,
    ) -> SplitAgentDataset:
        """A map-style ``torch.utils.data.Dataset`` over the split's agents (see ``torch_data``)."""
        from longcomp_bench.splits.torch_data import SplitAgentDataset

        return SplitAgentDataset(
            self.manifest, self.check_database(db), transform=transform, cache_size=cache_size
        )

    def to_scenarionet(
        self, db: str | os.PathLike[str] | ScenarioFileSource, out: str | os.PathLike[str]
    ) -> Path:
        """Write a virtual ScenarioNet database of this split's scenarios into ``out``.

        ``out`` gets ``dataset_summary.pkl`` and ``dataset_mapping.pkl`` that point at the user's own
        scenario files through relative paths (nothing is copied), so ScenarioNet readers such as
        MetaDrive or UniTraj load exactly the split's scenarios. Each summary entry gains a
        ``longcomp_split`` dict (dataset, version, setting, split, focal ``track_ids`` as int64
        identities and, when the summary's ``object_summary`` allows, the original string
        ``object_ids``), and ``longcomp_split.parquet`` holds the split's manifest rows.

        Args:
            db: a ScenarioNet database folder or an opened ``ScenarioDatabase`` (needs ``paths`` and
                ``summary``).
            out: the folder to write.

        Returns:
            ``out``.

        Raises:
            ManifestError: scenarios are missing, or two scenario files share a file name.
        """
        database: ScenarioFileSource = self.check_database(db)  # type: ignore[assignment]
        out_dir = Path(out)
        out_dir.mkdir(parents=True, exist_ok=True)
        path_of = dict(zip(database.scenario_ids, database.paths))
        sids = self.manifest.column("scenario_id").to_numpy(zero_copy_only=False).astype(str)
        tids = self.manifest.column("track_id").to_numpy()
        starts = np.flatnonzero(np.r_[True, sids[1:] != sids[:-1]])  # rows are sorted by scenario
        bounds = np.r_[starts, len(sids)]
        summary: dict[str, Any] = {}
        mapping: dict[str, str] = {}
        out_resolved = out_dir.resolve()
        for k, start in enumerate(starts):
            sid = str(sids[start])
            file = Path(path_of[sid])
            name = file.name  # ScenarioNet resolves a scenario as root / mapping[name] / name
            if name in summary:
                raise ManifestError(
                    f"scenario files {path_of[sid]} and another one of database {_database_name(db)} share the "
                    f"name {name}; a ScenarioNet database needs unique file names"
                )
            meta = dict(database.summary(sid))
            track_ids = [int(t) for t in tids[start : bounds[k + 1]]]
            info: dict[str, Any] = {
                "dataset": self.dataset,
                "version": self.version,
                "setting": self.setting,
                "split": self.split,
                "manifest_sha256": self.sha256,
                "track_ids": track_ids,
            }
            objects = meta.get("object_summary")
            if isinstance(objects, dict):
                by_int = {track_id_to_int(str(o)): str(o) for o in objects}
                if all(t in by_int for t in track_ids):
                    info["object_ids"] = [by_int[t] for t in track_ids]
            meta["longcomp_split"] = info
            summary[name] = meta
            mapping[name] = Path(os.path.relpath(file.resolve().parent, out_resolved)).as_posix()
            if mapping[name] == ".":
                mapping[name] = ""
        summary = dict(sorted(summary.items()))
        mapping = dict(sorted(mapping.items()))
        atomic_write_bytes(out_dir / SCENARIONET_SUMMARY, pickle.dumps(summary, protocol=_PICKLE_PROTOCOL))
        atomic_write_bytes(out_dir / SCENARIONET_MAPPING, pickle.dumps(mapping, protocol=_PICKLE_PROTOCOL))
        from longcomp_bench.splits.manifest import write_manifest

        write_manifest(self.manifest, out_dir / VIRTUAL_DB_AGENTS)
        return out_dir


def load_splits(
    setting: str,
    splits: Sequence[str],
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    *,
    allow_shadowing: bool = False,
) -> dict[str, Split]:
    """Several splits of one setting from one verified read of its manifest, keyed by split name."""
    for split in splits:
        check_split(split)
    table, card, path, shadow = _load_setting(setting, dataset, version, splits_dir, allow_shadowing)
    out = {}
    for split in splits:
        out[split] = Split(
            setting=setting,
            split=split,
            dataset=str(card["dataset"]),
            version=str(card["version"]),
            sha256=str(card["sha256"]),
            card=card,
            manifest=table.filter(pc.equal(table.column("split"), split)),
            manifest_path=path,
            shadowed=shadow,
        )
    return out
