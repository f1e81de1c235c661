"""The recipes of the frozen benchmarks shipped under ``splits/``, and their regeneration.

A frozen benchmark is fully determined by its recipe: the generator seed and size, the agents
characterized, the context seed and the split config. ``materialize`` writes just the scenario
database a benchmark was built from and checks its fingerprint against the split card
(``longcomp materialize``), ``regenerate`` runs the whole chain (synth -> characterize -> label ->
make-splits) into a work folder, and ``compare_to_frozen`` measures how far the result agrees
with the shipped manifests.

The chain is deterministic on one machine: the same recipe gives byte-identical manifests. The
context stage trains autoencoders in float32 with torch on the CPU, and a CPU with other vector
units may round a few latents differently, which can move agents near a cluster border. So the
check reports both the exact content hash and per-agent agreement of labels and splits.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.splits.config import SplitConfig

if TYPE_CHECKING:
    from longcomp_bench.contexts.config import ContextConfig
    from longcomp_bench.synth import SynthConfig


@dataclass(frozen=True)
class FrozenRecipe:
    """How one frozen benchmark was built.

    Attributes:
        dataset: dataset name of the manifests.
        version: manifest version.
        scenarios: number of synthetic scenarios generated.
        synth_seed: generator seed.
        generator: synthetic generator version (``SynthConfig.preset``): ``v1`` or ``v2``.
        agents: focal agents characterized (``tracks_to_predict`` or ``all``).
        context_seed: seed of the context autoencoders and k-means.
        split_seed: seed of the uniform seen split.
        closed_world_rule / final_step: ``SplitConfig`` rules of the build.
        ships_context_model: whether the context model that labelled the benchmark is shipped
            beside its manifests (every version from v2 on). Regeneration then labels with it, so
            labels and splits reproduce on any CPU; v1 predates it and must refit.
        context_options: ``ContextConfig`` fields other than the seed that the build set,
            as ``(name, value)`` pairs (e.g. ``(("n_fits", 3),)``).
    """

    dataset: str
    version: str
    scenarios: int
    synth_seed: int = 0
    generator: str = "v1"
    agents: str = "tracks_to_predict"
    context_seed: int = 0
    split_seed: int = 0
    closed_world_rule: str = "harder_half"
    final_step: str = "closest"
    ships_context_model: bool = True
    context_options: tuple[tuple[str, Any], ...] = ()

    @property
    def synth_config(self) -> SynthConfig:
        """The generator configuration of the build."""
        from longcomp_bench.synth import SynthConfig

        return SynthConfig.preset(self.generator)

    @property
    def context_config(self) -> ContextConfig:
        """The context configuration of the build."""
        from longcomp_bench.contexts.config import ContextConfig

        return ContextConfig(seed=self.context_seed, **dict(self.context_options))

    @property
    def split_config(self) -> SplitConfig:
        """The split configuration of the build."""
        return SplitConfig(
            seed=self.split_seed, closed_world_rule=self.closed_world_rule, final_step=self.final_step
        )

    def commands(self, work: str = "work") -> list[str]:
        """The CLI commands that build this benchmark from nothing, in order."""
        rule = (
            ""
            if self.closed_world_rule == SplitConfig.closed_world_rule
            else (f" --closed-world-rule {self.closed_world_rule}")
        )
        rule += "" if self.final_step == SplitConfig.final_step else f" --final-step {self.final_step}"
        generator = "" if self.generator == "v1" else f" --generator {self.generator}"
        return [
            f"longcomp synth --scenarios {self.scenarios} --seed {self.synth_seed}{generator} --out {work}/db "
            "--workers 2",
            f"longcomp characterize {work}/db --out {work}/features --agents {self.agents} --workers 2",
            f"longcomp label {work}/features --out {work}/contexts --seed {self.context_seed}"
            + "".join(f" --{_LABEL_FLAGS[name]} {value}" for name, value in self.context_options)
            + " --workers 2",
            f"longcomp make-splits --features {work}/features --contexts {work}/contexts --setting both "
            f"--out splits --seed {self.split_seed} --dataset {self.dataset} --version {self.version} "
            f"--db {work}/db{rule}",
        ]

    def regeneration_commands(self, work: str = "work") -> list[str]:
        """The commands that rebuild the benchmark with its shipped context model (no refit)."""
        commands = self.commands(work)
        if self.ships_context_model:
            commands[2] = (
                f"longcomp label {work}/features --out {work}/contexts --model {self.dataset}/v{self.version}"
            )
        return commands


# `longcomp label` flag of each ContextConfig field a recipe may set.
_LABEL_FLAGS: Final = {
    "n_fits": "fits",
    "stability_bootstraps": "bootstraps",
    "max_fit_agents": "max-fit-agents",
    "dec_init": "dec-init",
    "size": "size",
}

FROZEN_RECIPES: Final = {
    ("longcomp-synth", "1"): FrozenRecipe(
        dataset="longcomp-synth",
        version="1",
        scenarios=1500,
        closed_world_rule="alternate",
        final_step="first_reaching",
        ships_context_model=False,
        context_options=(("n_fits", 1), ("dec_init", "kmeans")),
    ),
    # v2: generator v2's difficulty tail, sized so that every difficulty class holds at least
    # min_class_agents scored agents in both test splits of both settings (docs/splits.md).
    # Each space is fitted on at most 10,000 agents (the paper fits on a sample too), with the
    # medoid of three anchored fits (docs/contexts.md, Stability of a refit).
    ("longcomp-synth", "2"): FrozenRecipe(
        dataset="longcomp-synth",
        version="2",
        scenarios=10000,
        generator="v2",
        context_options=(("n_fits", 3), ("dec_init", "anchor"), ("max_fit_agents", 10000)),
    ),
}


def recipe(dataset: str = "longcomp-synth", version: str = "1") -> FrozenRecipe:
    """The recipe of a shipped frozen benchmark."""
    try:
        return FROZEN_RECIPES[(dataset, str(version))]
    except KeyError:
        known = ", ".join(f"{d} v{v}" for d, v in FROZEN_RECIPES)
        raise ConfigError(f"no frozen recipe for {dataset} v{version}; known: {known}") from None


def benchmark_name(frozen: FrozenRecipe) -> str:
    """``dataset/vVERSION``, how ``longcomp materialize`` names a frozen benchmark."""
    return f"{frozen.dataset}/v{frozen.version}"


def parse_benchmark(name: str) -> FrozenRecipe:
    """The recipe named ``dataset/vVERSION`` (``longcomp-synth/v1``; ``dataset/VERSION`` works too).

    Raises:
        ConfigError: naming the known benchmarks.
    """
    dataset, _, version = name.rpartition("/")
    return recipe(dataset or name, version.lstrip("vV") if dataset else "")


def materialize_hint(dataset: str, version: str) -> str:
    """How to get the database of a frozen benchmark, for error messages; empty for other datasets."""
    frozen = FROZEN_RECIPES.get((dataset, str(version)))
    if frozen is None:
        return ""
    return (
        f"`longcomp materialize {benchmark_name(frozen)} --out DB` writes the database "
        f"{dataset} v{version} was built from"
    )


@dataclass(frozen=True)
class Materialized:
    """What ``materialize`` wrote.

    Attributes:
        path: the database folder.
        scenarios: number of scenarios in it.
        fingerprint: its ``database_fingerprint``.
        seconds: wall time of the call.
        exact: the fingerprint equals the one the split cards record (byte-identical database).
        content: when not exact, the check of its content against the manifests
            (``verify_database_content``); None when exact.
    """

    path: Path
    scenarios: int
    fingerprint: str
    seconds: float
    exact: bool = True
    content: ContentCheck | None = None


# Largest difference in Kalman difficulty (m) that still counts as floating-point rounding: the
# generator's float64 trigonometry and exponentials come from the CPU's vector math library
# (numpy uses other kernels on AVX-512 than on AVX2), which moves positions by about 1e-12 m.
CONTENT_TOLERANCE_M: Final = 1e-6


@dataclass(frozen=True)
class ContentCheck:
    """A database compared with a benchmark's manifests, agent by agent.

    Attributes:
        agents: manifest agents checked (both settings hold the same agents).
        scenarios: scenarios they come from.
        kalman_max_abs_diff_m: largest difference of a defined Kalman difficulty, metres.
        undefined_mismatches: agents whose horizons are defined in one and not in the other.
        class_mismatches: agents whose difficulty class differs.
    """

    agents: int
    scenarios: int
    kalman_max_abs_diff_m: float
    undefined_mismatches: int
    class_mismatches: int

    @property
    def ok(self) -> bool:
        return (
            self.kalman_max_abs_diff_m <= CONTENT_TOLERANCE_M
            and self.undefined_mismatches == 0
            and self.class_mismatches == 0
        )


def verify_database_content(
    db: str | os.PathLike[str], frozen: FrozenRecipe, splits_dir: str | os.PathLike[str] | None = None
) -> ContentCheck:
    """Recompute every manifest agent's Kalman difficulty from ``db`` and compare with the manifests.

    A database generated on a CPU whose vector math rounds differently is not byte-identical to
    the one a benchmark was built from, but the same scenarios, agents and trajectories up to
    rounding; this check tells that apart from a different database.

    Raises:
        ManifestError: a scenario or agent of the manifests is not in ``db``.
    """
    import numpy as np

    from longcomp_bench.evaluation.groundtruth import extract_futures
    from longcomp_bench.features.difficulty import difficulty_class, kalman_difficulty
    from longcomp_bench.io.database import read_database, require_scenarios
    from longcomp_bench.splits.api import load_setting

    table, _, _ = load_setting("closed_world", frozen.dataset, frozen.version, splits_dir)
    sid = np.asarray(table.column("scenario_id").to_pylist(), dtype=str)
    tid = np.asarray(table.column("track_id").to_pylist(), dtype=np.int64)
    expected = np.stack([table.column(f"kalman_{h}s").to_numpy() for h in (2, 4, 6)], axis=1).astype(
        np.float64
    )
    classes = np.asarray(table.column("difficulty_class").to_pylist(), dtype=str)
    database = read_database(db)
    require_scenarios(database, sid, needed_by=benchmark_name(frozen))
    got = np.empty_like(expected)
    order = np.argsort(sid, kind="stable")
    bounds = np.flatnonzero(np.r_[True, sid[order][1:] != sid[order][:-1], True])
    for start, stop in zip(bounds[:-1], bounds[1:]):
        rows = order[start:stop]
        scenario = database.get(str(sid[rows[0]]))
        future, future_valid, _ = extract_futures(scenario, tid[rows])
        ids = scenario.tracks.int_ids()
        where = np.argsort(ids, kind="stable")
        track_rows = where[np.searchsorted(ids[where], tid[rows])]
        now = scenario.current_time_index + 1
        got[rows] = kalman_difficulty(
            scenario.tracks.position[track_rows, :now, :2],
            scenario.tracks.valid[track_rows, :now],
            future,
            future_valid,
        )
    defined = (expected >= 0) & (got >= 0)
    diff = float(np.abs(expected - got)[defined].max(initial=0.0))
    return ContentCheck(
        agents=len(sid),
        scenarios=len(bounds) - 1,
        kalman_max_abs_diff_m=diff,
        undefined_mismatches=int(((expected >= 0) != (got >= 0)).any(axis=1).sum()),
        class_mismatches=int((difficulty_class(got) != classes).sum()),
    )


def card_fingerprint(frozen: FrozenRecipe, splits_dir: str | os.PathLike[str] | None = None) -> str:
    """The database fingerprint the split cards of ``frozen`` record (both settings must agree).

    Raises:
        ManifestError: a card lacks it, or the settings' cards disagree.
    """
    from longcomp_bench.splits.api import load_setting

    found: dict[str, str] = {}
    for setting in ("closed_world", "open_world"):
        _, card, path = load_setting(setting, frozen.dataset, frozen.version, splits_dir)
        value = (card.get("source") or {}).get("database_fingerprint")
        if not value:
            raise ManifestError(f"the card of {path} records no source database_fingerprint")
        found[setting] = str(value)
    if len(set(found.values())) != 1:
        raise ManifestError(
            f"the cards of {benchmark_name(frozen)} record different database fingerprints: {found}"
        )
    return found["closed_world"]


def materialize(
    frozen: FrozenRecipe,
    out: str | os.PathLike[str],
    *,
    workers: int = 2,
    splits_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> Materialized:
    """Write exactly the scenario database ``frozen`` was built from, and check it against its cards.

    Resumable: finished shards already in ``out`` are kept, so a second call only re-checks.

    Args:
        frozen: the recipe (``recipe(dataset, version)``).
        out: the database folder to write.
        workers: worker processes.
        splits_dir: where the benchmark's cards are (default: the search path of ``load_split``).
        progress: progress bar on stderr.

    Returns:
        The database written, its fingerprint and the time it took.

    Raises:
        ManifestError: the database written does not have the fingerprint the cards record (it is
            left in place for inspection), or the cards lack one.
        ConfigError: ``out`` holds a synthetic database of another seed, size or config.
    """
    from longcomp_bench.io.database import database_fingerprint
    from longcomp_bench.parallel import get_executor
    from longcomp_bench.synth import write_synthetic_database

    start = time.perf_counter()
    expected = card_fingerprint(frozen, splits_dir)
    executor = get_executor("process" if workers > 1 else "sequential", workers=workers, progress=progress)
    db = write_synthetic_database(
        out, frozen.scenarios, seed=frozen.synth_seed, config=frozen.synth_config, executor=executor
    )
    fingerprint = database_fingerprint(db)
    if fingerprint == expected:
        return Materialized(Path(db), frozen.scenarios, fingerprint, time.perf_counter() - start)
    content = verify_database_content(db, frozen, splits_dir)
    if not content.ok:
        raise ManifestError(
            f"database {db} has fingerprint {fingerprint}, but the split cards of {benchmark_name(frozen)} record "
            f"{expected}, and its content differs from the manifests ({content.class_mismatches} difficulty "
            f"classes and {content.undefined_mismatches} defined horizons differ; Kalman difficulty up to "
            f"{content.kalman_max_abs_diff_m:.3g} m apart): it is not the database the benchmark was built from "
            "(was it generated by another version of the generator?)"
        )
    return Materialized(
        Path(db), frozen.scenarios, fingerprint, time.perf_counter() - start, exact=False, content=content
    )


def regenerate(
    frozen: FrozenRecipe,
    work_dir: str | os.PathLike[str],
    *,
    workers: int = 2,
    scenarios: int | None = None,
    progress: bool = True,
    refit: bool | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
) -> Path:
    """Run the whole chain of ``frozen`` into ``work_dir``; returns the splits folder it wrote.

    Every stage is resumable, so an interrupted regeneration continues where it stopped.

    Args:
        frozen: the recipe.
        work_dir: folder for ``db/``, ``features/``, ``contexts/`` and ``splits/``.
        workers: worker processes for the sharded stages.
        scenarios: generate only this many scenarios instead of the recipe's (for smoke tests;
            the result is then not comparable to the frozen manifests).
        progress: progress bars on stderr.
        refit: fit the context model anew from the recipe's seed instead of labelling with the
            shipped one. None (default) refits only when the benchmark ships no model (v1).
        splits_dir: where the benchmark's shipped model is looked up (as ``load_split``).
    """
    from longcomp_bench.contexts.pipeline import label_features
    from longcomp_bench.features import FeatureConfig
    from longcomp_bench.features.pipeline import characterize_database
    from longcomp_bench.parallel import get_executor
    from longcomp_bench.splits.build import build_settings
    from longcomp_bench.splits.context_model import load_context_model
    from longcomp_bench.synth import write_synthetic_database

    refit = (not frozen.ships_context_model) if refit is None else refit
    if not refit and not frozen.ships_context_model:
        raise ConfigError(
            f"{frozen.dataset} v{frozen.version} ships no context model; regenerate it with refit=True"
        )
    work = Path(work_dir)
    executor = get_executor("process" if workers > 1 else "sequential", workers=workers, progress=progress)
    db = write_synthetic_database(
        work / "db",
        scenarios or frozen.scenarios,
        seed=frozen.synth_seed,
        config=frozen.synth_config,
        executor=executor,
    )
    features = characterize_database(
        db, work / "features", FeatureConfig(), agents=frozen.agents, executor=executor
    )
    model = None if refit else load_context_model(frozen.dataset, frozen.version, splits_dir)
    contexts = label_features(
        features, work / "contexts", frozen.context_config, progress=progress, model=model, executor=executor
    )
    splits = work / "splits"
    commands = frozen.commands(str(work)) if refit else frozen.regeneration_commands(str(work))
    # A regeneration is the frozen name by construction; where it differs from the shipped
    # manifests (a refit on another CPU), the cards record that they shadow the shipped ones.
    build_settings(
        features,
        contexts,
        splits,
        config=frozen.split_config,
        command=" && ".join(commands),
        dataset=frozen.dataset,
        version=frozen.version,
        db=db,
        allow_shadowing=True,
    )
    return splits


def compare_to_frozen(
    splits_dir: str | os.PathLike[str],
    frozen: FrozenRecipe,
    frozen_dir: str | os.PathLike[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Agreement of regenerated manifests with the shipped ones, per setting.

    Returns:
        ``{setting: {"content_match": bool, "same_agents": bool, "split_agreement": float,
        "c_e_agreement": float, ...}}`` (see ``splits.report.compare_manifests``).
    """
    from longcomp_bench.splits import load_split
    from longcomp_bench.splits.report import compare_manifests

    out: dict[str, dict[str, Any]] = {}
    for setting in ("closed_world", "open_world"):
        mine = _whole_setting(load_split, setting, frozen, splits_dir)
        shipped = _whole_setting(load_split, setting, frozen, frozen_dir)
        report = compare_manifests(mine[0], shipped[0])
        report["content_match"] = mine[1] == shipped[1]
        out[setting] = report
    return out


def _whole_setting(load_split: Any, setting: str, frozen: FrozenRecipe, splits_dir: Any) -> tuple[Any, str]:
    import pyarrow as pa

    parts = [
        load_split(setting, name, frozen.dataset, frozen.version, splits_dir=splits_dir)
        for name in ("train", "val", "test_seen", "test_unseen")
    ]
    return pa.concat_tables([p.manifest for p in parts]), parts[0].card["content_sha256"]
