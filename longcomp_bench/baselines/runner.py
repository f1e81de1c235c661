"""Running a reference baseline on a frozen setting: train, predict both test splits, score them.

``run_baseline`` is what ``longcomp train`` calls. A run folder holds everything it made::

    RUN/
      run.json                    what ran: method, setting, dataset, manifest sha256, seed, configs,
                                  parameter count, timings, throughput
      predictions/test_seen.npz   submissions (the evaluator's format)
      predictions/test_unseen.npz
      evaluation.json             ``evaluate()`` on both test splits (Seen vs Unseen)
      checkpoints/, history.json, intention_points.npy, train_config.json   (learned models)
      contexts/                   the context model refit on the train split (TMN variants)

Caches of agent-centric samples live under ``cache_dir`` (default ``RUN/cache``), one folder per
(setting, split), and are reused by later runs with identical inputs (seeds, variants).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch

from longcomp_bench.baselines.common import Predictions, ScenarioSource
from longcomp_bench.baselines.cv import ConstantVelocity
from longcomp_bench.baselines.kalman import KalmanBaseline, KalmanConfig
from longcomp_bench.baselines.mtr.data import LATENT_DIM, AgentCentricConfig, AgentCentricDataset, build_cache
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.baselines.mtr.train import (
    TrainConfig,
    init_process_group,
    load_model,
    predict_cache,
    resolve_device,
    train_model,
)
from longcomp_bench.baselines.names import METHODS, PRESETS, VARIANTS
from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.core.constants import DEFAULT_DATASET, TEST_SPLITS
from longcomp_bench.core.constants import SPLIT_NAMES as ALL_SPLITS
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.parallel import Executor
from longcomp_bench.typing import Float32Array, Float64Array, Int64Array, StrArray

RUN_FORMAT: Final = "longcomp-run/1"

# The TMN gating reads the refitted latents z_e', z_s', not their labels, so one fit serves:
# the several fits that make labels stable (ContextConfig.n_fits) would only cost time here.
REFIT_CONTEXTS: Final = ContextConfig(n_fits=1)


@dataclass(frozen=True)
class RunConfig(ConfigBase):
    """Everything that defines a reference run.

    Attributes:
        method: one of ``METHODS``.
        setting: ``closed_world`` or ``open_world``.
        dataset: dataset name of the frozen split.
        version: split version (latest when None).
        data: agent-centric sample geometry (learned models).
        model: MTR hyper-parameters; for a learned method its variant is the method (build
            with ``RunConfig.create`` or ``run.replace(...)``, which set it).
        train: optimisation settings (``seed`` lives here).
        kalman: settings of the Kalman baseline.

    Raises:
        ConfigError: an unknown method, or a learned method whose ``model.variant`` is another.
    """

    method: str
    setting: str
    dataset: str = DEFAULT_DATASET
    version: str | None = None
    data: AgentCentricConfig = field(default_factory=AgentCentricConfig)
    model: MTRConfig = field(default_factory=MTRConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}; expected one of {', '.join(METHODS)}")
        if self.method in VARIANTS and self.model.variant != self.method:
            raise ConfigError(
                f"RunConfig: method {self.method!r} trains model.variant {self.method!r}, got "
                f"{self.model.variant!r}; build it with RunConfig.create(...) or run.replace(model=...), "
                "which set the variant from the method"
            )

    @classmethod
    def create(cls, method: str, setting: str, **fields: Any) -> RunConfig:
        """The configuration of ``method`` on ``setting``; ``model`` (default ``MTRConfig()``) gets the method's variant.

        Args:
            method: one of ``METHODS``.
            setting: ``closed_world`` or ``open_world``.
            **fields: any other field of ``RunConfig``.
        """
        model = fields.pop("model", None) or MTRConfig()
        if method in VARIANTS:
            model = model.with_variant(method)
        return cls(method=method, setting=setting, model=model, **fields)

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with ``changes``, built by ``create`` (so a new ``model`` gets the method's variant)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values.update(changes)
        return RunConfig.create(**values)

    @property
    def learned(self) -> bool:
        return self.method in VARIANTS

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "method": self.method,
            "setting": self.setting,
            "dataset": self.dataset,
            "version": self.version,
            "kalman": self.kalman.to_dict(),
        }
        if self.learned:
            out.update(data=self.data.to_dict(), model=self.model.to_dict(), train=self.train.to_dict())
        return out


def preset(name: str, method: str, setting: str, **overrides: Any) -> RunConfig:
    """A run configuration by budget.

    ``paper``: the paper's scale (512 map pieces, 64 neighbours, 30 epochs, batch 192); meant for a GPU.
    ``cpu``: the same ~2.5M-parameter architecture with the sample budgets cut to 128 map pieces and
    32 neighbours and batch 32, so a reference run on the synthetic benchmark fits about ten
    minutes on two CPU cores (the epochs are set by the caller).
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    if name == "paper":
        config = RunConfig.create(method, setting)
    else:
        config = RunConfig.create(
            method,
            setting,
            data=AgentCentricConfig(max_polylines=128, max_neighbors=32),
            train=TrainConfig(batch_size=32, epochs=2),
        )
    return config.replace(**overrides)


