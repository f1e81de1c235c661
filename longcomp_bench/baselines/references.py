"""Training every learned reference entry: MTR and its three variants on both settings, resumably.

``train_references`` is what ``longcomp train-references`` calls. It trains ``mtr``, ``mtr_tmn``,
``mtr_aux`` and ``mtr_both`` on ``closed_world`` and ``open_world`` of one frozen benchmark (every
seed asked for) with ``runner.run_baseline``, after building the data every run shares, and makes
one leaderboard entry per (setting, method)::

    OUT/
      references.json                   the plan and every run's status, steps, samples/s, peak memory, wall time
      features/                         the feature store, when a TMN variant needs one and none was given
      cache/<setting>/<preset>-plain/   agent-centric caches of the four splits (shared by the runs)
      cache/<setting>/<preset>-latent/  the same with the context latents (TMN variants)
      refit/<setting>/                  contexts refit on the setting's train split (TMN variants)
      runs/<setting>/<method>/seed-<s>/ a run folder of ``run_baseline`` (checkpoints, history.json,
                                        predictions, evaluation.json, run.json), plus
                                        reference.json: what the run is built from, and its sessions
      leaderboard/<dataset>/v<version>/<setting>/<method>.json   the entry over the method's seeds
      figures/validation_curves.png     every run's train loss and validation Brier-minFDE per epoch

Resuming: every run records in ``reference.json`` the fingerprint of its inputs (its ``RunConfig``,
the setting's manifest sha256, the database's content fingerprint and, for the TMN variants, the
feature store's and the refit's). Rerunning the same command skips the finished runs and continues
the others from their ``checkpoints/last.pt`` (bit-identically on the CPU, ``mtr.train``). A run
whose recorded inputs differ from the ones given now is refused, naming the run and what changed,
before any work: resuming it would mix two budgets or two datasets in one model.

Runs execute one after the other in this process (``parallel=1``: torch at ``threads`` threads, so
the other cores stay free), or ``parallel`` at a time in separate processes, each on the one device
(a GPU runs several small models side by side faster than one). Each run reports its samples/s
(optimisation steps only, batch loading included, validation excluded), its peak memory (resident
set on the CPU, ``torch.cuda.max_memory_allocated`` on a GPU) and its wall time.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import shutil
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from tqdm.auto import tqdm

from longcomp_bench.baselines.mtr.data import AgentCentricConfig
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.baselines.names import PRESETS, VARIANTS
from longcomp_bench.baselines.runner import ALL_SPLITS, REFIT_CONTEXTS, RunConfig, preset
from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.core.hashing import sha256_json
from longcomp_bench.core.shards import Fingerprint
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.evaluation.constants import SETTING_NAMES
from longcomp_bench.io.atomic import atomic_path, atomic_write_text
from longcomp_bench.leaderboard.schema import REFERENCE_EPOCHS
from longcomp_bench.parallel import Executor, SequentialExecutor

IDENTITY_FILE: Final = "reference.json"
IDENTITY_FORMAT: Final = "longcomp-reference-run/1"
SUMMARY_FILE: Final = "references.json"
SUMMARY_FORMAT: Final = "longcomp-references/1"
CURVES_FIGURE: Final = "figures/validation_curves.png"
DEVICES: Final = ("cpu", "cuda")
# Files a run folder of ``run_baseline`` holds once it has started training.
_RUN_MARKS: Final = ("run.json", "train_config.json", "checkpoints")


@dataclass(frozen=True)
class ReferencePlan:
    """What ``train_references`` trains.

    Attributes:
        dataset: the frozen benchmark's dataset.
        version: its split version; None: the newest one ``load_split`` finds (resolved once, at
            the start, and recorded).
        methods: learned variants, some of ``VARIANTS``.
        settings: ``closed_world`` and/or ``open_world``.
        preset: ``cpu`` or ``paper`` (``runner.preset``).
        epochs: epochs of every run; None: ``REFERENCE_EPOCHS[preset]``.
        max_steps: cap on the optimisation steps of every run (quick checks); None: whole epochs.
        seeds: training seeds; every (setting, method) is trained once per seed.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        threads: torch threads of each run.
        parallel: runs at a time; above 1, each in its own process on the one device.
        num_workers: DataLoader workers of each run.
        batch_size: replaces the preset's batch.
        model: replaces the preset's MTR architecture (its variant is set per method; tests).
        data: replaces the preset's sample geometry (tests).
        refit_config: ``ContextConfig`` of the TMN variants' train-split refit.
    """

    dataset: str = "longcomp-synth"
    version: str | None = None
    methods: tuple[str, ...] = VARIANTS
    settings: tuple[str, ...] = SETTING_NAMES
    preset: str = "cpu"
    epochs: int | None = None
    max_steps: int | None = None
    seeds: tuple[int, ...] = (0,)
    device: str = "cpu"
    threads: int = 1
    parallel: int = 1
    num_workers: int = 0
    batch_size: int | None = None
    model: MTRConfig | None = None
    data: AgentCentricConfig | None = None
    refit_config: ContextConfig = field(default_factory=lambda: REFIT_CONTEXTS)

    def __post_init__(self) -> None:
        for name, values, allowed in (
            ("methods", self.methods, VARIANTS),
            ("settings", self.settings, SETTING_NAMES),
        ):
            if not values or any(v not in allowed for v in values) or len(set(values)) != len(values):
                raise ConfigError(
                    f"{name} {list(values)}: expected distinct values among {', '.join(allowed)}"
                )
        if self.preset not in PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; expected one of {', '.join(PRESETS)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ConfigError(f"seeds {list(self.seeds)}: expected distinct non-negative integers")
        if self.device.split(":")[0] not in DEVICES:
            raise ConfigError(f"device {self.device!r}: expected cpu, cuda or cuda:N")
        for name in ("epochs", "max_steps", "batch_size"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"{name} must be positive, got {value}")
        for name in ("threads", "parallel"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.num_workers < 0:
            raise ConfigError(f"num_workers must not be negative, got {self.num_workers}")

    @property
    def run_epochs(self) -> int:
        """Epochs every run trains: ``epochs``, else the preset's reference budget."""
        return self.epochs if self.epochs is not None else REFERENCE_EPOCHS[self.preset]

    def run_config(self, method: str, setting: str, seed: int, version: str) -> RunConfig:
        """The ``RunConfig`` of one run."""
        config = preset(self.preset, method, setting, dataset=self.dataset, version=version)
        changes: dict[str, Any] = {
            "seed": seed,
            "epochs": self.run_epochs,
            "max_steps": self.max_steps,
            "device": self.device,
            "num_workers": self.num_workers,
        }
        if self.batch_size is not None:
            changes["batch_size"] = self.batch_size
        config = replace(config, train=replace(config.train, **changes))
        if self.data is not None:
            config = replace(config, data=self.data)
        if self.model is not None:
            config = config.replace(model=self.model)  # sets the method's variant
        return config

    def command(
        self,
        db: str | os.PathLike[str],
        out: str | os.PathLike[str],
        version: str,
        features: str | os.PathLike[str] | None = None,
    ) -> str:
        """The ``longcomp train-references`` command line of this plan (recorded in the entries)."""
        words = [
            "longcomp train-references",
            f"--dataset {self.dataset}",
            f"--version {version}",
            f"--db {db}",
        ]
        if features is not None:
            words.append(f"--features {features}")
        words += [f"--out {out}", f"--preset {self.preset}", f"--epochs {self.run_epochs}"]
        if self.max_steps is not None:
            words.append(f"--max-steps {self.max_steps}")
        if self.batch_size is not None:
            words.append(f"--batch-size {self.batch_size}")
        words += [
            "--seeds " + " ".join(map(str, self.seeds)),
            f"--device {self.device}",
            f"--threads {self.threads}",
            f"--parallel {self.parallel}",
        ]
        if tuple(self.methods) != VARIANTS:
            words.append("--methods " + " ".join(self.methods))
        if tuple(self.settings) != SETTING_NAMES:
            words.append("--settings " + " ".join(self.settings))
        return " ".join(words)


