"""Characterization of scenarios and databases: focal agents -> ``v_e``, ``v_s`` and Kalman difficulty."""

from __future__ import annotations

import json
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from longcomp_bench.core.hashing import sha256_bytes
from longcomp_bench.core.shards import Fingerprint, marker_path, read_marker, run_shard
from longcomp_bench.errors import ConfigError, LongCompError, ScenarioFormatError
from longcomp_bench.features.config import AGENT_SELECTIONS, FeatureConfig
from longcomp_bench.features.difficulty import difficulty_class, kalman_difficulty, kalman_mean
from longcomp_bench.features.ego import ego_vectors
from longcomp_bench.features.history import AgentHistory
from longcomp_bench.features.mapindex import MapIndex
from longcomp_bench.features.social import social_vectors
from longcomp_bench.features.store import (
    JOB_FILE,
    LEGACY_JOB_FILE,
    STORE_FORMAT,
    FeatureStoreError,
    concat_tables,
    empty_table,
    is_legacy_layout,
    part_marker,
    part_name,
    write_part,
    write_schema,
)
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.features.vectors import ego_schema, social_schema
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.scenario import FOCAL_TYPES, Scenario, track_id_to_int
from longcomp_bench.io.validate import validate_scenario
from longcomp_bench.parallel import Executor, SequentialExecutor
from longcomp_bench.typing import Int64Array

SCENARIOS_PER_SHARD: Final = 64

logger = logging.getLogger(__name__)


def select_focal_agents(scenario: Scenario, agents: str = "tracks_to_predict") -> Int64Array:
    """Rows of the focal agents of a scenario.

    Args:
        scenario: the scenario.
        agents: ``tracks_to_predict`` (the dataset's selection, in its order) or ``all`` (every agent
            valid at the current step with at least one valid future step, by row).

    Returns:
        (N,) track rows; only VEHICLE, PEDESTRIAN and CYCLIST agents, each once.
    """
    if agents not in AGENT_SELECTIONS:
        raise ConfigError(f"agents must be one of {AGENT_SELECTIONS}, got {agents!r}")
    tracks = scenario.tracks
    focal_type = np.isin(tracks.object_types.astype(str), FOCAL_TYPES)
    if agents == "all":
        cur = scenario.current_time_index
        ok = tracks.valid[:, cur] & tracks.valid[:, cur + 1 :].any(axis=1) & focal_type
        return np.flatnonzero(ok).astype(np.int64)
    rows = np.asarray(scenario.tracks_to_predict, dtype=np.int64)
    _, first = np.unique(rows, return_index=True)
    rows = rows[np.sort(first)]
    return rows[focal_type[rows]]


def characterize_scenario(
    scenario: Scenario,
    config: FeatureConfig = FeatureConfig(),
    agents: str = "tracks_to_predict",
    *,
    validate: bool = True,
) -> FeatureTable:
    """Ego and social vectors and Kalman difficulty of the focal agents of one scenario.

    Features read only the history window (``history_steps`` steps ending at the current step);
    only the Kalman difficulty reads the future. A focal agent with no valid step in its history
    window (never observed, e.g. a track that is never valid) has no features and is skipped;
    ``characterize_database`` counts them (``characterize_report``).

    Args:
        scenario: the scenario.
        config: characterization constants.
        agents: focal-agent selection, ``tracks_to_predict`` or ``all``.
        validate: check the scenario's consistency first (``io.validate.validate_scenario``);
            databases opened with validation on have already done it.

    Returns:
        One row per characterized focal agent, keyed by ``(scenario_id, track_id)``.

    Raises:
        ScenarioFormatError: the scenario is malformed; the message names it.
    """
    return _characterize(scenario, config, agents, validate=validate)[0]