# --------------------------------------------------------------------------------------------
# Split inputs
# --------------------------------------------------------------------------------------------


def manifest_arrays(split: Any) -> tuple[StrArray, Int64Array, Float64Array]:
    """Keys and Kalman difficulty of a ``Split``'s agents.

    Returns:
        scenario_id (N,), track_id (N,) and kalman (N, 3) in metres (-1 undefined), manifest order.
    """
    table = split.manifest
    sid = np.asarray(table.column("scenario_id").to_pylist(), dtype=str)
    tid = table.column("track_id").to_numpy().astype(np.int64)
    kalman = (
        np.stack(
            [table.column(c).to_numpy().astype(np.float64) for c in ("kalman_2s", "kalman_4s", "kalman_6s")],
            axis=1,
        )
        if len(sid)
        else np.zeros((0, 3))
    )
    return sid, tid, kalman


def context_latents(
    features_path: str | os.PathLike[str],
    splits: dict[str, Any],
    model_dir: str | os.PathLike[str],
    *,
    context_config: Any = None,
    progress: bool = False,
) -> dict[str, Float32Array]:
    """``[z_e', z_s']`` of every split's agents from contexts refit on the train split only.

    The refit model is saved in ``model_dir`` (reused when it is there) so that inference on a
    split later encodes with the very same model. ``context_config`` is the ``ContextConfig`` of
    the refit (default: the stage's defaults, as the split's own labels were made).

    Returns:
        split name -> (N, 32) float32 latents in manifest order.

    Raises:
        ManifestError: an agent of a split is absent from the feature store.
    """
    from longcomp_bench.contexts import ContextModel, fit_contexts
    from longcomp_bench.evaluation.keys import AgentIndex
    from longcomp_bench.features.store import read_features

    features = read_features(features_path)
    index = AgentIndex(features.scenario_id, features.track_id, source="feature table")
    rows: dict[str, Int64Array] = {}
    for name, split in splits.items():
        sid, tid, _ = manifest_arrays(split)
        found = index.lookup(sid, tid)
        if np.any(found < 0):
            bad = int(np.flatnonzero(found < 0)[0])
            raise ManifestError(
                f"agent ({sid[bad]}, {tid[bad]}) of split {name} is not in the feature store {features_path}"
            )
        rows[name] = found
    model_path = Path(model_dir)
    done = model_path / "done.json"
    if done.is_file():
        model = ContextModel.load(model_path)
    else:
        if "train" not in rows:
            raise ConfigError("refitting the contexts needs the train split")
        model = fit_contexts(
            features,
            subset=rows["train"],
            config=context_config or REFIT_CONTEXTS,
            progress=progress,
            checkpoint_dir=model_path / "spaces",
        )
        model.save(model_path)
        atomic_write_text(done, json.dumps({"fitted_on": "train", "agents": int(len(rows["train"]))}))
    out = {}
    for name, r in rows.items():
        z_e, z_s = model.encode(features.take(r))
        out[name] = np.concatenate([z_e, z_s], axis=1).astype(np.float32)
        if out[name].shape[1] != LATENT_DIM:
            raise ConfigError(f"context latents have {out[name].shape[1]} dims, expected {LATENT_DIM}")
    return out


def _open_source(db: str | os.PathLike[str] | ScenarioSource) -> ScenarioSource:
    if isinstance(db, (str, os.PathLike)):
        from longcomp_bench.io.database import read_database

        return read_database(db)
    return db


def split_cache(
    split: Any,
    db: str | os.PathLike[str] | ScenarioSource,
    cache_dir: Path,
    config: RunConfig,
    latent: Float32Array | None,
    executor: Executor | None,
) -> Path:
    """Build (or reuse) the agent-centric cache of one split."""
    sid, tid, kalman = manifest_arrays(split)
    folder = cache_dir / f"{split.setting}-{split.split}"
    return build_cache(
        db,
        sid,
        tid,
        folder,
        config=config.data,
        kalman=kalman,
        latent=latent,
        executor=executor,
        metadata={
            "setting": split.setting,
            "split": split.split,
            "dataset": split.dataset,
            "version": split.version,
            "manifest_sha256": split.sha256,
        },
    )


# --------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------


