"""The whole benchmark end to end on built-in data: ``longcomp demo`` / ``make demo``.

``run_demo(out)`` runs nine stages, each with a progress bar and a timing, and writes everything
under ``out``::

    OUT/
      demo.json             what ran: scale, seed, source, plan, every stage's status and timing
      db/                   1. the synthetic ScenarioNet database (absent with db=...)
      features/             2. ego/social vectors and Kalman difficulty (longcomp characterize)
      contexts/             3. context labels, model and report (longcomp label)
      splits/               4. closed-world and open-world manifests (registry.json at the root)
      split_check.json      4. the rebuild compared with the frozen longcomp-synth v1 manifests
      runs/<scale>/<setting>/<method>/   5.-6. run folders: predictions, evaluation.json, run.json
      cache/, refit/        5. agent-centric caches and the train-split context refits (TMN variants)
      results.md, results.json           7. the paper-style table
      figures/              8. context, split-composition and results figures
      leaderboard/          9. a leaderboard entry per run and its rendered page
      report.html           9. one self-contained page with all of the above
      logs/                 tracebacks of failed stages

Every stage is resumable through the stages' own markers: the database shards, feature parts,
fitted context spaces and caches that are already complete are skipped, and a run whose
``run.json`` records the same configuration and manifest is not run again. So re-running the
same command after an interruption continues where it stopped, and re-running a finished demo
only re-renders the table, the figures and the report.

A stage that fails (for instance a holdout that cannot be built from too few agents) does not
crash the demo: its error is reported, the stages that need its outputs are skipped, the others
still run, and the report says what happened.
"""

from __future__ import annotations

import html
import json
import os
import re
import shlex
import shutil
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from tqdm.auto import tqdm

from longcomp_bench.baselines.mtr.data import AgentCentricConfig
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.baselines.names import METHODS, SIMPLE_METHODS, VARIANTS
from longcomp_bench.baselines.runner import REFIT_CONTEXTS, RunConfig, preset
from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.demo_report import DemoTable
from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import SETTING_NAMES
from longcomp_bench.evaluation.stratify import MIN_CLASS_AGENTS
from longcomp_bench.frozen import recipe as frozen_recipe
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.parallel import Executor, ProcessExecutor, SequentialExecutor

DEMO_FORMAT: Final = "longcomp-demo/1"
SCALES: Final = ("quick", "default", "full")
AGENT_CHOICES: Final = ("auto", "tracks_to_predict", "all")

SYNTH_DATASET: Final = "longcomp-synth"
SPLIT_VERSION: Final = "1"  # the demo registers its own splits as version 1 of its dataset, in OUT/splits
# The default plan rebuilds longcomp-synth v1 (1,500 scenarios, v1's context and split
# configuration), so its manifests can be compared with the shipped ones.
MIRRORED: Final = frozen_recipe(SYNTH_DATASET, SPLIT_VERSION)
BENCHMARK_SCENARIOS: Final = 1500  # size of the frozen longcomp-synth v1 benchmark (seed 0)
QUICK_SCENARIOS: Final = 200
BENCHMARK_SEED: Final = 0

# --db: characterize every agent when the database's scenarios hold fewer tracks_to_predict than
# this on average (UniTraj windows have one, ScenarioNet's nuScenes none); WOMD has up to 8.
MIN_TRACKS_TO_PREDICT: Final = 2.0
TRACKS_TO_PREDICT_SAMPLE: Final = 200  # scenarios, evenly spread over the database, inspected for that rule

# Short training of the learned methods (quick and default scales): optimisation steps of the
# `cpu` preset's batch of 32 samples, in one epoch.
QUICK_MAX_STEPS: Final = 12
DEFAULT_MAX_STEPS: Final = 40
DEMO_METHODS: Final = ("constant_velocity", "kalman", "mtr", "mtr_both")
# Train-split context refit of the TMN variants at the quick and default scales: the labelling
# stage's model, with fewer epochs (the stage's defaults are 100 and 50).
DEMO_REFIT_PRETRAIN_EPOCHS: Final = 20
DEMO_REFIT_DEC_EPOCHS: Final = 5
PROJECTIONS: Final = ("auto", "umap", "pca")
RUN_THREADS: Final = 1  # torch threads per run: on two shared cores one thread per process is fastest

STAGE_TITLES: Final = {
    "synth": "synthetic database",
    "characterize": "characterize",
    "label": "label contexts",
    "splits": "closed-world and open-world splits",
    "baselines": "baselines (train, predict, score)",
    "evaluate": "evaluate",
    "table": "paper-style table",
    "figures": "figures",
    "report": "HTML report",
}
STAGES: Final = tuple(STAGE_TITLES)


# ------------------------------------------------------------------------------------------------
# Plans
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DemoPlan:
    """What one scale of the demo runs.

    Attributes:
        scale: ``quick``, ``default`` or ``full`` (a name; the fields below are what counts).
        n_scenarios: synthetic scenarios generated (unused with a user's database).
        methods: baselines run on both settings, in this order.
        preset: ``longcomp_bench.baselines.runner.preset`` of the learned methods.
        epochs: training epochs; None keeps the preset's.
        max_steps: optimisation steps per learned run; None: no cap (whole epochs).
        label_config: the labelling stage's ``ContextConfig`` (its seed is replaced by the demo's).
        refit_config: ``ContextConfig`` of the TMN variants' train-split refit (seed replaced too).
        model: MTR architecture instead of the preset's (its variant is set per method).
        data: agent-centric sample geometry instead of the preset's.
        projection: 2-D projection of the context latents in the figures: ``auto`` (UMAP when
            installed, else PCA), ``umap`` or ``pca``.
        min_class_agents: scored agents a difficulty class needs in both test splits of every
            method of a setting to enter the table's balanced values (``EvalConfig.min_class_agents``).
    """

    scale: str
    n_scenarios: int
    methods: tuple[str, ...] = DEMO_METHODS
    preset: str = "cpu"
    epochs: int | None = 1
    max_steps: int | None = DEFAULT_MAX_STEPS
    label_config: ContextConfig = field(default_factory=lambda: MIRRORED.context_config)
    refit_config: ContextConfig = field(default_factory=lambda: REFIT_CONTEXTS)
    model: MTRConfig | None = None
    data: AgentCentricConfig | None = None
    projection: str = "auto"
    min_class_agents: int = MIN_CLASS_AGENTS

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ConfigError(f"demo methods {list(self.methods)}: expected some of {', '.join(METHODS)}")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"demo methods {list(self.methods)} repeat a method")
        if self.n_scenarios < 1:
            raise ConfigError(f"the demo needs at least one scenario, got {self.n_scenarios}")
        if self.projection not in PROJECTIONS:
            raise ConfigError(f"projection must be one of {', '.join(PROJECTIONS)}, got {self.projection!r}")
        if self.min_class_agents < 1:
            raise ConfigError(f"min_class_agents must be >= 1, got {self.min_class_agents}")

    @property
    def learned(self) -> tuple[str, ...]:
        return tuple(m for m in self.methods if m in VARIANTS)

    def budget(self) -> str:
        """One line on what the learned methods were trained with."""
        if not self.learned:
            return "Only untrained baselines were run."
        config = self.run_config(self.learned[0], SETTING_NAMES[0], SYNTH_DATASET, SPLIT_VERSION, 0)
        steps = (
            f"at most {self.max_steps} optimisation steps of batch {config.train.batch_size} "
            f"({self.max_steps * config.train.batch_size:,} samples) in {config.train.epochs} epoch(s)"
            if self.max_steps is not None
            else f"{config.train.epochs} epoch(s) of batch {config.train.batch_size}"
        )
        text = (
            f"Learned methods: preset '{self.preset}' ({config.data.max_polylines} map pieces, "
            f"{config.data.max_neighbors} neighbours), {steps}, {RUN_THREADS} torch thread per run"
        )
        if any(
            self.run_config(m, SETTING_NAMES[0], SYNTH_DATASET, SPLIT_VERSION, 0).model.uses_tmn
            for m in self.learned
        ):
            text += (
                f"; TMN latents from contexts refit on each train split (pretraining <= "
                f"{self.refit_config.pretrain_epochs} epochs, DEC <= {self.refit_config.dec_epochs})"
            )
        return text + "."

    def run_config(self, method: str, setting: str, dataset: str, version: str, seed: int) -> RunConfig:
        """The ``RunConfig`` of one method on one setting."""
        config = preset(self.preset, method, setting, dataset=dataset, version=version)
        changes: dict[str, Any] = {"seed": seed, "max_steps": self.max_steps}
        if self.epochs is not None:
            changes["epochs"] = self.epochs
        config = replace(config, train=replace(config.train, **changes))
        if self.data is not None:
            config = replace(config, data=self.data)
        if self.model is not None:
            config = config.replace(model=self.model)  # RunConfig sets the method's variant
        return config

    def to_dict(self) -> dict[str, Any]:
        return {
            "scale": self.scale,
            "n_scenarios": self.n_scenarios,
            "methods": list(self.methods),
            "preset": self.preset,
            "epochs": self.epochs,
            "max_steps": self.max_steps,
            "label_config": asdict(self.label_config),
            "refit_config": asdict(self.refit_config),
            "model": None if self.model is None else self.model.to_dict(),
            "data": None if self.data is None else self.data.to_dict(),
            "projection": self.projection,
            "min_class_agents": self.min_class_agents,
        }


