"""Building settings end to end: holdout, uniform split, invariants, manifest, card, registry."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from longcomp_bench.core.hashing import sha256_bytes, sha256_file
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.atomic import atomic_write_bytes
from longcomp_bench.splits.agents import SplitAgents, read_agents
from longcomp_bench.splits.assign import Assignment, assign_splits
from longcomp_bench.splits.config import (
    DEFAULT_DATASET,
    SETTINGS,
    SPLITS,
    SplitConfig,
    check_setting,
)
from longcomp_bench.splits.context_model import ship_context_model
from longcomp_bench.splits.groups import WindowSources, overlap_groups, window_sources
from longcomp_bench.splits.holdout import Holdout, greedy_holdout
from longcomp_bench.splits.invariants import check_invariants
from longcomp_bench.splits.manifest import (
    CARD_FORMAT,
    MANIFEST_COLUMNS,
    content_sha256,
    manifest_bytes,
    manifest_table,
    write_card,
)
from longcomp_bench.splits.registry import (
    RegistryEntry,
    check_dataset_name,
    check_shadowing,
    is_shipped_dir,
    lookup,
    normalize_version,
    register,
    relative_paths,
    shadow_record,
    versions,
)
from longcomp_bench.splits.report import settings_comparison, split_statistics
from longcomp_bench.typing import BoolArray, Int64Array, StrArray

if TYPE_CHECKING:
    from longcomp_bench.contexts.model import ContextModel


@dataclass(frozen=True, eq=False)
class BuiltSetting:
    """One setting built in memory.

    Attributes:
        setting: ``closed_world`` or ``open_world``.
        table: the manifest table (all four splits, canonical order).
        holdout: the greedy holdout that produced test_unseen.
        assignment: the split code of every agent (input row order) and the train repairs.
        invariants: names of the invariants checked on the result.
    """

    setting: str
    table: pa.Table
    holdout: Holdout
    assignment: Assignment
    invariants: tuple[str, ...]
    overlap: dict[str, Any] | None = None


def build_setting(
    agents: SplitAgents,
    setting: str,
    config: SplitConfig = SplitConfig(),
    sources: WindowSources | None = None,
) -> BuiltSetting:
    """Hold out unseen pairs, deal the seen agents uniformly, check the invariants.

    Args:
        agents: the N focal agents with labels and Kalman difficulty.
        setting: ``closed_world`` or ``open_world``.
        config: fractions and seed.
        sources: where each scenario's window was cut from (``splits.groups.window_sources``).
            With windows that share steps, the same track in overlapping windows is kept in one
            split: groups are dealt whole, and unseen members of a group that also has seen
            members are left out of the manifest (``splits.groups``).

    Returns:
        The setting; the result does not depend on the row order of ``agents``.

    Raises:
        ConfigError: no agent can be held out, or too few seen agents remain for the fractions.
        SplitInvariantError: the result violates an invariant (a bug, never expected).
    """
    check_setting(setting)
    # Canonical order first, so the holdout and the draw see the same input whatever the shard order.
    agents = agents.take(agents.canonical_order())
    holdout = greedy_holdout(
        agents.c_e,
        agents.c_s,
        agents.kalman_mean,
        setting,
        config.test_unseen_fraction,
        config.first_axis,
        config.closed_world_rule,
        config.final_step,
    )
    if not holdout.unseen.any():
        raise ConfigError(
            f"{setting}: the greedy holdout could not hold out any agent of the {len(agents)} given "
            f"({np.unique(agents.c_e).size} ego x {np.unique(agents.c_s).size} social contexts); "
            "a compositional setting needs more context combinations"
        )
    windowed = sources is not None and sources.has_windows
    group = overlap_groups(agents.scenario_id, agents.track_id, sources) if windowed else None
    overlap = None
    if group is not None:
        keep = resolve_overlaps(group, holdout.unseen, agents.c_e, agents.c_s)
        sizes = np.bincount(group)
        overlap = {
            "rule": "same track of one log in overlapping windows: one split (docs/splits.md)",
            "groups_over_several_windows": int((sizes > 1).sum()),
            "dropped_seen": int((~keep & ~holdout.unseen).sum()),
            "dropped_unseen": int((~keep & holdout.unseen).sum()),
        }
        rows = np.flatnonzero(keep)
        agents, group, unseen = agents.take(rows), group[rows], holdout.unseen[rows]
    else:
        unseen = holdout.unseen
    assignment = assign_splits(
        agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, unseen, config, group
    )
    split = assignment.names
    invariants = check_invariants(setting, agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, split)
    return BuiltSetting(
        setting=setting,
        table=manifest_table(agents, split),
        holdout=holdout,
        assignment=assignment,
        invariants=invariants,
        overlap=overlap,
    )


def resolve_overlaps(group: Int64Array, unseen: BoolArray, c_e: StrArray, c_s: StrArray) -> BoolArray:
    """(N,) agents to keep when groups (``splits.groups``) hold both held-out and seen agents.

    A group's members must share one split, and the held-out agents' pairs must stay unseen, so a
    mixed group loses one side: its seen members (train data is the cheaper loss, and test_unseen
    keeps every held-out agent), unless that would leave a context without any seen agent (the
    closed world needs both contexts of every unseen pair among the seen agents, and a context
    vanishing from the seen set would change the setting); such groups lose their held-out
    members instead.
    """
    held_groups = np.unique(group[unseen])
    seen_groups = np.unique(group[~unseen])
    mixed = np.isin(group, np.intersect1d(held_groups, seen_groups))
    drop = mixed & ~unseen
    for labels in (c_e, c_s):
        kept_seen = set(labels[~unseen & ~drop].tolist())
        lost = np.isin(labels, list(set(labels[~unseen].tolist()) - kept_seen)) & drop
        if lost.any():  # keep these groups' seen members; drop their held-out ones
            saved = np.isin(group, np.unique(group[lost]))
            drop = np.where(saved, unseen, drop)
    return ~drop


def inputs_sha256(agents: SplitAgents) -> str:
    """Content hash of the inputs of a build: every manifest column except the split assignment."""
    blank = manifest_table(agents, np.full(len(agents), "", dtype=object))
    return content_sha256(blank)


def make_card(
    built: BuiltSetting,
    *,
    dataset: str,
    version: str,
    config: SplitConfig,
    sha256: str,
    source: dict[str, Any],
    command: str,
    context_model: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON card describing one manifest (see ``docs/splits.md`` for every field).

    ``context_model`` is the entry of the shipped context model (``ship_context_model``), when
    the build ships one.
    """
    from longcomp_bench import __version__
    from longcomp_bench.provenance import build_environment

    stats = split_statistics(built.table)
    holdout = built.holdout.summary()
    holdout["train_repairs"] = int(built.assignment.repaired.size)
    card: dict[str, Any] = {
        "format": CARD_FORMAT,
        "dataset": dataset,
        "setting": built.setting,
        "version": version,
        "package_version": __version__,
        "environment": build_environment(),
        "config": config.to_dict(),
        "source": source,
        "manifest": f"{built.setting}.parquet",
        "columns": list(MANIFEST_COLUMNS),
        "sha256": sha256,
        "content_sha256": content_sha256(built.table),
        "counts": {name: stats["splits"][name]["agents"] for name in SPLITS} | {"total": stats["agents"]},
        "statistics": stats,
        "holdout": holdout,
        "invariants_checked": list(built.invariants),
        "command": command,
    }
    if context_model is not None:
        card["context_model"] = context_model
    if built.overlap is not None:
        card["overlap"] = built.overlap
    return card