def _write_predictions(predictions: Predictions, split: Any, method: str, path: Path) -> Path:
    return predictions.write(
        path,
        dataset=split.dataset,
        setting=split.setting,
        split=split.split,
        method=method,
        manifest_sha256=split.sha256,
    )


def _simple_predictions(config: RunConfig, split: Any, source: ScenarioSource) -> Predictions:
    forecaster = ConstantVelocity() if config.method == "constant_velocity" else KalmanBaseline(config.kalman)
    sid, tid, _ = manifest_arrays(split)
    return forecaster.predict(source, sid, tid)


def run_baseline(
    config: RunConfig,
    out: str | os.PathLike[str],
    db: str | os.PathLike[str] | ScenarioSource,
    *,
    features: str | os.PathLike[str] | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    executor: Executor | None = None,
    context_config: Any = None,
    progress: bool = True,
) -> Path:
    """Train (learned methods), predict ``test_seen`` and ``test_unseen``, write the submissions and score them.

    Args:
        config: the run.
        out: the run folder (a finished training resumes from its last checkpoint).
        db: the scenario database of the setting.
        features: the feature store of the dataset (needed by the TMN variants, whose gating reads
            context latents refit on the train split).
        splits_dir: a splits folder instead of the shipped ones.
        cache_dir: where agent-centric caches go (default ``out/cache``).
        executor: runs cache shards.
        context_config: ``ContextConfig`` of the train-split refit (TMN variants; default ``REFIT_CONTEXTS``, one fit).
        progress: progress bars on stderr.

    Returns:
        The path of ``run.json``.

    Raises:
        ManifestError: (before any work) the database lacks scenarios of the setting's splits, named.
    """
    from longcomp_bench.evaluation import evaluate
    from longcomp_bench.splits import load_splits

    run_dir = Path(out)
    run_dir.mkdir(parents=True, exist_ok=True)
    splits = load_splits(config.setting, ALL_SPLITS, config.dataset, config.version, splits_dir)
    source = _open_source(db)
    for split in splits.values():  # before any training: the package's error naming missing scenarios
        split.check_database(source)
    record: dict[str, Any] = {
        "format": RUN_FORMAT,
        "config": config.to_dict(),
        "manifest_sha256": splits["train"].sha256,
        "split_version": splits["train"].version,
        "split_sizes": {k: len(v) for k, v in splits.items()},
        "database": str(db) if isinstance(db, (str, os.PathLike)) else type(db).__name__,
        "features": str(features) if features is not None else None,
        "environment": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
        },
    }
    predictions_dir = run_dir / "predictions"
    paths: dict[str, Path] = {}
    timings: dict[str, float] = {}
    if not config.learned:
        for name in TEST_SPLITS:
            start = time.perf_counter()
            predictions = _simple_predictions(config, splits[name], source)
            timings[f"predict_{name}_s"] = time.perf_counter() - start
            paths[name] = _write_predictions(
                predictions, splits[name], config.method, predictions_dir / f"{name}.npz"
            )
        record["num_parameters"] = 0
    else:
        caches = Path(cache_dir) if cache_dir is not None else run_dir / "cache"
        if config.model.uses_tmn and features is None:
            raise ConfigError(f"{config.method} needs --features: its gating reads context latents")

        def prepare() -> dict[str, Path]:
            latents: dict[str, Float32Array | None] = dict.fromkeys(ALL_SPLITS)
            if config.model.uses_tmn:
                latents.update(
                    context_latents(
                        features,
                        splits,
                        run_dir / "contexts",
                        context_config=context_config,
                        progress=progress,
                    )
                )
            return {
                name: split_cache(splits[name], db, caches, config, latents[name], executor)
                for name in ALL_SPLITS
            }

        # Under torchrun, rank 0 refits the contexts and builds the caches; the others then find
        # them finished on disk (same fingerprints) instead of racing to write them.
        group = init_process_group(config.train.device)
        start = time.perf_counter()
        cache_paths = prepare() if group.is_main else {}
        group.barrier()
        if not group.is_main:
            cache_paths = prepare()
        timings["cache_s"] = time.perf_counter() - start
        start = time.perf_counter()
        result = train_model(
            config.model, config.train, cache_paths["train"], cache_paths["val"], run_dir, progress=progress
        )
        if not group.is_main:
            group.barrier()  # rank 0 predicts, scores and writes the record meanwhile
            return run_dir / "run.json"
        timings["train_s"] = time.perf_counter() - start
        trained_samples = sum(1 for _ in result.losses) * config.train.batch_size
        timings["train_samples_per_s"] = trained_samples / max(timings["train_s"], 1e-9)
        checkpoint = result.best_path or run_dir / "checkpoints" / "last.pt"
        device = resolve_device(config.train.device)
        model = load_model(checkpoint, device)
        record.update(
            num_parameters=model.num_parameters(),
            checkpoint=str(checkpoint.relative_to(run_dir)),
            history=result.history,
            device=str(device),
        )
        for name in TEST_SPLITS:
            dataset = AgentCentricDataset(cache_paths[name])
            start = time.perf_counter()
            predictions = predict_cache(
                model,
                dataset,
                batch_size=config.train.eval_batch_size,
                device=device,
                amp=config.train.amp,
                progress=progress,
            )
            elapsed = time.perf_counter() - start
            timings[f"predict_{name}_s"] = elapsed
            timings[f"predict_{name}_agents_per_s"] = len(dataset) / max(elapsed, 1e-9)
            paths[name] = _write_predictions(
                predictions, splits[name], config.method, predictions_dir / f"{name}.npz"
            )
    record["timings"] = timings
    record["predictions"] = {k: str(v.relative_to(run_dir)) for k, v in paths.items()}
    result = evaluate(
        {k: str(v) for k, v in paths.items()},
        setting=config.setting,
        db=db,
        dataset=config.dataset,
        version=config.version,
        splits_dir=splits_dir,
        method=config.method,
        progress=progress,
    )
    result.save(run_dir / "evaluation.json")
    record["evaluation"] = "evaluation.json"
    record["headline"] = {
        name: {m: _finite_or_none(v) for m, v in result.splits[name].headline.items()}
        for name in result.splits
    }
    record["generalization_gap"] = (
        _finite_or_none(result.comparison.gap)
        if result.comparison is not None and result.comparison.gap is not None
        else None
    )
    run_json = run_dir / "run.json"
    atomic_write_text(run_json, json.dumps(record, indent=1, default=_json_default))
    if config.learned:
        group.barrier()
    return run_json


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def read_run(run_dir: str | os.PathLike[str]) -> tuple[RunConfig, dict[str, Any]]:
    """The configuration and record of a finished run folder."""
    path = Path(run_dir) / "run.json"
    if not path.is_file():
        raise ConfigError(f"{path} not found: is {run_dir} a run folder written by 'longcomp train'?")
    record = json.loads(path.read_text())
    if record.get("format") != RUN_FORMAT:
        raise ConfigError(f"{path} has format {record.get('format')!r}, expected {RUN_FORMAT!r}")
    return RunConfig.from_dict(record["config"]), record