def plan_for(scale: str, methods: Sequence[str] | None = None) -> DemoPlan:
    """The plan of a named scale.

    * ``quick``: 200 scenarios; constant velocity, Kalman, MTR and MTR + Both, the learned ones
      trained for 12 steps. Under 3 minutes on two cores.
    * ``default``: the frozen benchmark's 1,500 scenarios (so the splits can be checked against
      the shipped manifests); the same methods trained for 40 steps. Under 15 minutes on two cores.
    * ``full``: 1,500 scenarios, all six methods, the reference budget: the ``cpu`` preset's own
      epochs with no step cap, and the train-split context refit at the labelling stage's budget.

    Quick and default draw the context latents with PCA, full with UMAP when it is installed.

    Args:
        scale: one of ``SCALES``.
        methods: replaces the scale's methods.
    """
    if scale not in SCALES:
        raise ConfigError(f"unknown demo scale {scale!r}; expected one of {', '.join(SCALES)}")
    short_refit = replace(
        REFIT_CONTEXTS, pretrain_epochs=DEMO_REFIT_PRETRAIN_EPOCHS, dec_epochs=DEMO_REFIT_DEC_EPOCHS
    )
    if scale == "quick":
        plan = DemoPlan(
            scale, QUICK_SCENARIOS, max_steps=QUICK_MAX_STEPS, refit_config=short_refit, projection="pca"
        )
    elif scale == "default":
        # PCA: UMAP's first use on a fresh environment compiles numba code for 1.5 to 3 minutes
        # (docs/quickstart.md); ``longcomp demo --projection umap`` opts in.
        plan = DemoPlan(
            scale,
            BENCHMARK_SCENARIOS,
            max_steps=DEFAULT_MAX_STEPS,
            refit_config=short_refit,
            projection="pca",
        )
    else:
        plan = DemoPlan(scale, BENCHMARK_SCENARIOS, methods=METHODS, epochs=None, max_steps=None)
    return plan if methods is None else replace(plan, methods=tuple(methods))


# ------------------------------------------------------------------------------------------------
# Results
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StageRecord:
    """How one stage went.

    Attributes:
        name: stage key (``STAGES``).
        status: ``ok``; ``reused`` (its outputs were complete already); ``partial`` (some runs
            failed); ``skipped`` (not needed, or an input stage failed: ``detail`` says which);
            ``failed``.
        seconds: wall time.
        detail: one line: what it made, or why it failed or was skipped.
        outputs: the paths it wrote.
    """

    name: str
    status: str
    seconds: float = 0.0
    detail: str = ""
    outputs: tuple[str, ...] = ()

    @property
    def title(self) -> str:
        return STAGE_TITLES[self.name]

    @property
    def succeeded(self) -> bool:
        return self.status in ("ok", "reused")

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "title": self.title,
            "status": self.status,
            "seconds": round(self.seconds, 3),
            "detail": self.detail,
            "outputs": list(self.outputs),
        }


@dataclass(frozen=True)
class SplitCheck:
    """The demo's splits against the frozen ``longcomp-synth`` v1 manifests.

    Attributes:
        status: ``match`` (every setting's content hash equals the frozen one), ``mismatch``,
            ``not_applicable`` (quick scale, another seed, or a user's database) or
            ``unavailable`` (no frozen manifests are installed).
        reason: one line explaining the status.
        settings: setting -> ``content_sha256`` (built), ``frozen_content_sha256``,
            ``content_match``, ``bytes_match`` and ``compare_manifests``' per-agent agreement.
    """

    status: str
    reason: str
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "reason": self.reason, "settings": self.settings}

    def lines(self) -> list[str]:
        out = [f"split check vs frozen {SYNTH_DATASET} v{SPLIT_VERSION}: {self.status} ({self.reason})"]
        for setting, s in self.settings.items():
            agreement = s.get("agreement") or {}
            shares = ", ".join(
                f"{k.removesuffix('_agreement')} {100 * v:.1f}%"
                for k, v in agreement.items()
                if k.endswith("_agreement") and v is not None
            )
            out.append(
                f"  {setting}: content sha256 {s['content_sha256'][:12]} vs frozen "
                f"{str(s.get('frozen_content_sha256'))[:12]} -> "
                f"{'match' if s.get('content_match') else 'MISMATCH'}; {agreement.get('agents', 0):,} common "
                f"agents, {agreement.get('only_in_a', 0)} only rebuilt, {agreement.get('only_in_b', 0)} only "
                f"frozen; agreement {shares or 'n/a'}"
            )
        return out