def _characterize(
    scenario: Scenario, config: FeatureConfig, agents: str, *, validate: bool
) -> tuple[FeatureTable, int]:
    """``characterize_scenario`` and the number of focal agents skipped as never observed."""
    if validate:
        validate_scenario(scenario)
    focal = select_focal_agents(scenario, agents)
    e_schema, s_schema = ego_schema(config), social_schema(config)
    if focal.size == 0:
        return empty_table(e_schema, s_schema), 0
    try:
        history = AgentHistory.from_scenario(scenario, config)
        # All-zero features and an undefined difficulty are no description of an agent: skip it.
        observed = history.raw_valid[focal].any(axis=1)
        skipped = int(focal.size - observed.sum())
        focal = focal[observed]
        if focal.size == 0:
            return empty_table(e_schema, s_schema), skipped
        map_index = MapIndex(scenario, config, history.start)
        ego = ego_vectors(history, focal, map_index, config)
        social = social_vectors(history, focal, config)
    except LongCompError:
        raise
    except (ValueError, IndexError, TypeError, KeyError) as exc:
        raise ScenarioFormatError(
            f"scenario {scenario.scenario_id!r}: cannot be characterized: {type(exc).__name__}: {exc}"
        ) from exc
    for name, vectors in (("ego", ego), ("social", social)):
        if not np.isfinite(vectors).all():
            row, col = (int(v) for v in np.argwhere(~np.isfinite(vectors))[0])
            column = (e_schema if name == "ego" else s_schema).columns[col].name
            raise ScenarioFormatError(
                f"scenario {scenario.scenario_id!r}: non-finite {name} feature {column} "
                f"for track {scenario.tracks.ids[focal[row]]!r}"
            )
    cur = scenario.current_time_index
    positions = scenario.tracks.position[focal]
    valid = scenario.tracks.valid[focal]
    kalman = kalman_difficulty(
        positions[:, history.start : cur + 1, :2],
        valid[:, history.start : cur + 1],
        positions[:, cur + 1 :, :2],
        valid[:, cur + 1 :],
        horizons=config.kalman_horizons,
        process_noise=config.kalman_process_noise,
        measurement_noise=config.kalman_measurement_noise,
    )
    n = focal.size
    table = FeatureTable(
        scenario_id=np.full(n, scenario.scenario_id, dtype=object).astype(str),
        track_id=np.array([track_id_to_int(str(t)) for t in scenario.tracks.ids[focal]], dtype=np.int64),
        object_type=scenario.tracks.object_types[focal].astype(str),
        ego=ego.astype(np.float32),
        social=social.astype(np.float32),
        kalman=kalman,
        kalman_mean=kalman_mean(kalman),
        difficulty_class=difficulty_class(kalman, config.difficulty_thresholds),
        ego_schema=e_schema,
        social_schema=s_schema,
    )
    return table, skipped


def characterize_scenarios(
    scenarios: Sequence[Scenario],
    config: FeatureConfig = FeatureConfig(),
    agents: str = "tracks_to_predict",
    *,
    validate: bool = True,
) -> FeatureTable:
    """``characterize_scenario`` over several scenarios, rows concatenated in order."""
    tables = [characterize_scenario(s, config, agents, validate=validate) for s in scenarios]
    return concat_tables(tables, ego_schema(config), social_schema(config))


@dataclass(frozen=True)
class _ShardTask:
    """One shard: a lazy slice of the database (its entries only, so workers never rescan it)."""

    scenarios: Sequence[Scenario]
    shard: int
    first_index: int
    out_dir: str
    config: FeatureConfig
    agents: str


def _shard_fingerprint(task: _ShardTask) -> str:
    """What a part is built from: its scenario files' content (streamed), the selection, the config."""
    fp = Fingerprint("characterize", STORE_FORMAT, {"agents": task.agents, "config": task.config.to_dict()})
    paths = getattr(task.scenarios, "paths", None)
    if paths is None:
        raise ConfigError("characterize_database shards need a file-backed database (read_database)")
    return fp.add_files(paths).hexdigest()


def _run_shard(task: _ShardTask) -> dict[str, Any]:
    """Characterize one shard unless a part built from the same inputs is there; returns its marker facts."""
    out = Path(task.out_dir)
    part = out / part_name(task.shard)

    def build() -> dict[str, Any]:
        # The database validates every scenario it reads, so characterization need not repeat it.
        results = [
            _characterize(scenario, task.config, task.agents, validate=False) for scenario in task.scenarios
        ]
        table = concat_tables([r[0] for r in results], ego_schema(task.config), social_schema(task.config))
        write_part(table, part)
        return {
            "shard": task.shard,
            "rows": len(table),
            "scenarios": len(task.scenarios),
            "first_index": task.first_index,
            "last_index": task.first_index + len(task.scenarios) - 1,
            "skipped_unobserved": sum(r[1] for r in results),
        }

    # Fingerprinted here, in the worker, so hashing the scenario files parallelizes with the work.
    return run_shard(
        part_marker(out, task.shard), _shard_fingerprint(task), build, outputs=[part], label=f"{part}"
    ).info