def _choose_version(out_dir: Path, dataset: str, shas: dict[str, str]) -> str:
    # Reuse the latest version when it holds the same content (or lacks the setting); else a new one.
    existing = versions(out_dir, dataset)
    if not existing:
        return "1"
    latest = existing[-1]
    for setting, sha in shas.items():
        entry = lookup(out_dir, dataset, setting, latest)
        if entry is not None and entry.sha256 != sha:
            return str(int(latest) + 1)
    return latest


def write_settings(
    agents: SplitAgents,
    out_dir: str | os.PathLike[str],
    settings: Sequence[str] = SETTINGS,
    config: SplitConfig = SplitConfig(),
    db_fingerprint: str | None = None,
    command: str = "",
    *,
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    context_model: ContextModel | None = None,
    allow_shadowing: bool = False,
    sources: WindowSources | None = None,
) -> dict[str, Path]:
    """Build ``settings`` from in-memory agents and register them in the splits folder ``out_dir``.

    A (dataset, setting, version) that the package ships as a frozen benchmark is written only
    when the build reproduces its manifest byte for byte; otherwise the build is refused before
    anything is written (use another ``dataset`` or ``version``), unless ``allow_shadowing``,
    which warns and records the shadowing in the card (``shadows``), so every later use of the
    split is flagged (see ``docs/reliability.md``).

    Args:
        agents: the focal agents.
        out_dir: a splits folder (``registry.json`` at its root).
        settings: any of ``closed_world``, ``open_world``.
        config: fractions and seed.
        db_fingerprint: ``longcomp_bench.io.database.database_fingerprint`` of the source
            database, recorded in the card (None when unknown).
        command: the command line that produced the build, recorded in the card.
        dataset: dataset name of the registry entries.
        version: the version to write; None reuses the latest version when its content is
            identical and takes the next version otherwise.
        context_model: the model that labelled ``agents``; shipped labelling-only into
            ``<dataset>/v<version>/context_model/`` with its hashes in every card, so the labels
            can be recomputed on any machine (``load_context_model``).
        allow_shadowing: write a shipped (dataset, setting, version) with other content anyway.
        sources: window provenance of the scenarios (``build_setting``).

    Returns:
        ``{setting: manifest path}``.

    Raises:
        ManifestError: the requested version exists with other content, or the build would
            shadow a shipped split; nothing is written.
    """
    out = Path(out_dir)
    check_dataset_name(dataset)
    settings = tuple(dict.fromkeys(check_setting(s) for s in settings))
    if not settings:
        raise ManifestError("no setting requested; expected closed_world and/or open_world")
    built = {s: build_setting(agents, s, config, sources) for s in settings}
    data = {s: manifest_bytes(b.table) for s, b in built.items()}
    shas = {s: sha256_bytes(d) for s, d in data.items()}
    v = normalize_version(version) if version is not None else _choose_version(out, dataset, shas)

    # Check every setting before writing any, so a refused build leaves the folder untouched.
    shadows = {}
    if not is_shipped_dir(out):
        for s in settings:
            record = shadow_record(dataset, s, v, shas[s], f"the build of {out}")
            check_shadowing(record, allow_shadowing=allow_shadowing)
            if record is not None:
                shadows[s] = {k: record[k] for k in ("dataset", "setting", "version", "shipped_sha256")}
    todo: list[str] = []
    for s in settings:
        rel_manifest, _ = relative_paths(dataset, s, v)
        entry = lookup(out, dataset, s, v)
        if entry is not None:
            if entry.sha256 != shas[s]:
                raise ManifestError(
                    f"{dataset} {s} version {v} already exists in {out} with other content "
                    f"(sha256 {entry.sha256}, new {shas[s]}); it is never overwritten: pass a new version"
                )
            continue
        path = out / rel_manifest
        if path.exists() and sha256_file(path) != shas[s]:
            raise ManifestError(
                f"{path} exists (unregistered) with other content; refusing to overwrite it: "
                "remove it or pass a new version"
            )
        todo.append(s)

    source = {
        "database_fingerprint": db_fingerprint,
        "inputs_sha256": inputs_sha256(agents),
        "agents": len(agents),
        "scenarios": int(np.unique(agents.scenario_id).size),
    }
    comparison = settings_comparison({name: b.table for name, b in built.items()})
    model_entry = None
    if context_model is not None and todo:
        model_entry = ship_context_model(
            context_model, out / Path(relative_paths(dataset, todo[0], v)[0]).parent
        )
    paths: dict[str, Path] = {}
    for s in settings:
        rel_manifest, rel_card = relative_paths(dataset, s, v)
        paths[s] = out / rel_manifest
        if s not in todo:
            continue
        atomic_write_bytes(out / rel_manifest, data[s])
        card = make_card(
            built[s],
            dataset=dataset,
            version=v,
            config=config,
            sha256=shas[s],
            source=source,
            command=command,
            context_model=model_entry,
        )
        card["settings_compared"] = comparison
        if s in shadows:
            card["shadows"] = shadows[s]  # the builder's consent, which every later load reports
        write_card(card, out / rel_card)
        register(
            out,
            RegistryEntry(
                dataset=dataset,
                setting=s,
                version=v,
                manifest=rel_manifest,
                card=rel_card,
                sha256=shas[s],
                content_sha256=card["content_sha256"],
            ),
        )
    return paths