@dataclass(frozen=True)
class RunStats:
    """How one run went in this invocation.

    Attributes:
        setting, method, seed: which run.
        run_dir: its folder.
        status: ``trained`` (trained and scored now), ``skipped`` (finished before, inputs unchanged).
        steps: optimisation steps of the run in total; ``steps_now``: of them, trained now.
        epochs_trained: epochs in its history.
        samples_per_s: training samples per second of the steps trained now (None without any);
            ``samples_per_cpu_s``: per CPU-second of the process (all its threads).
        train_s: wall seconds of the steps trained now (``train_cpu_s``: CPU seconds of the process
            meanwhile, all its threads); ``wall_s``: of the whole run now
            (data reuse, training, validation, prediction, scoring); ``cpu_s``: CPU seconds of
            this process meanwhile (all its threads; 0 for a skipped run).
        peak_memory_bytes: peak resident set (CPU) or ``torch.cuda.max_memory_allocated`` (GPU)
            during the run; ``memory_kind`` says which (``rss``, ``rss_process``: the
            process's peak so far, where the peak could not be reset; ``cuda_allocated``).
        val_brier_min_fde: best validation Brier-minFDE of its history.
    """

    setting: str
    method: str
    seed: int
    run_dir: str
    status: str
    steps: int = 0
    steps_now: int = 0
    epochs_trained: int = 0
    samples_per_s: float | None = None
    samples_per_cpu_s: float | None = None
    train_s: float = 0.0
    train_cpu_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    peak_memory_bytes: int | None = None
    memory_kind: str = ""
    val_brier_min_fde: float | None = None

    def line(self) -> str:
        """One line for the terminal."""
        head = f"{self.method} {self.setting} seed {self.seed}: {self.status}"
        if self.status == "skipped":
            return f"{head} ({self.steps} steps, finished before)"
        speed = (
            "no step left"
            if self.samples_per_s is None
            else f"{self.samples_per_s:.1f} samples/s"
            + ("" if self.samples_per_cpu_s is None else f" ({self.samples_per_cpu_s:.1f} per CPU-second)")
        )
        memory = (
            f"peak {self.memory_kind} {self.peak_memory_bytes / 2**30:.2f} GiB"
            if self.peak_memory_bytes is not None
            else "peak memory unknown"
        )
        return (
            f"{head}, {self.steps_now} of {self.steps} steps now, {speed}, {memory}, wall {self.wall_s:.0f} s"
            + (
                ""
                if self.val_brier_min_fde is None
                else f", best val Brier-minFDE {self.val_brier_min_fde:.3f}"
            )
        )