@dataclass(frozen=True)
class RunOutcome:
    """One baseline run.

    Attributes:
        method, setting: what ran.
        status: ``ok``, ``reused`` (a finished run with the same configuration was found) or ``failed``.
        seconds: wall time.
        message: the error of a failed run.
        run_dir: the run folder.
    """

    method: str
    setting: str
    status: str
    seconds: float
    message: str
    run_dir: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class DemoResult:
    """What ``run_demo`` did.

    Attributes:
        out: the output folder.
        plan: the plan that ran.
        dataset: dataset name of the splits.
        source: ``synthetic`` or the user's database path.
        stages: one record per stage, in order.
        runs: every baseline run.
        split_check: the comparison with the frozen manifests (None when the splits failed).
        table: the results table (None when no run produced scores).
        outputs: name -> path of the main outputs.
        seconds: total wall time.
    """

    out: Path
    plan: DemoPlan
    dataset: str
    source: str
    stages: tuple[StageRecord, ...]
    runs: tuple[RunOutcome, ...]
    split_check: SplitCheck | None
    table: DemoTable | None
    outputs: dict[str, Path]
    seconds: float

    @property
    def ok(self) -> bool:
        """Every stage and every run succeeded (skipping stage 1 for a user's database is fine)."""
        stages_ok = all(s.succeeded or (s.status == "skipped" and s.name == "synth") for s in self.stages)
        return stages_ok and all(r.status != "failed" for r in self.runs)

    def stage(self, name: str) -> StageRecord:
        return next(s for s in self.stages if s.name == name)

    def summary(self) -> str:
        """Stage timings, the split check and where the outputs went, as text."""
        lines = ["Stage timings:"]
        for i, s in enumerate(self.stages, 1):
            lines.append(f"  {i}. {s.title:<36} {s.status:<8} {format_seconds(s.seconds):>10}  {s.detail}")
        lines.append(f"  total {format_seconds(self.seconds)}")
        if self.split_check is not None:
            lines += [""] + self.split_check.lines()
        lines += ["", "Outputs:"]
        width = max((len(k) for k in self.outputs), default=0)
        lines += [f"  {name:<{width}}  {path}" for name, path in self.outputs.items()]
        return "\n".join(lines)


def format_seconds(seconds: float) -> str:
    """``41.2 s`` or ``6 min 05 s``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s"


# ------------------------------------------------------------------------------------------------
# Baseline runs (module-level so that a process pool can pickle them)
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _RunTask:
    config: RunConfig
    run_dir: str
    db: str
    features: str
    splits_dir: str
    cache_dir: str | None
    context_config: ContextConfig | None
    progress: bool


@dataclass(frozen=True)
class _PrepareTask:
    setting: str
    config: RunConfig
    db: str
    features: str
    splits_dir: str
    plain_dir: str | None
    latent_dir: str | None
    refit_dir: str | None
    context_config: ContextConfig | None
    progress: bool


class _OneThread:
    """Torch on ``RUN_THREADS`` threads for the duration (restored afterwards)."""

    _before: int = 0

    def __enter__(self) -> None:
        import torch

        self._before = torch.get_num_threads()
        torch.set_num_threads(RUN_THREADS)

    def __exit__(self, *exc: object) -> None:
        import torch

        torch.set_num_threads(self._before)


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _same_json(a: Any, b: Any) -> bool:
    return json.loads(json.dumps(a, default=str)) == json.loads(json.dumps(b, default=str))


def finished_run(run_dir: str | os.PathLike[str], config: RunConfig, manifest_sha256: str) -> bool:
    """Whether ``run_dir`` holds a scored run of exactly ``config`` on the manifest ``manifest_sha256``."""
    record_path = Path(run_dir) / "run.json"
    if not record_path.is_file() or not (Path(run_dir) / "evaluation.json").is_file():
        return False
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return record.get("manifest_sha256") == manifest_sha256 and _same_json(
        record.get("config"), config.to_dict()
    )


def stale_run(run_dir: str | os.PathLike[str], config: RunConfig) -> bool:
    """Whether ``run_dir`` holds (part of) a run of another configuration, which must not be resumed.

    A learned run resumes from ``checkpoints/last.pt``; resuming one trained with other settings
    (say, a different step budget) would score a model the new record does not describe.
    """
    root = Path(run_dir)
    record, trained = root / "run.json", root / "train_config.json"
    try:
        if record.is_file() and not _same_json(
            json.loads(record.read_text(encoding="utf-8")).get("config"), config.to_dict()
        ):
            return True
        if trained.is_file() and config.learned:
            as_run = json.loads(trained.read_text(encoding="utf-8"))
            return not (
                _same_json(as_run.get("train"), config.train.to_dict())
                and _same_json(as_run.get("model"), config.model.to_dict())
            )
    except (OSError, ValueError):
        return True
    return False


def _execute_run(task: _RunTask) -> RunOutcome:
    """Run one baseline unless an identical finished run is there; never raises."""
    from longcomp_bench.baselines.runner import run_baseline
    from longcomp_bench.contexts.model import ContextFallbackWarning
    from longcomp_bench.splits.registry import lookup

    start = time.perf_counter()
    config = task.config

    def outcome(status: str, message: str = "") -> RunOutcome:
        return RunOutcome(
            config.method, config.setting, status, time.perf_counter() - start, message, task.run_dir
        )

    try:
        entry = lookup(task.splits_dir, config.dataset, config.setting, config.version)
        if entry is None:
            return outcome(
                "failed", f"no {config.dataset} {config.setting} v{config.version} in {task.splits_dir}"
            )
        if finished_run(task.run_dir, config, entry.sha256):
            return outcome("reused")
        with _OneThread(), warnings.catch_warnings():
            # Small types of a train-split refit fall back to PCA with a warning the labelling stage reported.
            warnings.simplefilter("ignore", ContextFallbackWarning)
            run_baseline(
                config,
                task.run_dir,
                task.db,
                features=task.features,
                splits_dir=task.splits_dir,
                cache_dir=task.cache_dir,
                context_config=task.context_config,
                progress=task.progress,
            )
    except Exception as exc:  # a failed run is reported in the table, it does not stop the others
        _write_log(Path(task.run_dir) / "error.log", exc)
        return outcome("failed", _error_text(exc))
    return outcome("ok")


def _prepare_caches(task: _PrepareTask) -> dict[str, str | None]:
    """Build a setting's shared caches (and the TMN refit) before its runs; kind -> error or None."""
    from longcomp_bench.baselines.runner import ALL_SPLITS, context_latents, split_cache
    from longcomp_bench.contexts.model import ContextFallbackWarning
    from longcomp_bench.splits import load_splits

    errors: dict[str, str | None] = {}
    shards = SequentialExecutor(progress=task.progress)
    try:
        splits = load_splits(
            task.setting, ALL_SPLITS, task.config.dataset, task.config.version, task.splits_dir
        )
    except Exception as exc:
        return {
            kind: _error_text(exc)
            for kind, d in (("plain", task.plain_dir), ("latent", task.latent_dir))
            if d
        }
    with _OneThread(), warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        if task.plain_dir is not None:
            try:
                for name in ALL_SPLITS:
                    split_cache(splits[name], task.db, Path(task.plain_dir), task.config, None, shards)
                errors["plain"] = None
            except Exception as exc:
                _write_log(Path(task.plain_dir) / "error.log", exc)
                errors["plain"] = _error_text(exc)
        if task.latent_dir is not None and task.refit_dir is not None:
            try:
                latents = context_latents(
                    task.features,
                    splits,
                    task.refit_dir,
                    context_config=task.context_config,
                    progress=task.progress,
                )
                for name in ALL_SPLITS:
                    split_cache(
                        splits[name], task.db, Path(task.latent_dir), task.config, latents[name], shards
                    )
                errors["latent"] = None
            except Exception as exc:
                _write_log(Path(task.latent_dir) / "error.log", exc)
                errors["latent"] = _error_text(exc)
    return errors