def build_settings(
    features_path: str | os.PathLike[str],
    contexts_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    settings: Sequence[str] = SETTINGS,
    config: SplitConfig = SplitConfig(),
    db_fingerprint: str | None = None,
    command: str = "",
    *,
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    db: str | os.PathLike[str] | None = None,
    ship_model: bool = True,
    allow_shadowing: bool = False,
) -> dict[str, Path]:
    """Build settings from a feature store and context labels (``longcomp make-splits``).

    Args:
        features_path: feature store folder (``longcomp characterize`` output).
        contexts_path: ``contexts.parquet`` or its folder (``longcomp label`` output).
        out_dir: as in ``write_settings``.
        settings: as in ``write_settings``.
        config: as in ``write_settings``.
        db_fingerprint: as in ``write_settings``.
        command: as in ``write_settings``.
        dataset: as in ``write_settings``.
        version: as in ``write_settings``.
        allow_shadowing: as in ``write_settings``.
        db: the source ScenarioNet database; when given, every agent's scenario must be in it,
            and its fingerprint is recorded unless ``db_fingerprint`` is given.
        ship_model: ship the context model saved beside the labels (``<contexts>/model``), as
            ``write_settings(context_model=...)`` does; False ships none.

    Returns:
        ``{setting: manifest path}``.

    Raises:
        ManifestError: inputs disagree, the database lacks scenarios of the inputs, or the
            version exists with other content.
    """
    agents = read_agents(features_path, contexts_path)
    model = _labelling_model(contexts_path) if ship_model else None
    sources = None
    if db is not None:
        from longcomp_bench.io.database import database_fingerprint, read_database

        wanted = np.unique(agents.scenario_id)
        missing = wanted[~np.isin(wanted, np.asarray(read_database(db).scenario_ids, dtype=str))]
        if missing.size:
            raise ManifestError(
                f"{missing.size} of {wanted.size} scenarios of the features {features_path} are not in the "
                f"database {db}, e.g. {', '.join(missing[:5].tolist())}"
            )
        if db_fingerprint is None:
            db_fingerprint = database_fingerprint(db)
        sources = window_sources(read_database(db), agents.scenario_id)
    return write_settings(
        agents,
        out_dir,
        settings,
        config,
        db_fingerprint,
        command,
        dataset=dataset,
        version=version,
        context_model=model,
        allow_shadowing=allow_shadowing,
        sources=sources,
    )


def _labelling_model(contexts_path: str | os.PathLike[str]) -> ContextModel | None:
    """The model saved by ``longcomp label`` next to ``contexts.parquet`` (``model/``), if any."""
    from longcomp_bench.contexts.model import ContextModel
    from longcomp_bench.contexts.pipeline import MODEL_DIR

    folder = Path(contexts_path)
    folder = folder if folder.is_dir() else folder.parent
    return ContextModel.load(folder / MODEL_DIR) if (folder / MODEL_DIR / "spaces.json").is_file() else None