def predict_run(
    run_dir: str | os.PathLike[str],
    split_name: str,
    out: str | os.PathLike[str],
    db: str | os.PathLike[str] | ScenarioSource | None = None,
    *,
    splits_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    device: str | None = None,
    executor: Executor | None = None,
    progress: bool = True,
) -> Path:
    """Write a submission for one split with a finished run's model (``longcomp predict``).

    Args:
        run_dir: the run folder.
        split_name: the split to predict (any of the four).
        out: the submission file (``.npz`` or ``.parquet``).
        db: the scenario database (default: the one the run recorded).
        splits_dir: a splits folder instead of the shipped ones.
        cache_dir: where the split's cache is (default: the run's).
        device: inference device (default: the run's ``auto``).
        executor: runs cache shards.
        progress: progress bars on stderr.

    Returns:
        The submission path.

    Raises:
        ManifestError: the run's manifest changed, or the database lacks scenarios of the split.
    """
    from longcomp_bench.splits import load_splits

    run = Path(run_dir)
    config, record = read_run(run)
    db = db if db is not None else record["database"]
    wanted = (split_name,) if split_name == "train" else ("train", split_name)
    splits = load_splits(config.setting, wanted, config.dataset, config.version, splits_dir)
    split = splits[split_name]
    if split.sha256 != record["manifest_sha256"]:
        raise ManifestError(
            f"run {run} was trained on manifest {record['manifest_sha256'][:12]}..., but the "
            f"{config.setting} split found now has {split.sha256[:12]}..."
        )
    split.check_database(_open_source(db))
    if not config.learned:
        return _write_predictions(
            _simple_predictions(config, split, _open_source(db)), split, config.method, Path(out)
        )
    latent = None
    if config.model.uses_tmn:
        if record.get("features") is None:
            raise ConfigError(f"run {run} records no feature store for the context latents")
        latent = context_latents(record["features"], {split_name: split}, run / "contexts")[split_name]
    caches = Path(cache_dir) if cache_dir is not None else run / "cache"
    cache = split_cache(split, db, caches, config, latent, executor)
    torch_device = resolve_device(device or config.train.device)
    model = load_model(run / record["checkpoint"], torch_device)
    predictions = predict_cache(
        model,
        AgentCentricDataset(cache),
        batch_size=config.train.eval_batch_size,
        device=torch_device,
        amp=config.train.amp,
        progress=progress,
    )
    return _write_predictions(predictions, split, config.method, Path(out))