def _write_log(path: Path, exc: BaseException) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "".join(traceback.format_exception(exc)))


# ------------------------------------------------------------------------------------------------
# The pipeline
# ------------------------------------------------------------------------------------------------


def sample_scenarios(db: Any) -> list[Any]:
    """Up to ``TRACKS_TO_PREDICT_SAMPLE`` scenarios spread evenly over an opened database."""
    import numpy as np

    n = len(db)
    if n == 0:
        raise ConfigError(f"database {db.root} holds no scenario")
    picks = np.unique(np.linspace(0, n - 1, min(n, TRACKS_TO_PREDICT_SAMPLE)).round().astype(np.int64))
    return [db[int(i)] for i in picks]


def choose_agents(db: Any, sample: Sequence[Any] | None = None) -> tuple[str, str]:
    """The focal-agent selection for a user's database, and why.

    ``tracks_to_predict`` when the inspected scenarios (``sample_scenarios``: up to
    ``TRACKS_TO_PREDICT_SAMPLE``, spread evenly) hold at least ``MIN_TRACKS_TO_PREDICT`` of them
    on average, else ``all`` (every agent valid now with a valid future step).

    Args:
        db: an opened ``ScenarioDatabase``.
        sample: its inspected scenarios, when already loaded.
    """
    scenarios = list(sample) if sample is not None else sample_scenarios(db)
    mean = sum(len(s.tracks_to_predict) for s in scenarios) / len(scenarios)
    rule = f"{mean:.1f} tracks_to_predict per scenario over {len(scenarios)} inspected"
    if mean >= MIN_TRACKS_TO_PREDICT:
        return "tracks_to_predict", f"{rule} (>= {MIN_TRACKS_TO_PREDICT:g})"
    return "all", f"{rule} (< {MIN_TRACKS_TO_PREDICT:g}): every agent valid now with a valid future step"


def dataset_name(names: Sequence[str]) -> str:
    """A registry-safe dataset name from the names a database's scenarios carry (``waymo``...).

    Several names (a merged database) are joined by ``-`` in order of appearance.
    """
    joined = "-".join(dict.fromkeys(str(n) for n in names))
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", joined).strip("-._") or "user-db"
    return name if name[0].isalnum() else f"db-{name}"