def characterize_database(
    db_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: FeatureConfig = FeatureConfig(),
    agents: str = "tracks_to_predict",
    executor: Executor | None = None,
    *,
    scenarios_per_shard: int = SCENARIOS_PER_SHARD,
) -> Path:
    """Characterize every scenario of a database into a sharded feature folder.

    Shards are fixed runs of ``scenarios_per_shard`` scenarios in database order, so the output
    does not depend on the executor or the worker count. Each finished part has a done marker
    holding the fingerprint of what it was built from: the content of its scenario files, the
    agent selection, the config and the store format. A rerun reuses a part only when that
    fingerprint is unchanged, and rebuilds (with a note on stderr) a part whose scenario files
    were rewritten since; so an interrupted job resumes, and rerunning a finished job on the
    same database changes nothing.

    Args:
        db_path: ScenarioNet database (see ``io.database.read_database``).
        out_dir: output folder: ``part-*.parquet``, their done markers ``_part-*.parquet.done.json``,
            ``_schema.json`` and ``_characterize.json`` (the job: database, selection, config).
        config: characterization constants.
        agents: ``tracks_to_predict`` or ``all``.
        executor: back end mapping shards to workers (default: sequential).
        scenarios_per_shard: scenarios per part file.

    Returns:
        ``out_dir``.

    Raises:
        ConfigError: ``out_dir`` holds a job with another database file list, selection, config or
            shard size.
        FeatureStoreError: ``out_dir`` is a feature folder of the older layout.
    """
    from longcomp_bench.io.database import read_database

    if agents not in AGENT_SELECTIONS:
        raise ConfigError(f"agents must be one of {AGENT_SELECTIONS}, got {agents!r}")
    if scenarios_per_shard < 1:
        raise ConfigError(f"scenarios_per_shard must be positive, got {scenarios_per_shard}")
    executor = executor or SequentialExecutor()
    db = read_database(db_path)
    out = Path(out_dir)
    if is_legacy_layout(out) or (out / LEGACY_JOB_FILE).is_file():
        raise FeatureStoreError(
            f"{out} is a feature folder of an older layout (schema.json, {LEGACY_JOB_FILE}, *.done); it is still "
            "read, but a job does not resume into it: characterize into a new output folder (or delete this one)"
        )
    out.mkdir(parents=True, exist_ok=True)
    job = {
        "database": str(Path(db_path).resolve()),
        "scenario_files": sha256_bytes("\n".join(db.file_names).encode("utf-8")),
        "num_scenarios": len(db),
        "agents": agents,
        "scenarios_per_shard": scenarios_per_shard,
        "config": config.to_dict(),
    }
    job_path = out / JOB_FILE
    if job_path.exists():
        # The database is identified by its file list (content is pinned per shard), so a moved
        # database still resumes.
        previous = json.loads(job_path.read_text(encoding="utf-8"))
        previous.pop("database", None)
        current = json.loads(json.dumps({k: v for k, v in job.items() if k != "database"}))
        if previous != current:
            raise ConfigError(f"{out} holds features of another job ({job_path}); use a new output folder")
    else:
        atomic_write_text(job_path, json.dumps(job, indent=1, sort_keys=True) + "\n")
    write_schema(out, ego_schema(config), social_schema(config), config)
    # Every shard goes to the executor: whether a part is reusable is decided in the worker,
    # from the content of its own scenario files.
    tasks = [
        _ShardTask(db[first : first + scenarios_per_shard], shard, first, str(out), config, agents)
        for shard, first in enumerate(range(0, len(db), scenarios_per_shard))
    ]
    infos = list(executor.map(_run_shard, tasks, desc="characterize"))
    skipped = sum(int(info.get("skipped_unobserved", 0)) for info in infos)
    if skipped:
        print(
            f"characterize: skipped {skipped} focal agent(s) never valid in their history window "
            f"(no features can describe them); see characterize_report({str(out)!r})",
            file=sys.stderr,
        )
    logger.debug(
        "characterized %d agents in %d shards of %s", sum(i.get("rows", 0) for i in infos), len(tasks), out
    )
    return out


def characterize_report(out_dir: str | os.PathLike[str]) -> dict[str, int]:
    """Totals of a finished ``characterize_database`` folder, from its done markers.

    Returns:
        ``{"shards", "scenarios", "rows", "skipped_unobserved"}``: part files, scenarios read,
        agents characterized, and focal agents skipped because they have no valid step in their
        history window.
    """
    out = Path(out_dir)
    totals = {"shards": 0, "scenarios": 0, "rows": 0, "skipped_unobserved": 0}
    for part in sorted(out.glob("part-*.parquet")):
        marker = read_marker(marker_path(part))
        if marker is None:
            continue
        info = marker.get("info", {})
        totals["shards"] += 1
        for key in ("scenarios", "rows", "skipped_unobserved"):
            totals[key] += int(info.get(key, 0))
    return totals