@dataclass(frozen=True)
class ReferencesResult:
    """What ``train_references`` wrote.

    Attributes:
        out: the work folder.
        version: the split version trained on.
        runs: every run's stats, in plan order.
        entries: the leaderboard entry files written.
        figure: the validation-curve figure.
    """

    out: Path
    version: str
    runs: tuple[RunStats, ...]
    entries: tuple[Path, ...]
    figure: Path | None


# ------------------------------------------------------------------------------------------------
# Inputs and identities
# ------------------------------------------------------------------------------------------------


def newest_version(
    dataset: str, settings: Sequence[str], splits_dir: str | os.PathLike[str] | None = None
) -> str:
    """The newest split version of ``dataset`` that ``load_split`` finds for every one of ``settings``.

    Raises:
        ManifestError: a setting has no registered split of ``dataset``.
    """
    from longcomp_bench.splits.api import available_splits, search_dirs

    common: set[str] | None = None
    for setting in settings:
        found = {
            e.version
            for _, e in available_splits(splits_dir)
            if e.dataset == dataset and e.setting == setting
        }
        common = found if common is None else common & found
    if not common:
        searched = ", ".join(str(d) for d in search_dirs(splits_dir))
        raise ManifestError(f"no split version of {dataset} covers {', '.join(settings)} in {searched}")
    return max(common, key=int)


def feature_store_fingerprint(features: str | os.PathLike[str]) -> str:
    """sha256 over a feature store's schema and part files (content, by name), not its job records."""
    from longcomp_bench.features.store import PART_GLOB, SCHEMA_FILE

    root = Path(features)
    parts = sorted(root.glob(PART_GLOB))
    if not parts:
        raise ConfigError(
            f"feature store {root} holds no {PART_GLOB} file; build it with `longcomp characterize`"
        )
    files = [root / SCHEMA_FILE, *parts] if (root / SCHEMA_FILE).is_file() else parts
    return Fingerprint("feature-store", 1).add_files(files).hexdigest()


def run_identity(
    config: RunConfig, manifest_sha256: str, database: str, features: str | None, refit: ContextConfig | None
) -> dict[str, Any]:
    """Everything a run's result depends on, as JSON (``features`` and ``refit`` only for TMN variants)."""
    uses_tmn = config.model.uses_tmn
    return {
        "config": config.to_dict(),
        "manifest_sha256": manifest_sha256,
        "database": database,
        "features": features if uses_tmn else None,
        "refit": asdict(refit) if uses_tmn and refit else None,
    }