class _Demo:
    """State of one ``run_demo`` call."""

    def __init__(
        self,
        out: Path,
        plan: DemoPlan,
        db: Path | None,
        workers: int,
        seed: int,
        agents: str,
        progress: bool,
        command: str,
    ) -> None:
        self.out = out
        self.plan = plan
        self.user_db = db
        self.db = db if db is not None else out / "db"
        self.workers = max(1, workers)
        self.seed = seed
        self.agents_option = agents
        self.agents = agents
        self.progress = progress
        self.command = command
        self.dataset = SYNTH_DATASET
        self.records: dict[str, StageRecord] = {}
        self.runs: list[RunOutcome] = []
        self.split_check: SplitCheck | None = None
        self.table: DemoTable | None = None
        self.start = time.perf_counter()
        self.paths = {
            "features": out / "features",
            "contexts": out / "contexts",
            "splits": out / "splits",
            "runs": out / "runs" / plan.scale,
            "figures": out / "figures",
            "logs": out / "logs",
            "leaderboard": out / "leaderboard",
            "report": out / "report.html",
        }

    # -------------------------------------------------------------------------------- plumbing

    def say(self, text: str) -> None:
        if self.progress:
            tqdm.write(text, file=sys.stdout)

    def executor(self) -> Executor:
        if self.workers > 1:
            return ProcessExecutor(workers=self.workers, progress=self.progress)
        return SequentialExecutor(progress=self.progress)

    def done(self, name: str) -> bool:
        record = self.records.get(name)
        return record is not None and record.status in ("ok", "reused", "partial")

    def identity(self) -> dict[str, Any]:
        source = "synthetic" if self.user_db is None else str(self.user_db.resolve())
        return {
            "source": source,
            "n_scenarios": self.plan.n_scenarios if self.user_db is None else None,
            "seed": self.seed,
            "agents": self.agents,
            "label_config": asdict(self.plan.label_config),
        }

    def check_folder(self) -> None:
        """Refuse an output folder that holds a demo of other data (mixing would corrupt both)."""
        path = self.out / "demo.json"
        if not path.is_file():
            return
        try:
            previous = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"{path} is unreadable ({exc}); remove it or use another output folder"
            ) from exc
        before = previous.get("identity")
        now = self.identity()
        if before is not None and not _same_json(before, now):
            changed = [k for k in now if not _same_json(before.get(k), now[k])]
            was = ", ".join(f"{k} {before.get(k)!r}" for k in changed if k != "label_config")
            raise ConfigError(
                f"{self.out} holds a demo of other data ({', '.join(changed)} differ; it was run with "
                f"{was or 'another labelling configuration'}): use another --out, or remove the folder"
            )

    def save_state(self) -> None:
        doc = {
            "format": DEMO_FORMAT,
            "identity": self.identity(),
            "scale": self.plan.scale,
            "plan": self.plan.to_dict(),
            "dataset": self.dataset,
            "command": self.command,
            "workers": self.workers,
            "stages": [r.to_dict() for r in self.records.values()],
            "runs": [r.to_dict() for r in self.runs],
            "split_check": None if self.split_check is None else self.split_check.to_dict(),
            "seconds": round(time.perf_counter() - self.start, 3),
        }
        atomic_write_text(self.out / "demo.json", json.dumps(doc, indent=1) + "\n")

    def stage(
        self, name: str, fn: Callable[[], tuple[str, str, Sequence[Path]]], requires: Sequence[str] = ()
    ) -> None:
        """Run one stage: header, timing, error capture, record."""
        index = STAGES.index(name) + 1
        missing = [r for r in requires if not self.done(r)]
        if missing:
            # Name the stage that actually failed, not the skipped ones in between.
            first = self.records.get(missing[0])
            detail = (
                first.detail
                if first is not None and first.status == "skipped"
                else f"needs {STAGE_TITLES[missing[0]]}, which failed"
            )
            self.records[name] = StageRecord(name, "skipped", 0.0, detail)
            self.say(f"[{index}/{len(STAGES)}] {STAGE_TITLES[name]}: skipped ({detail})")
            self.save_state()
            return
        self.say(f"[{index}/{len(STAGES)}] {STAGE_TITLES[name]}")
        start = time.perf_counter()
        try:
            status, detail, outputs = fn()
        except Exception as exc:  # reported, and the stages that need this one are skipped
            log = self.paths["logs"] / f"{name}.log"
            _write_log(log, exc)
            status, detail, outputs = "failed", f"{_error_text(exc)} (traceback in {log})", ()
        seconds = time.perf_counter() - start
        self.records[name] = StageRecord(name, status, seconds, detail, tuple(str(p) for p in outputs))
        self.say(f"      {status} in {format_seconds(seconds)}: {detail}")
        self.save_state()

    # -------------------------------------------------------------------------------- stages

    def synth(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.synth import SynthConfig, write_synthetic_database
        from longcomp_bench.synth.database import DEFAULT_SHARD_SIZE

        reused = (self.db / "dataset_summary.pkl").is_file()
        write_synthetic_database(
            self.db,
            self.plan.n_scenarios,
            seed=self.seed,
            config=SynthConfig(),
            executor=self.executor(),
            shard_size=DEFAULT_SHARD_SIZE,
            float_dtype="float32",
        )
        return (
            "reused" if reused else "ok",
            f"{self.plan.n_scenarios:,} scenarios (seed {self.seed}) in {self.db}",
            [self.db],
        )

    def characterize(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.features import FeatureConfig, characterize_database
        from longcomp_bench.features.pipeline import SCENARIOS_PER_SHARD
        from longcomp_bench.features.store import JOB_FILE, SCHEMA_FILE, read_features

        out = self.paths["features"]
        reused = (out / SCHEMA_FILE).is_file() and (out / JOB_FILE).is_file()
        characterize_database(
            self.db,
            out,
            FeatureConfig(),
            self.agents,
            self.executor(),
            scenarios_per_shard=SCENARIOS_PER_SHARD,
        )
        table = read_features(out)
        n_scenarios = len(set(table.scenario_id.tolist()))
        return (
            "reused" if reused else "ok",
            f"{len(table):,} focal agents ({self.agents}) of {n_scenarios:,} scenarios in {out}",
            [out],
        )

    def label(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.contexts.model import ContextFallbackWarning
        from longcomp_bench.contexts.pipeline import REPORT_FILE, label_features

        out = self.paths["contexts"]
        reused = (out / "contexts.parquet").is_file()
        config = replace(self.plan.label_config, seed=self.seed)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ContextFallbackWarning)
            path = label_features(
                self.paths["features"],
                out,
                config,
                progress=self.progress,
                executor=ProcessExecutor(self.workers, self.progress) if self.workers > 1 else None,
            )
        report = json.loads((out / REPORT_FILE).read_text(encoding="utf-8"))
        silhouettes = ", ".join(
            f"{k} {v:.2f}" if v is not None else f"{k} n/a" for k, v in report["silhouettes"].items()
        )
        fallbacks = [k for k, v in report["methods"].items() if v != "autoencoder"]
        note = f"; PCA fallback (too few agents) for {', '.join(fallbacks)}" if fallbacks else ""
        for warning in caught:
            if not issubclass(warning.category, ContextFallbackWarning):
                warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
        return (
            "reused" if reused else "ok",
            f"{report['n_agents']:,} agents labelled into {path}; held-out silhouettes {silhouettes}{note}",
            [out],
        )

    def splits(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.splits import SETTINGS, build_settings
        from longcomp_bench.splits.registry import lookup

        out = self.paths["splits"]
        reused = all(lookup(out, self.dataset, s, SPLIT_VERSION) is not None for s in SETTINGS)
        contexts = self.paths["contexts"] / "contexts.parquet"
        command = shlex.join(
            [
                "longcomp",
                "make-splits",
                "--features",
                str(self.paths["features"]),
                "--contexts",
                str(contexts),
                "--setting",
                "both",
                "--out",
                str(out),
                "--seed",
                str(self.seed),
                "--dataset",
                self.dataset,
                "--version",
                SPLIT_VERSION,
                "--db",
                str(self.db),
            ]
        )
        steps = tqdm(total=1 + len(SETTINGS), desc="splits", disable=not self.progress, leave=False)
        with steps, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # The demo names its rebuild like the benchmark; unless it reproduces the shipped manifests,
            # its cards record that it shadows them, and its results and entries say so.
            build_settings(
                self.paths["features"],
                contexts,
                out,
                SETTINGS,
                replace(MIRRORED.split_config, seed=self.seed),
                None,
                command,
                dataset=self.dataset,
                version=SPLIT_VERSION,
                db=self.db,
                allow_shadowing=True,
            )
            steps.update(1)
            self.split_check = self.check_splits(lambda: steps.update(1))
        atomic_write_text(
            self.out / "split_check.json", json.dumps(self.split_check.to_dict(), indent=1) + "\n"
        )
        counts = []
        for s in SETTINGS:
            card = json.loads(
                (out / lookup(out, self.dataset, s, SPLIT_VERSION).card).read_text(encoding="utf-8")
            )
            c = card["counts"]
            counts.append(f"{s} {c['train']:,}/{c['val']:,}/{c['test_seen']:,}/{c['test_unseen']:,}")
        for line in self.split_check.lines():
            self.say(f"      {line}")
        # e.g. a holdout that ran out of contexts below its target share: worth a line, not a failure.
        notes = "".join(f"; warning: {w.message}" for w in caught if issubclass(w.category, RuntimeWarning))
        return (
            "reused" if reused else "ok",
            f"{self.dataset} v{SPLIT_VERSION} in {out} (train/val/test_seen/test_unseen: {'; '.join(counts)}); "
            f"frozen check: {self.split_check.status}{notes}",
            [out, self.out / "split_check.json"],
        )

    def check_splits(self, tick: Callable[[], object]) -> SplitCheck:
        """Compare the demo's manifests with the frozen ones, when they are meant to be equal."""
        from longcomp_bench import resources
        from longcomp_bench.splits import SETTINGS, compare_manifests, load_setting
        from longcomp_bench.splits.registry import lookup

        if self.user_db is not None:
            return SplitCheck("not_applicable", "a user's database: there is no frozen manifest to match")
        if self.plan.n_scenarios != BENCHMARK_SCENARIOS or self.seed != BENCHMARK_SEED:
            return SplitCheck(
                "not_applicable",
                f"{self.plan.n_scenarios:,} scenarios with seed {self.seed}; the "
                f"frozen benchmark is {BENCHMARK_SCENARIOS:,} scenarios of seed {BENCHMARK_SEED}",
            )
        if replace(self.plan.label_config, seed=self.seed) != MIRRORED.context_config:
            return SplitCheck("not_applicable", "the labelling configuration differs from the benchmark's")
        frozen_dir = resources.splits_dir()
        settings: dict[str, dict[str, Any]] = {}
        for setting in SETTINGS:
            frozen = (
                lookup(frozen_dir, SYNTH_DATASET, setting, SPLIT_VERSION) if frozen_dir.is_dir() else None
            )
            if frozen is None:
                return SplitCheck(
                    "unavailable",
                    f"no frozen {SYNTH_DATASET} v{SPLIT_VERSION} {setting} manifest in {frozen_dir}",
                )
            built = lookup(self.paths["splits"], self.dataset, setting, SPLIT_VERSION)
            assert built is not None  # just written by build_settings
            mine, _, _ = load_setting(setting, self.dataset, SPLIT_VERSION, splits_dir=self.paths["splits"])
            theirs, _, _ = load_setting(setting, SYNTH_DATASET, SPLIT_VERSION, splits_dir=frozen_dir)
            settings[setting] = {
                "content_sha256": built.content_sha256,
                "frozen_content_sha256": frozen.content_sha256,
                "content_match": built.content_sha256 == frozen.content_sha256,
                "bytes_match": built.sha256 == frozen.sha256,
                "agreement": compare_manifests(mine, theirs),
            }
            tick()
        matched = all(s["content_match"] for s in settings.values())
        return SplitCheck(
            "match" if matched else "mismatch",
            "the rebuild equals the shipped manifests"
            if matched
            else "the rebuild differs from the shipped manifests (see the per-agent agreement)",
            settings,
        )

    # -------------------------------------------------------------------------------- baselines

    def run_dir(self, setting: str, method: str) -> Path:
        return self.paths["runs"] / setting / method

    def baselines(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.splits import SETTINGS

        plan = self.plan
        refit_config = replace(plan.refit_config, seed=self.seed)
        configs = {
            (s, m): plan.run_config(m, s, self.dataset, SPLIT_VERSION, self.seed)
            for s in SETTINGS
            for m in plan.methods
        }
        tmn = [m for m in plan.learned if configs[(SETTINGS[0], m)].model.uses_tmn]
        plain = [m for m in plan.learned if m not in tmn]
        cache_root = self.out / "cache"
        prepare: list[_PrepareTask] = []
        for s in SETTINGS:
            if not plan.learned:
                break
            prepare.append(
                _PrepareTask(
                    setting=s,
                    config=configs[(s, plan.learned[0])],
                    db=str(self.db),
                    features=str(self.paths["features"]),
                    splits_dir=str(self.paths["splits"]),
                    plain_dir=str(cache_root / s / "plain") if plain else None,
                    latent_dir=str(cache_root / s / f"latent-{plan.scale}") if tmn else None,
                    refit_dir=str(self.out / "refit" / plan.scale / s) if tmn else None,
                    context_config=refit_config,
                    progress=self.progress and self.workers == 1,
                )
            )
        prepared: dict[str, dict[str, str | None]] = {}
        if prepare:
            self.say(
                f"      caches for {', '.join(plan.learned)} on both settings"
                + (" and the train-split context refits" if tmn else "")
            )
            start = time.perf_counter()
            for task, errors in zip(prepare, self.executor().map(_prepare_caches, prepare, desc="caches")):
                prepared[task.setting] = errors
            self.say(f"      caches ready in {format_seconds(time.perf_counter() - start)}")
        tasks: list[_RunTask] = []
        failed: list[RunOutcome] = []
        # Longest first, so that two workers finish together: learned runs, then the simple ones.
        order = [m for m in plan.methods if m in VARIANTS] + [m for m in plan.methods if m in SIMPLE_METHODS]
        for m in order:
            for s in SETTINGS:
                config = configs[(s, m)]
                run_dir = self.run_dir(s, m)
                if stale_run(run_dir, config):
                    self.say(f"      {m} on {s}: removing {run_dir}, a run of other settings")
                    shutil.rmtree(run_dir)  # the demo's own folder; resuming it would mix two budgets
                cache_dir = None
                if config.learned:
                    kind = "latent" if m in tmn else "plain"
                    error = prepared.get(s, {}).get(kind)
                    if error is not None:
                        failed.append(
                            RunOutcome(
                                m, s, "failed", 0.0, f"preparing its data failed: {error}", str(run_dir)
                            )
                        )
                        continue
                    cache_dir = str(cache_root / s / ("plain" if kind == "plain" else f"latent-{plan.scale}"))
                    if kind == "latent":
                        self.seed_refit(Path(self.out / "refit" / plan.scale / s), run_dir / "contexts")
                tasks.append(
                    _RunTask(
                        config=config,
                        run_dir=str(run_dir),
                        db=str(self.db),
                        features=str(self.paths["features"]),
                        splits_dir=str(self.paths["splits"]),
                        cache_dir=cache_dir,
                        context_config=refit_config,
                        progress=self.progress and self.workers == 1,
                    )
                )
        self.runs = list(failed)
        for outcome in failed:
            self.say(f"      {outcome.method} on {outcome.setting}: failed ({outcome.message})")
        self.say(f"      {len(tasks)} runs on {self.workers} worker(s)")
        start = time.perf_counter()
        for outcome in self.executor().map(_execute_run, tasks, desc="baselines"):
            self.runs.append(outcome)
            self.say(
                f"      {outcome.method} on {outcome.setting}: {outcome.status} in "
                f"{format_seconds(outcome.seconds)}" + (f" ({outcome.message})" if outcome.message else "")
            )
            self.save_state()
        self.say(f"      runs done in {format_seconds(time.perf_counter() - start)}")
        n_ok = sum(r.status != "failed" for r in self.runs)
        n_reused = sum(r.status == "reused" for r in self.runs)
        status = (
            "failed"
            if n_ok == 0
            else ("partial" if n_ok < len(self.runs) else ("reused" if n_reused == len(self.runs) else "ok"))
        )
        detail = f"{n_ok} of {len(self.runs)} runs succeeded ({n_reused} reused) in {self.paths['runs']}"
        bad = [f"{r.method}/{r.setting}: {r.message}" for r in self.runs if r.status == "failed"]
        if bad:
            detail += "; failed: " + "; ".join(bad[:4]) + (" ..." if len(bad) > 4 else "")
        return status, detail, [self.paths["runs"]]

    @staticmethod
    def seed_refit(refit_dir: Path, run_contexts: Path) -> None:
        """Give a TMN run the setting's finished train-split refit (deterministic, so identical to its own)."""
        if (run_contexts / "done.json").is_file() or not (refit_dir / "done.json").is_file():
            return
        if run_contexts.exists():
            shutil.rmtree(run_contexts)  # an unfinished refit of its own
        shutil.copytree(refit_dir, run_contexts)

    # -------------------------------------------------------------------------------- results

    def evaluate(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.demo_report import TableRow, build_table, row_from_result
        from longcomp_bench.evaluation import EvalResult
        from longcomp_bench.evaluation.result import rebalance_together

        rows = []
        outcomes = sorted(
            self.runs, key=lambda r: (SETTING_NAMES.index(r.setting), self.plan.methods.index(r.method))
        )
        results = {
            id(o): EvalResult.load(Path(o.run_dir) / "evaluation.json")
            for o in outcomes
            if o.status != "failed"
        }
        # The table sets every method of a setting side by side: one choice of classes for all of them.
        balances = {}
        for setting in SETTING_NAMES:
            mine = [o for o in outcomes if o.setting == setting and id(o) in results]
            if mine:
                balanced, balances[setting] = rebalance_together(
                    [results[id(o)] for o in mine], min_class_agents=self.plan.min_class_agents
                )
                results.update({id(o): r for o, r in zip(mine, balanced)})
        for outcome in outcomes:
            if outcome.status == "failed":
                rows.append(
                    TableRow(
                        setting=outcome.setting,
                        method=outcome.method,
                        status="failed",
                        message=outcome.message,
                        run_dir=outcome.run_dir,
                    )
                )
                continue
            rows.append(row_from_result(results[id(outcome)], outcome.run_dir))
        self.table = build_table(
            rows, self.dataset, SPLIT_VERSION, budget=self.plan.budget(), balances=balances
        )
        scored = [r for r in self.table.rows if r.status == "ok"]
        if not scored:
            raise ConfigError("no run produced scores; see the baselines stage")
        agents = {r.setting: (r.n_seen, r.n_unseen) for r in scored}
        refs = ", ".join(f"{s}: {m or 'own Seen'}" for s, m in self.table.references.items())
        detail = (
            f"{len(scored)} scored runs (Seen / Unseen agents: "
            + "; ".join(f"{s} {a:,} / {b:,}" for s, (a, b) in agents.items())
            + f"); relative changes vs {refs}"
        )
        return "ok", detail, [Path(r.run_dir) / "evaluation.json" for r in scored]

    def write_table(self) -> tuple[str, str, Sequence[Path]]:
        table = self.table
        md, js = self.out / "results.md", self.out / "results.json"
        atomic_write_text(md, table.markdown())
        atomic_write_text(js, json.dumps(table.to_dict(), indent=1) + "\n")
        if self.progress:
            tqdm.write("", file=sys.stdout)
            tqdm.write(table.text(), file=sys.stdout)
            tqdm.write("", file=sys.stdout)
        return "ok", f"{len(table.rows)} rows in {md} and {js}", [md, js]

    def figures(self) -> tuple[str, str, Sequence[Path]]:
        from longcomp_bench.demo_report import RESULTS_FIGURE, plot_results
        from longcomp_bench.splits import load_setting
        from longcomp_bench.splits.registry import read_registry
        from longcomp_bench.splits.report import write_report
        from longcomp_bench.viz.contexts import write_context_figures

        root = self.paths["figures"]
        jobs: list[tuple[str, Callable[[], list[Path]]]] = []
        if self.done("label"):
            jobs.append(
                (
                    "context figures",
                    lambda: write_context_figures(
                        self.paths["contexts"] / "contexts.parquet",
                        root / "contexts",
                        self.db,
                        method=self.plan.projection,
                        seed=self.seed,
                    ),
                )
            )
        if self.done("splits"):
            for entry in read_registry(self.paths["splits"]):

                def composition(e: Any = entry) -> list[Path]:
                    table, _, _ = load_setting(
                        e.setting, e.dataset, e.version, splits_dir=self.paths["splits"]
                    )
                    return list(write_report(table, root / "splits", f"{e.dataset}_v{e.version}_{e.setting}"))

                jobs.append((f"{entry.setting} composition", composition))
        if self.table is not None:
            jobs.append(("results figure", lambda: [plot_results(self.table, root / RESULTS_FIGURE)]))
        if not jobs:
            raise ConfigError("nothing to draw: the labelling and split stages failed")
        written: list[Path] = []
        problems: list[str] = []
        for name, job in tqdm(jobs, desc="figures", disable=not self.progress, leave=False):
            try:
                written += [p for p in job() if Path(p).suffix == ".png"]
            except Exception as exc:  # one figure failing leaves the others
                _write_log(self.paths["logs"] / f"figures-{name.replace(' ', '_')}.log", exc)
                problems.append(f"{name}: {_error_text(exc)}")
        status = "ok" if not problems else ("partial" if written else "failed")
        detail = f"{len(written)} figures in {root}" + (
            f"; failed: {'; '.join(problems)}" if problems else ""
        )
        return status, detail, written

    def report(self) -> tuple[str, str, Sequence[Path]]:
        outputs: list[Path] = []
        board = self.leaderboard()
        if board is not None:
            outputs.append(board)
        path = self.write_html(board)
        outputs.insert(0, path)
        return "ok", f"{path}" + (f" and the leaderboard page {board}" if board else ""), outputs

    def leaderboard(self) -> Path | None:
        """A leaderboard entry per scored run and the rendered page; None when there is nothing to enter."""
        from longcomp_bench.leaderboard import entry_from_runs, render_leaderboard, write_entry

        if self.table is None:
            return None
        root = self.paths["leaderboard"]
        notes = f"longcomp demo, {self.plan.scale} scale. {self.plan.budget()}"
        written = 0
        for row in self.table.rows:
            if row.status != "ok":
                continue
            try:
                entry = entry_from_runs(
                    [row.run_dir], command=self.command, splits_dir=self.paths["splits"], notes=notes
                )
                write_entry(entry, root)
                written += 1
            except Exception as exc:  # the report still shows the table
                _write_log(self.paths["logs"] / f"leaderboard-{row.setting}-{row.method}.log", exc)
        if not written:
            return None
        return render_leaderboard(root, min_class_agents=self.plan.min_class_agents).html

    def write_html(self, board: Path | None) -> Path:
        from longcomp_bench.demo_report import (
            ReportSection,
            embed_png,
            html_table,
            status_html,
            write_report_html,
        )

        def rel(p: str | Path) -> str:
            try:
                return str(Path(p).resolve().relative_to(self.out.resolve()))
            except ValueError:
                return str(p)

        sections = []
        if self.table is not None:
            sections.append(
                ReportSection(
                    "Results (paper Table I layout)",
                    self.table.html()
                    + f"<p>{html.escape(self.table.budget)}</p><p>Own gap: mean relative change of a "
                    "method's Unseen over its own Seen values (ADE, FDE, Brier-FDE), with "
                    "its 95% bootstrap interval.</p>",
                )
            )
        else:
            sections.append(
                ReportSection(
                    "Results", '<p class="status-failed">No run produced scores; see the stages below.</p>'
                )
            )
        if self.split_check is not None:
            rows = [
                [
                    s,
                    v["content_sha256"][:16],
                    str(v["frozen_content_sha256"])[:16],
                    "match" if v["content_match"] else "mismatch",
                    ", ".join(
                        f"{k.removesuffix('_agreement')} {100 * x:.1f}%"
                        for k, x in v["agreement"].items()
                        if k.endswith("_agreement") and x is not None
                    ),
                ]
                for s, v in self.split_check.settings.items()
            ]
            body = f"<p>{status_html(self.split_check.status)}: {html.escape(self.split_check.reason)}</p>"
            if rows:
                body += html_table(
                    ["setting", "content sha256 (rebuilt)", "frozen", "", "per-agent agreement"], rows
                )
            sections.append(
                ReportSection(f"Splits vs the frozen {SYNTH_DATASET} v{SPLIT_VERSION} manifests", body)
            )
        stage_rows = [
            [str(i), r.title, status_html(r.status), format_seconds(r.seconds), r.detail]
            for i, r in enumerate(self.records.values(), 1)
        ]
        stage_rows.append(
            [
                str(len(stage_rows) + 1),
                STAGE_TITLES["report"],
                status_html("ok"),
                "",
                "this page, and the leaderboard page" if board else "this page",
            ]
        )
        stage_rows.append(["", "total", "", format_seconds(time.perf_counter() - self.start), ""])
        sections.append(
            ReportSection(
                "Stages",
                html_table(["#", "stage", "status", "wall time", "detail"], stage_rows, raw_columns=(2,)),
            )
        )
        if self.runs:
            sections.append(
                ReportSection(
                    "Runs",
                    html_table(
                        ["method", "setting", "status", "wall time", "folder", "message"],
                        [
                            [
                                r.method,
                                r.setting,
                                status_html(r.status),
                                format_seconds(r.seconds),
                                rel(r.run_dir),
                                r.message,
                            ]
                            for r in self.runs
                        ],
                        raw_columns=(2,),
                    ),
                )
            )
        figures = (
            sorted(self.paths["figures"].rglob("*.png"), key=_figure_order)
            if self.paths["figures"].is_dir()
            else []
        )
        if figures:
            sections.append(ReportSection("Figures", "\n".join(embed_png(p, rel(p)) for p in figures)))
        where = [[name, rel(path)] for name, path in self.outputs(board).items()]
        sections.append(
            ReportSection(
                "Where the outputs went",
                html_table(["output", f"path (under {self.out})"], where)
                + f"<p>Command: <code>{html.escape(self.command)}</code></p>",
            )
        )
        source = "synthetic" if self.user_db is None else str(self.user_db)
        subtitle = (
            f"{self.plan.scale} scale, dataset {self.dataset} ({source}), seed {self.seed}, "
            f"{self.workers} worker(s), generated {time.strftime('%Y-%m-%d %H:%M:%S')}"
        )
        return write_report_html(self.paths["report"], "longcomp demo report", subtitle, sections)

    def outputs(self, board: Path | None = None) -> dict[str, Path]:
        out: dict[str, Path] = {}
        if self.user_db is None:
            out["database"] = self.db
        out.update(
            features=self.paths["features"],
            contexts=self.paths["contexts"],
            splits=self.paths["splits"],
            split_check=self.out / "split_check.json",
            runs=self.paths["runs"],
            table=self.out / "results.md",
            figures=self.paths["figures"],
        )
        if board is not None:
            out["leaderboard"] = board
        out["report"] = self.paths["report"]
        out["record"] = self.out / "demo.json"
        return {k: v for k, v in out.items() if Path(v).exists()}


FIGURE_ORDER: Final = ("results", "composition", "latent_projections", "cooccurrence", "cluster_examples")


def _figure_order(path: Path) -> tuple[int, str]:
    # The report shows the results first, then the splits, then the contexts behind them.
    rank = next((i for i, key in enumerate(FIGURE_ORDER) if key in path.name), len(FIGURE_ORDER))
    return rank, path.name


def run_demo(
    out: str | os.PathLike[str],
    scale: str = "default",
    db: str | os.PathLike[str] | None = None,
    workers: int = 2,
    seed: int = 0,
    progress: bool = True,
    *,
    agents: str = "auto",
    methods: Sequence[str] | None = None,
    plan: DemoPlan | None = None,
    command: str | None = None,
) -> DemoResult:
    """Run the whole benchmark end to end and report on it.

    Stages: 1. synthetic database (skipped with ``db``); 2. characterize; 3. label contexts;
    4. closed-world and open-world splits into ``out/splits``, checked against the frozen
    ``longcomp-synth`` v1 manifests (default and full scales); 5. the baselines (train, predict,
    score both test splits); 6. evaluate (collect the scores, relative changes vs MTR's Seen);
    7. the paper-style table (printed when ``progress``); 8. figures; 9. ``out/report.html``.

    Args:
        out: output folder (created; a rerun resumes it).
        scale: ``quick``, ``default`` or ``full`` (see ``plan_for``).
        db: a ScenarioNet database of your own instead of the synthetic one; the splits get its
            dataset name.
        workers: processes for the sharded stages and for the baseline runs (two runs at once
            with the default 2).
        seed: seeds the synthetic data, the labelling, the splits and training; the frozen
            benchmark is seed 0.
        progress: progress bars on stderr and the stage log and table on stdout.
        agents: focal agents to characterize: ``tracks_to_predict``, ``all``, or ``auto``
            (synthetic data: ``tracks_to_predict``; a user's database: ``choose_agents``' rule).
        methods: replaces the scale's baselines.
        plan: replaces the scale's plan altogether (``scale`` and ``methods`` are then ignored).
        command: the command line recorded in the report and leaderboard entries.

    Returns:
        The stages' records, the runs, the split check, the table and the output paths.

    Raises:
        ConfigError: bad arguments, a missing database, or an output folder that holds a demo of
            other data. Failures inside stages are reported in the result, not raised.
    """
    if agents not in AGENT_CHOICES:
        raise ConfigError(f"agents must be one of {', '.join(AGENT_CHOICES)}, got {agents!r}")
    plan = plan if plan is not None else plan_for(scale, methods)
    root = Path(out)
    user_db = Path(db) if db is not None else None
    if user_db is not None and not user_db.is_dir():
        raise ConfigError(f"database {user_db} is not a folder (expected a ScenarioNet database)")
    command = command or shlex.join(
        ["longcomp", "demo", "--out", str(root)]
        + ([f"--{plan.scale}"] if plan.scale != "default" else [])
        + (["--db", str(user_db)] if user_db is not None else [])
        + ["--workers", str(workers), "--seed", str(seed)]
    )
    demo = _Demo(root, plan, user_db, workers, seed, agents, progress, command)
    if user_db is not None:
        from longcomp_bench.io.database import read_database

        opened = read_database(user_db)
        sample = sample_scenarios(opened)
        demo.dataset = dataset_name([s.dataset for s in sample])
        if agents == "auto":
            demo.agents, why = choose_agents(opened, sample)
        else:
            why = "chosen by the caller"
    else:
        demo.agents = "tracks_to_predict" if agents == "auto" else agents
        why = "the benchmark's focal agents" if agents == "auto" else "chosen by the caller"
    demo.check_folder()
    root.mkdir(parents=True, exist_ok=True)
    source = "synthetic data" if user_db is None else f"your database {user_db} (dataset {demo.dataset})"
    demo.say(
        f"longcomp demo: {plan.scale} scale on {source}, seed {seed}, {demo.workers} worker(s), into {root}"
    )
    demo.say(f"  focal agents: {demo.agents} ({why}); methods: {', '.join(plan.methods)}")

    if user_db is None:
        demo.stage("synth", demo.synth)
    else:
        demo.records["synth"] = StageRecord("synth", "skipped", 0.0, f"using {user_db}")
        demo.say(f"[1/{len(STAGES)}] {STAGE_TITLES['synth']}: skipped (using {user_db})")
    data = () if user_db is not None else ("synth",)
    demo.stage("characterize", demo.characterize, requires=data)
    demo.stage("label", demo.label, requires=("characterize",))
    demo.stage("splits", demo.splits, requires=("label",))
    demo.stage("baselines", demo.baselines, requires=("splits",))
    demo.stage("evaluate", demo.evaluate, requires=("baselines",))
    demo.stage("table", demo.write_table, requires=("evaluate",))
    demo.stage("figures", demo.figures)
    demo.stage("report", demo.report)
    seconds = time.perf_counter() - demo.start
    demo.save_state()
    board = demo.paths["leaderboard"] / "index.html"
    return DemoResult(
        out=root,
        plan=plan,
        dataset=demo.dataset,
        source="synthetic" if user_db is None else str(user_db),
        stages=tuple(demo.records[s] for s in STAGES),
        runs=tuple(demo.runs),
        split_check=demo.split_check,
        table=demo.table,
        outputs=demo.outputs(board if board.is_file() else None),
        seconds=seconds,
    )
