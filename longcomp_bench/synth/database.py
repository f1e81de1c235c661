"""Writing the synthetic dataset as a ScenarioNet database, sharded, resumable and deterministic.

Layout (ScenarioNet's multi-worker layout)::

    out/
      dataset_summary.pkl, dataset_mapping.pkl   root index pointing into the shards
      synth_config.json                          seed, count, shard size, generator config
      shard_00000/ dataset_summary.pkl, dataset_mapping.pkl, sd_longcomp-synth_<version>_<id>.pkl ...
      shard_00001/ ...

Shard ``k`` holds scenarios ``k * shard_size ..``; its content depends only on the seed, those
indices and the config, so the files are identical whatever the worker count or executor. A
finished shard carries a done marker and is skipped when the job is run again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.database import merge_databases, write_database
from longcomp_bench.parallel import Executor, SequentialExecutor
from longcomp_bench.synth.config import SYNTH_DATASET, SynthConfig
from longcomp_bench.synth.generator import generate

CONFIG_FILE: Final = "synth_config.json"
DONE_MARKER: Final = ".synth_done.json"
DEFAULT_SHARD_SIZE: Final = 256  # scenarios per shard (a multiple of the default batch size)
SIMULATION_BLOCK: Final = 64  # scenarios a shard simulates together (a worker peaks near 0.3 GB)
_FLOAT_DTYPES: Final = {"float32": np.float32, "float64": np.float64}


def shard_name(index: int) -> str:
    """Folder name of shard ``index`` of a generated database."""
    return f"shard_{index:05d}"


def _manifest(
    n_scenarios: int, seed: int, config: SynthConfig, shard_size: int, float_dtype: str
) -> dict[str, Any]:
    return {
        "dataset": SYNTH_DATASET,
        "version": config.version,
        "seed": int(seed),
        "num_scenarios": int(n_scenarios),
        "shard_size": int(shard_size),
        "float_dtype": float_dtype,
        "config_fingerprint": config.fingerprint(),
        "config": config.to_dict(),
    }


def _write_shard(job: dict[str, Any]) -> str:
    """Generate and write one shard (module level, so process and Ray workers can run it)."""
    folder = Path(job["folder"])
    marker = folder / DONE_MARKER
    expected = {k: job[k] for k in ("seed", "start", "count", "config_fingerprint", "version", "float_dtype")}
    if marker.exists():
        try:
            done = json.loads(marker.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            done = None
        if done == expected:
            return str(folder)
    config: SynthConfig = job["config"]
    # Shards simulate in blocks of SIMULATION_BLOCK: faster than small blocks, and the
    # scenarios are the same whatever the block size.
    block = max(config.batch_size, SIMULATION_BLOCK)
    scenarios = generate(job["count"], seed=job["seed"], config=config, start=job["start"], block_size=block)
    # Generated scenarios are valid by construction (the synth tests validate them), so the
    # writer skips its per-scenario validation pass.
    write_database(
        scenarios, folder, float_dtype=_FLOAT_DTYPES[job["float_dtype"]], progress=False, validate=False
    )
    atomic_write_text(marker, json.dumps(expected, sort_keys=True))
    return str(folder)


def write_synthetic_database(
    out: str | os.PathLike[str],
    n_scenarios: int,
    seed: int = 0,
    config: SynthConfig = SynthConfig(),
    executor: Executor | None = None,
    *,
    shard_size: int = DEFAULT_SHARD_SIZE,
    float_dtype: str = "float32",
) -> Path:
    """Generate ``n_scenarios`` synthetic scenarios into the ScenarioNet database ``out``.

    Args:
        out: output folder (created). A folder holding another seed's or config's synthetic
            database is refused rather than mixed.
        n_scenarios: number of scenarios (indices ``0 .. n_scenarios - 1``).
        seed: dataset seed.
        config: generator configuration.
        executor: runs the shards (``longcomp_bench.parallel``); sequential by default.
        shard_size: scenarios per shard, a multiple of ``config.batch_size``.
        float_dtype: ``"float32"`` (as ScenarioNet's WOMD files) or ``"float64"``.

    Returns:
        ``out`` as a ``Path``; read it back with ``longcomp_bench.io.database.read_database``.

    Raises:
        ConfigError: bad counts or shard size, or ``out`` holds a different synthetic database.
    """
    if n_scenarios < 1:
        raise ConfigError(f"write_synthetic_database: n_scenarios must be >= 1, got {n_scenarios}")
    if shard_size < 1 or shard_size % config.batch_size:
        raise ConfigError(
            f"write_synthetic_database: shard_size {shard_size} must be a positive multiple of "
            f"config.batch_size {config.batch_size} (so shards never split a simulated block)"
        )
    if float_dtype not in _FLOAT_DTYPES:
        raise ConfigError(
            f"write_synthetic_database: float_dtype must be one of {sorted(_FLOAT_DTYPES)}, "
            f"got {float_dtype!r}"
        )
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    manifest = _manifest(n_scenarios, seed, config, shard_size, float_dtype)
    config_path = root / CONFIG_FILE
    if config_path.exists():
        try:
            previous = json.loads(config_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{config_path}: unreadable synthetic-database manifest: {exc}") from exc
        keys = ("version", "seed", "shard_size", "float_dtype", "config_fingerprint")
        if any(previous.get(k) != manifest[k] for k in keys):
            raise ConfigError(
                f"{config_path}: {root} already holds a synthetic database made with other settings "
                f"(seed {previous.get('seed')}, config {previous.get('config_fingerprint')}); "
                f"use a new folder or delete it"
            )
    jobs = []
    for k, start in enumerate(range(0, n_scenarios, shard_size)):
        jobs.append(
            {
                "folder": str(root / shard_name(k)),
                "seed": int(seed),
                "start": start,
                "count": min(shard_size, n_scenarios - start),
                "config": config,
                "config_fingerprint": manifest["config_fingerprint"],
                "version": config.version,
                "float_dtype": float_dtype,
            }
        )
    runner = executor if executor is not None else SequentialExecutor()
    folders = list(runner.map(_write_shard, jobs, desc=f"synth {root.name}"))
    merge_databases(root, [Path(f) for f in folders])
    atomic_write_text(config_path, json.dumps(manifest, indent=2, sort_keys=True))
    return root