def _differences(old: Any, new: Any, path: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for key in sorted(set(old) | set(new), key=str):
            out += _differences(old.get(key), new.get(key), f"{path}.{key}" if path else str(key))
        return out
    if json.dumps(old, sort_keys=True, default=str) == json.dumps(new, sort_keys=True, default=str):
        return []

    def short(v: Any) -> str:
        text = json.dumps(v, default=str)
        return text[:19] + '..."' if isinstance(v, str) and len(v) > 24 else text

    return [f"{path or 'inputs'}: {short(old)} -> {short(new)}"]


def read_identity(run_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """A run folder's ``reference.json``, None when absent."""
    path = Path(run_dir) / IDENTITY_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(
            f"{path} is unreadable ({exc}); remove the run folder {run_dir} to start it over"
        ) from exc
    if data.get("format") != IDENTITY_FORMAT:
        raise ConfigError(f"{path} has format {data.get('format')!r}, expected {IDENTITY_FORMAT!r}")
    return data


def check_run_folder(
    run_dir: str | os.PathLike[str], label: str, identity: Mapping[str, Any], *, unknown: Sequence[str] = ()
) -> bool:
    """Whether ``run_dir`` holds a finished run of exactly ``identity`` (False: new or unfinished).

    Args:
        run_dir: the run folder.
        label: names the run in messages.
        identity: ``run_identity`` of the run as planned now.
        unknown: keys of ``identity`` not known yet, left out of the comparison (a check made
            before the inputs they stand for are built).

    Raises:
        ConfigError: the folder holds (part of) a run of other inputs, or one this module did not
            start; the message names the run and what changed.
    """
    root = Path(run_dir)
    recorded = read_identity(root)
    if recorded is None:
        started = [m for m in _RUN_MARKS if (root / m).exists()]
        if started:
            raise ConfigError(
                f"run {label} in {root}: the folder holds a run ({', '.join(started)}) that records no inputs "
                f"({IDENTITY_FILE}); it cannot be resumed safely: remove the folder or choose another --out"
            )
        return False
    if unknown:
        changed = _differences(
            {k: v for k, v in recorded.get("identity", {}).items() if k not in unknown},
            {k: v for k, v in identity.items() if k not in unknown},
        )
    else:
        changed = (
            []
            if recorded.get("fingerprint") == sha256_json(identity)
            else _differences(recorded.get("identity", {}), dict(identity)) or ["fingerprint differs"]
        )
    if changed:
        shown = "; ".join(changed[:6]) + (f"; and {len(changed) - 6} more" if len(changed) > 6 else "")
        raise ConfigError(
            f"run {label} in {root} was started from other inputs ({shown}): resuming it "
            "would mix them in one model. Rerun with the original inputs, use another --out, or remove the folder "
            "to train it afresh"
        )
    return recorded.get("status") == "done" and all(
        (root / f).is_file() for f in ("run.json", "evaluation.json")
    )


def _write_identity(
    run_dir: Path, identity: Mapping[str, Any], status: str, sessions: Sequence[Mapping[str, Any]]
) -> None:
    record = {
        "format": IDENTITY_FORMAT,
        "fingerprint": sha256_json(identity),
        "status": status,
        "identity": dict(identity),
        "sessions": list(sessions),
    }
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / IDENTITY_FILE, json.dumps(record, indent=1, default=str))


# ------------------------------------------------------------------------------------------------
# Memory
# ------------------------------------------------------------------------------------------------


def _proc_status_kib(field_name: str) -> int | None:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(field_name + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def reset_peak_rss() -> bool:
    """Reset this process' peak resident set (Linux: ``/proc/self/clear_refs``); whether it worked."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as fh:
            fh.write("5")
    except OSError:
        return False
    return True


def peak_rss_bytes() -> int:
    """This process' peak resident set in bytes (``VmHWM``, else ``getrusage``)."""
    kib = _proc_status_kib("VmHWM")
    if kib is not None:
        return kib * 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if platform.system() == "Darwin" else peak * 1024)


class _PeakMemory:
    """Peak memory of the enclosed work: RSS on the CPU, allocated CUDA memory on a GPU."""

    def __init__(self, device: str) -> None:
        self.cuda = device.startswith("cuda")
        self.kind = "cuda_allocated" if self.cuda else "rss"
        self.peak: int | None = None

    def __enter__(self) -> _PeakMemory:
        if self.cuda:
            import torch

            torch.cuda.reset_peak_memory_stats()
        elif not reset_peak_rss():
            self.kind = "rss_process"
        return self

    def __exit__(self, *exc: object) -> None:
        if self.cuda:
            import torch

            self.peak = int(torch.cuda.max_memory_allocated())
        else:
            self.peak = peak_rss_bytes()


# ------------------------------------------------------------------------------------------------
# One run
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _RunTask:
    setting: str
    method: str
    seed: int
    config: RunConfig
    run_dir: str
    db: str
    features: str | None
    splits_dir: str | None
    cache_dir: str
    refit_dir: str | None
    context_config: ContextConfig
    identity: dict[str, Any]
    threads: int
    progress: bool

    @property
    def label(self) -> str:
        return f"{self.method}/{self.setting}/seed-{self.seed}"


def _history(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "history.json"
    if not path.is_file():
        return []
    return list(json.loads(path.read_text(encoding="utf-8")))


def _best(history: Sequence[Mapping[str, Any]], key: str = "val_brier_min_fde") -> float | None:
    values = [
        float(h[key]) for h in history if isinstance(h.get(key), (int, float)) and math.isfinite(h[key])
    ]
    return min(values) if values else None


def _seed_contexts(refit_dir: Path, run_dir: Path) -> None:
    """Give a TMN run the setting's finished train-split refit (deterministic: identical to its own)."""
    target = run_dir / "contexts"
    if (target / "done.json").is_file() or not (refit_dir / "done.json").is_file():
        return
    if target.exists():
        shutil.rmtree(target)  # an unfinished refit of its own
    shutil.copytree(refit_dir, target)


def train_one(task: _RunTask) -> RunStats:
    """Train (or continue), predict and score one run; record its identity and this session's figures."""
    import torch

    from longcomp_bench.baselines.runner import run_baseline
    from longcomp_bench.contexts.model import ContextFallbackWarning

    run_dir = Path(task.run_dir)
    recorded = read_identity(run_dir)
    sessions = list(recorded.get("sessions", [])) if recorded else []
    _write_identity(run_dir, task.identity, "training", sessions)
    if task.refit_dir is not None:
        _seed_contexts(Path(task.refit_dir), run_dir)
    before = _history(run_dir)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(task.threads)
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        with _PeakMemory(task.config.train.device) as memory, warnings.catch_warnings():
            # Small types of a train-split refit fall back to PCA with a warning the labels' build reported.
            warnings.simplefilter("ignore", ContextFallbackWarning)
            run_baseline(
                task.config,
                run_dir,
                task.db,
                features=task.features,
                splits_dir=task.splits_dir,
                cache_dir=task.cache_dir,
                context_config=task.context_config,
                progress=task.progress,
            )
    finally:
        torch.set_num_threads(threads_before)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    history = _history(run_dir)
    new = history[len(before) :]
    steps = int(history[-1]["steps"]) if history else 0
    steps_now = steps - (int(before[-1]["steps"]) if before else 0)
    train_s = float(sum(h.get("train_s", 0.0) for h in new))
    train_cpu_s = float(sum(h.get("train_cpu_s", 0.0) for h in new))
    samples = steps_now * task.config.train.batch_size
    samples_per_s = samples / train_s if samples and train_s > 0 else None
    samples_per_cpu_s = samples / train_cpu_s if samples and train_cpu_s > 0 else None
    stats = RunStats(
        setting=task.setting,
        method=task.method,
        seed=task.seed,
        run_dir=str(run_dir),
        status="trained",
        steps=steps,
        steps_now=steps_now,
        epochs_trained=len(history),
        samples_per_s=samples_per_s,
        samples_per_cpu_s=samples_per_cpu_s,
        train_s=train_s,
        train_cpu_s=train_cpu_s,
        wall_s=wall,
        cpu_s=cpu,
        peak_memory_bytes=memory.peak,
        memory_kind=memory.kind,
        val_brier_min_fde=_best(history),
    )
    session = {
        key: value
        for key, value in asdict(stats).items()
        if key not in ("setting", "method", "seed", "run_dir", "status")
    }
    session.update(threads=task.threads, cpus=os.cpu_count(), ended=time.time())
    _write_identity(run_dir, task.identity, "done", [*sessions, session])
    return stats


def _skipped(task: _RunTask) -> RunStats:
    history = _history(Path(task.run_dir))
    return RunStats(
        setting=task.setting,
        method=task.method,
        seed=task.seed,
        run_dir=task.run_dir,
        status="skipped",
        steps=int(history[-1]["steps"]) if history else 0,
        epochs_trained=len(history),
        val_brier_min_fde=_best(history),
    )


def _process_map(tasks: Sequence[_RunTask], parallel: int) -> Iterator[RunStats]:
    """``train_one`` over ``tasks``, ``parallel`` separate processes at a time, as they finish.

    One fresh process per run (spawned: no torch state is forked), so each run's peak memory is its own;
    the workers end with this process, even when it is killed (``parallel.exit_with_parent``).
    """
    import concurrent.futures as cf
    import multiprocessing as mp

    from longcomp_bench.parallel import exit_with_parent

    on_main_thread = threading.current_thread() is threading.main_thread()
    # A fresh process per run returns each run's memory (Python 3.11+; on 3.10 workers are reused).
    fresh: dict[str, Any] = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
    with cf.ProcessPoolExecutor(
        parallel, mp.get_context("spawn"), exit_with_parent, (os.getpid(), on_main_thread), **fresh
    ) as pool:
        futures = [pool.submit(train_one, task) for task in tasks]
        for future in cf.as_completed(futures):
            yield future.result()


# ------------------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------------------


def plot_curves(
    histories: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]],
    path: str | os.PathLike[str],
    *,
    title: str = "",
) -> Path:
    """Train loss and validation Brier-minFDE6 (metres) per epoch as a PNG: a row per group, a line per run.

    Args:
        histories: group (a setting) -> run label -> its ``history.json`` records.
        path: the PNG to write (atomically).
        title: the figure's title.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        max(len(histories), 1), 2, figsize=(10.0, 3.2 * max(len(histories), 1)), squeeze=False
    )
    for (loss_ax, val_ax), (group, runs) in zip(axes, histories.items()):
        for label, history in runs.items():
            epochs = [int(h["epoch"]) + 1 for h in history]
            loss_ax.plot(epochs, [h.get("loss", math.nan) for h in history], marker="o", ms=3, label=label)
            val_ax.plot(
                epochs, [h.get("val_brier_min_fde", math.nan) for h in history], marker="o", ms=3, label=label
            )
        for ax, name in ((loss_ax, "mean train loss"), (val_ax, "val Brier-minFDE6 (m)")):
            ax.set_title(f"{group}: {name}", fontsize=9)
            ax.set_xlabel("epoch")
            ax.grid(alpha=0.3)
        if runs:
            val_ax.legend(fontsize=7, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------------------
# The whole job
# ------------------------------------------------------------------------------------------------


def _build_features(
    db: str | os.PathLike[str], out: Path, dataset: str, version: str, executor: Executor
) -> Path:
    """The feature store of ``db`` (for the TMN refits), with the agents its frozen recipe characterized."""
    from longcomp_bench.features import FeatureConfig, characterize_database
    from longcomp_bench.frozen import FROZEN_RECIPES

    frozen = FROZEN_RECIPES.get((dataset, str(version)))
    agents = frozen.agents if frozen is not None else "tracks_to_predict"
    return characterize_database(db, out, FeatureConfig(), agents, executor)


def _prepare_setting(
    tasks: Sequence[_RunTask],
    splits: Mapping[str, Any],
    features: str | None,
    context_config: ContextConfig,
    threads: int,
    executor: Executor,
    progress: bool,
) -> None:
    """The caches of a setting's pending runs, and its train-split context refit, where ``run_baseline`` finds them.

    The runs of a setting share one sample geometry (the preset's), so one plain and one latent
    cache serve every method and seed.
    """
    import torch

    from longcomp_bench.baselines.runner import context_latents, split_cache
    from longcomp_bench.contexts.model import ContextFallbackWarning

    plain = next((t for t in tasks if not t.config.model.uses_tmn), None)
    latent = next((t for t in tasks if t.config.model.uses_tmn), None)
    shards = executor
    threads_before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ContextFallbackWarning)
            if plain is not None:
                for name in ALL_SPLITS:
                    split_cache(splits[name], plain.db, Path(plain.cache_dir), plain.config, None, shards)
            if latent is not None and latent.refit_dir is not None:
                if features is None:
                    raise ConfigError(f"{latent.config.method} needs a feature store for its context refit")
                latents = context_latents(
                    features, dict(splits), latent.refit_dir, context_config=context_config, progress=progress
                )
                for name in ALL_SPLITS:
                    split_cache(
                        splits[name], latent.db, Path(latent.cache_dir), latent.config, latents[name], shards
                    )
    finally:
        torch.set_num_threads(threads_before)


def _say(text: str, progress: bool) -> None:
    if progress:
        tqdm.write(text, file=sys.stderr)


def train_references(
    plan: ReferencePlan,
    out: str | os.PathLike[str],
    db: str | os.PathLike[str],
    *,
    features: str | os.PathLike[str] | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    executor: Executor | None = None,
    progress: bool = True,
) -> ReferencesResult:
    """Train every run of ``plan`` that is not finished, then write the entries, the figure and the summary.

    Args:
        plan: what to train.
        out: the work folder (layout in the module docstring); rerun the same call to resume.
        db: the benchmark's scenario database (``longcomp materialize`` writes a frozen one).
        features: its feature store (``longcomp characterize``), read by the TMN variants' refit;
            built in ``out/features`` when a TMN variant is planned and none is given.
        splits_dir: a splits folder instead of the shipped ones.
        cache_dir: where the shared caches go (default ``out/cache``).
        executor: builds the feature store and cache shards (default: sequential, in this process).
        progress: progress bars and per-run lines on stderr.

    Returns:
        The runs' stats, the entries and the figure.

    Raises:
        ConfigError: (before any work) a run folder holds a run of other inputs, named.
        ManifestError: (before any work) the database lacks scenarios of a split, named.
    """
    from longcomp_bench.io.database import database_fingerprint, read_database
    from longcomp_bench.splits import load_splits

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    db = str(db)
    version = (
        str(plan.version)
        if plan.version is not None
        else newest_version(plan.dataset, plan.settings, splits_dir)
    )
    splits = {s: load_splits(s, ALL_SPLITS, plan.dataset, version, splits_dir) for s in plan.settings}
    source = read_database(db)
    for setting_splits in splits.values():
        for split in setting_splits.values():
            split.check_database(source)
    configs = {
        (s, m, seed): plan.run_config(m, s, seed, version)
        for s in plan.settings
        for m in plan.methods
        for seed in plan.seeds
    }
    tmn = any(c.model.uses_tmn for c in configs.values())
    _say(f"fingerprinting the database {db}", progress)
    db_fingerprint = database_fingerprint(db)
    caches = Path(cache_dir) if cache_dir is not None else root / "cache"
    refit_config = plan.refit_config
    shards = executor if executor is not None else SequentialExecutor(progress=progress)

    def plan_tasks(features_fingerprint: str | None) -> list[_RunTask]:
        tasks = []
        for (setting, method, seed), config in configs.items():
            uses_tmn = config.model.uses_tmn
            tasks.append(
                _RunTask(
                    setting=setting,
                    method=method,
                    seed=seed,
                    config=config,
                    run_dir=str(root / "runs" / setting / method / f"seed-{seed}"),
                    db=db,
                    features=None if features is None or not uses_tmn else str(features),
                    splits_dir=None if splits_dir is None else str(splits_dir),
                    cache_dir=str(caches / setting / f"{plan.preset}-{'latent' if uses_tmn else 'plain'}"),
                    refit_dir=str(root / "refit" / setting) if uses_tmn else None,
                    context_config=refit_config,
                    identity=run_identity(
                        config,
                        splits[setting]["train"].sha256,
                        db_fingerprint,
                        features_fingerprint,
                        refit_config,
                    ),
                    threads=plan.threads,
                    progress=progress and plan.parallel == 1,
                )
            )
        return tasks

    if tmn and (features is None or not Path(features).is_dir()):
        for task in plan_tasks(None):  # refuse changed runs before the feature store is built
            check_run_folder(task.run_dir, task.label, task.identity, unknown=("features",))
        features = Path(features) if features is not None else root / "features"
        _say(f"feature store for the context refits: {features}", progress)
        _build_features(db, features, plan.dataset, version, shards)
    tasks = plan_tasks(feature_store_fingerprint(features) if tmn and features is not None else None)
    done = {
        t.label: check_run_folder(t.run_dir, t.label, t.identity) for t in tasks
    }  # refuses before any work
    pending = [t for t in tasks if not done[t.label]]
    for setting in plan.settings:
        mine = [t for t in pending if t.setting == setting]
        if mine:
            _say(
                f"{setting}: caches"
                + (
                    " and the train-split context refit" if any(t.config.model.uses_tmn for t in mine) else ""
                ),
                progress,
            )
            _prepare_setting(
                mine,
                splits[setting],
                None if features is None else str(features),
                refit_config,
                plan.threads,
                shards,
                progress,
            )

    stats: dict[str, RunStats] = {t.label: _skipped(t) for t in tasks if done[t.label]}
    for finished in stats.values():
        _say(finished.line(), progress)
    _say(
        f"{len(pending)} of {len(tasks)} runs to train on {plan.device}, {plan.parallel} at a time, "
        f"{plan.threads} torch thread(s) each",
        progress,
    )
    runs = (
        (train_one(t) for t in pending)
        if plan.parallel == 1 or len(pending) <= 1
        else _process_map(pending, min(plan.parallel, len(pending)))
    )
    with tqdm(total=len(pending), desc="reference runs", disable=not progress, file=sys.stderr) as bar:
        for result in runs:
            stats[f"{result.method}/{result.setting}/seed-{result.seed}"] = result
            bar.update(1)
            _say(result.line(), progress)
            _write_summary(
                root, plan, version, db, features, [stats[t.label] for t in tasks if t.label in stats]
            )

    ordered = [stats[t.label] for t in tasks]
    command = plan.command(db, root, version, features if tmn else None)
    entries = _write_entries(root, plan, tasks, ordered, command, splits_dir)
    curves = {
        s: {f"{t.method} seed {t.seed}": _history(Path(t.run_dir)) for t in tasks if t.setting == s}
        for s in plan.settings
    }
    figure = plot_curves(
        curves, root / CURVES_FIGURE, title=f"{plan.dataset} v{version}, preset {plan.preset}"
    )
    _write_summary(root, plan, version, db, features, ordered, entries, figure)
    return ReferencesResult(
        out=root, version=version, runs=tuple(ordered), entries=tuple(entries), figure=figure
    )


def _budget(
    plan: ReferencePlan, configs: Sequence[RunConfig], runs: Sequence[RunStats], device: str
) -> dict[str, Any]:
    steps = {r.steps for r in runs}
    epochs = {r.epochs_trained for r in runs}
    if len(steps) != 1 or len(epochs) != 1:
        raise ConfigError(
            f"the seeds of {runs[0].method} on {runs[0].setting} trained different budgets "
            f"(steps {sorted(steps)}, epochs {sorted(epochs)})"
        )
    train = configs[0].train
    return {
        "preset": plan.preset,
        "epochs": train.epochs,
        "max_steps": train.max_steps,
        "epochs_trained": epochs.pop(),
        "steps": steps.pop(),
        "batch_size": train.batch_size,
        "n_seeds": len(runs),
        "device": device,
    }


def _write_entries(
    root: Path,
    plan: ReferencePlan,
    tasks: Sequence[_RunTask],
    stats: Sequence[RunStats],
    command: str,
    splits_dir: str | os.PathLike[str] | None,
) -> list[Path]:
    from longcomp_bench.leaderboard import entry_from_runs, write_entry

    written = []
    for setting in plan.settings:
        for method in plan.methods:
            mine = [(t, s) for t, s in zip(tasks, stats) if t.setting == setting and t.method == method]
            records = [
                json.loads((Path(t.run_dir) / "run.json").read_text(encoding="utf-8")) for t, _ in mine
            ]
            budget = _budget(
                plan, [t.config for t, _ in mine], [s for _, s in mine], str(records[0].get("device"))
            )
            data = mine[0][0].config.data
            notes = (
                f"longcomp train-references: preset {plan.preset} ({data.max_polylines} map pieces, "
                f"{data.max_neighbors} neighbours, batch {budget['batch_size']}), {budget['epochs_trained']} "
                f"epoch(s), {budget['steps']} steps per seed"
                + (f" (capped at {budget['max_steps']})" if budget["max_steps"] is not None else "")
                + f", {budget['n_seeds']} seed(s), on {budget['device']}; the best-validation "
                "Brier-minFDE checkpoint."
            )
            entry = entry_from_runs(
                [t.run_dir for t, _ in mine],
                command=command,
                splits_dir=splits_dir,
                notes=notes,
                budget=budget,
            )
            written.append(write_entry(entry, root / "leaderboard"))
    return written


def _write_summary(
    root: Path,
    plan: ReferencePlan,
    version: str,
    db: str,
    features: Any,
    runs: Sequence[RunStats],
    entries: Sequence[Path] = (),
    figure: Path | None = None,
) -> None:
    record = {
        "format": SUMMARY_FORMAT,
        "dataset": plan.dataset,
        "version": version,
        "database": db,
        "features": None if features is None else str(features),
        "plan": {k: v for k, v in asdict(plan).items() if k not in ("model", "data", "refit_config")},
        "runs": [asdict(r) for r in runs],
        "entries": [str(p) for p in entries],
        "figure": None if figure is None else str(figure),
    }
    atomic_write_text(root / SUMMARY_FILE, json.dumps(record, indent=1, default=str))
