"""Small real leaderboards for the tests: registered splits, ground truths and ``evaluate()`` results.

The splits are built by ``longcomp_bench.splits.build.write_settings`` from hand-made agents, so
their manifests, cards and sha256 are real; the ground truth holds random-walk futures of the
test agents, and each method's predictions are the truth plus Gaussian noise whose scale grows
with the agent's Kalman difficulty (more on Unseen), so methods rank in a known order.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from longcomp_bench.errors import HeadlineClassWarning
from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import GroundTruth, ground_truth_from_arrays
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.splits import load_splits
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.build import write_settings
from longcomp_bench.splits.config import SplitConfig

DATASET: str = "toy-synth"
SETTINGS: tuple[str, ...] = ("closed_world", "open_world")
TEST_SPLITS: tuple[str, ...] = ("test_seen", "test_unseen")
TYPES: tuple[str, ...] = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
N_BOOTSTRAP: int = 50
# method -> (noise scale in metres, extra factor on Unseen, seeds)
METHODS: dict[str, tuple[float, float, int]] = {
    "constant_velocity": (3.0, 1.5, 1),
    "kalman": (2.5, 1.4, 1),
    "mtr": (1.5, 1.3, 3),
    "mtr_both": (1.3, 1.1, 3),
}


def split_agents(n_scenarios: int = 150, per_scenario: int = 6, seed: int = 0) -> SplitAgents:
    """Agents over 6 contexts per type with uneven populations and context-driven difficulty."""
    rng = np.random.default_rng(seed)
    sid = np.repeat([f"scn{i:04d}" for i in range(n_scenarios)], per_scenario)
    tid = np.tile(np.arange(per_scenario) * 7 + 100, n_scenarios).astype(np.int64)
    n = len(sid)
    types = np.array(TYPES)[rng.choice(len(TYPES), n, p=[0.6, 0.3, 0.1])]
    pop = 1.0 / np.arange(1, 7)
    k_e = rng.choice(6, n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (k_e * 3) % 6, rng.choice(6, n, p=pop / pop.sum()))
    k2 = (rng.uniform(1, 20, 6)[k_e] + rng.uniform(1, 20, 6)[k_s]) * rng.lognormal(0, 0.5, n) * 0.4
    return SplitAgents.from_arrays(
        sid,
        tid,
        types,
        np.char.add(np.char.add(types, "/"), k_e.astype(str)),
        np.char.add(np.char.add(types, "/"), k_s.astype(str)),
        np.stack([k2, 2.2 * k2, 3.5 * k2], 1),
    )


def build_splits(out: Path, *, seed: int = 0) -> Path:
    """A splits folder with both settings of ``DATASET`` v1 (``seed`` changes the uniform split)."""
    write_settings(split_agents(), out, config=SplitConfig(seed=seed), dataset=DATASET)
    return out


def ground_truth(splits_dir: Path, setting: str, *, seed: int = 0) -> GroundTruth:
    """Random-walk futures (metres) for the test agents of ``setting``."""
    splits = load_splits(setting, TEST_SPLITS, DATASET, None, splits_dir)
    manifest = pa.concat_tables([splits[s].manifest for s in TEST_SPLITS])
    rng = np.random.default_rng(seed)
    future = rng.normal(0.0, 1.0, (manifest.num_rows, 80, 2)).cumsum(axis=1) * 2.0
    valid = np.ones((manifest.num_rows, 80), dtype=bool)
    valid[:2, :] = False  # two agents without a valid future: excluded and counted
    return ground_truth_from_arrays(
        manifest, splits["test_seen"].sha256, future, valid, setting=setting, dataset=DATASET, version="1"
    )


def submissions(
    gt: GroundTruth,
    method: str,
    noise: float,
    unseen_factor: float,
    seed: int,
    splits: tuple[str, ...] = TEST_SPLITS,
) -> list[Submission]:
    """One noisy submission per split; the noise grows with the 6 s Kalman difficulty."""
    rng = np.random.default_rng([seed, *map(ord, method)])  # a stream per (method, seed), stable across runs
    out = []
    for split in splits:
        rows = np.flatnonzero(gt.split == split)
        scale = noise * (unseen_factor if split == "test_unseen" else 1.0) * (1.0 + 0.05 * seed)
        scale = scale * (1.0 + np.maximum(gt.kalman[rows, 2], 0.0) / 60.0)[:, None, None, None]
        traj = gt.future[rows][:, None] + rng.normal(0.0, 1.0, (len(rows), 6, 80, 2)) * scale
        prob = rng.random((len(rows), 6)) + 0.2
        prob /= prob.sum(axis=1, keepdims=True)
        out.append(
            Submission.from_arrays(
                gt.scenario_id[rows],
                gt.track_id[rows],
                traj,
                prob,
                dataset=gt.dataset,
                setting=gt.setting,
                split=split,
                method=method,
                manifest_sha256=gt.manifest_sha256,
            )
        )
    return out


def evaluate_method(
    gt: GroundTruth,
    splits_dir: Path,
    method: str,
    seed: int = 0,
    *,
    n_bootstrap: int = N_BOOTSTRAP,
    balanced_classes: str = "common",
) -> EvalResult:
    """``evaluate()`` of ``method``'s noisy predictions on both test splits.

    The splits hold the v1 situation: no hard agent in test_seen, a few in test_unseen, and medium
    below 50 agents in test_seen, so the default headline averages easy alone.
    """
    noise, factor, _ = METHODS[method]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadlineClassWarning)
        return evaluate(
            submissions(gt, method, noise, factor, seed),
            setting=gt.setting,
            gt=gt,
            dataset=DATASET,
            splits_dir=splits_dir,
            config=EvalConfig(n_bootstrap=n_bootstrap, balanced_classes=balanced_classes),
        )


@dataclass
class World:
    """Registered splits, ground truths and every method's results, per setting."""

    splits_dir: Path
    gts: dict[str, GroundTruth] = field(default_factory=dict)
    results: dict[tuple[str, str], list[EvalResult]] = field(default_factory=dict)


def build_world(
    root: Path, *, balanced_classes: str = "common", settings: tuple[str, ...] = SETTINGS
) -> World:
    world = World(build_splits(root / "splits"))
    for setting in settings:
        gt = ground_truth(world.splits_dir, setting)
        world.gts[setting] = gt
        for method, (_, _, n_seeds) in METHODS.items():
            world.results[(setting, method)] = [
                evaluate_method(gt, world.splits_dir, method, seed, balanced_classes=balanced_classes)
                for seed in range(n_seeds)
            ]
    return world


def command_for(method: str, setting: str) -> str:
    return f"longcomp train --model {method} --setting {setting} --preset cpu --seed 0 --out runs/{method}"


def write_leaderboard(world: World, out: Path) -> list[dict]:
    """Write one entry per (setting, method) under ``out``; returns the entries."""
    from longcomp_bench.leaderboard import make_entry, write_entry

    entries = []
    for (setting, method), results in world.results.items():
        learned = method.startswith("mtr")
        entry = make_entry(
            results[0],
            other_seeds=results[1:],
            seed_values=list(range(len(results))) if learned else None,
            splits_dir=world.splits_dir,
            command=command_for(method, setting),
            num_parameters=2_512_345 if learned else 0,
            validation_score=1.25 if learned else None,
            code_url="https://example.org/longcomp" if learned else None,
        )
        write_entry(entry, out)
        entries.append(entry)
    return entries
