"""Hand-built manifests, ground truths, scenarios and predictions for the evaluation tests."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from longcomp_bench.evaluation.groundtruth import GroundTruth, ground_truth_from_arrays
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.io.scenario import Scenario, Tracks

SHA: str = "ab" * 32
SETTING: str = "closed_world"
DATASET: str = "longcomp-synth"
CLASSES: tuple[str, ...] = ("easy", "medium", "hard", "none")
TYPES: tuple[str, ...] = ("VEHICLE", "PEDESTRIAN", "CYCLIST")


def manifest_table(
    n: int,
    *,
    seed: int = 0,
    splits: tuple[str, ...] = ("test_seen", "test_unseen"),
    n_contexts: int = 3,
) -> pa.Table:
    """A manifest of ``n`` agents over ``n // 3 + 1`` scenarios, labels drawn at random."""
    rng = np.random.default_rng(seed)
    scenario = np.array([f"scn{i // 3:05d}" for i in range(n)])
    track = (np.arange(n) % 3 * 100 + 7).astype(np.int64)
    types = np.array(TYPES)[rng.integers(0, len(TYPES), n)]
    kalman = rng.uniform(0, 90, size=(n, 3))
    cls = np.where(kalman[:, 2] < 30, "easy", np.where(kalman[:, 2] < 60, "medium", "hard"))
    none = rng.random(n) < 0.1
    kalman[none, 2] = -1.0
    cls = np.where(none, "none", cls)
    c_e = np.char.add(np.char.add(types, "/"), rng.integers(0, n_contexts, n).astype(str))
    c_s = np.char.add(np.char.add(types, "/"), rng.integers(0, n_contexts, n).astype(str))
    split = np.array(splits)[np.arange(n) % len(splits)]
    return pa.table(
        {
            "scenario_id": pa.array(scenario.tolist(), pa.string()),
            "track_id": pa.array(track, pa.int64()),
            "object_type": pa.array(types.tolist(), pa.string()),
            "split": pa.array(split.tolist(), pa.string()),
            "c_e": pa.array(c_e.tolist(), pa.string()),
            "c_s": pa.array(c_s.tolist(), pa.string()),
            "kalman_2s": kalman[:, 0],
            "kalman_4s": kalman[:, 1],
            "kalman_6s": kalman[:, 2],
            "kalman_mean": kalman.mean(axis=1),
            "difficulty_class": pa.array(cls.tolist(), pa.string()),
        }
    )


def random_futures(
    n: int, seed: int = 0, p_invalid: float = 0.1, n_empty: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 80, 2) futures around large global coordinates, and validity with gaps and empty agents."""
    rng = np.random.default_rng(seed)
    origin = rng.uniform(-5000, 5000, size=(n, 1, 2))
    velocity = rng.normal(0, 5, size=(n, 1, 2))
    t = (np.arange(1, 81) * 0.1)[None, :, None]
    future = origin + velocity * t + rng.normal(0, 0.2, size=(n, 80, 2))
    valid = rng.random((n, 80)) > p_invalid
    valid[:n_empty] = False
    return future, valid


def make_gt(
    n: int = 120, *, seed: int = 0, splits: tuple[str, ...] = ("test_seen", "test_unseen"), n_empty: int = 2
) -> GroundTruth:
    """A ground truth of ``n`` agents with random labels and futures (``n_empty`` without a valid step)."""
    future, valid = random_futures(n, seed, n_empty=n_empty)
    return ground_truth_from_arrays(
        manifest_table(n, seed=seed, splits=splits), SHA, future, valid, setting=SETTING, dataset=DATASET
    )


def predictions_for(
    gt: GroundTruth, split: str | None = None, *, seed: int = 1, noise: float = 2.0, method: str = "noisy"
) -> Submission:
    """Noisy predictions for every agent of ``split`` (all agents when None), probabilities random."""
    rows = np.flatnonzero(gt.split == split) if split is not None else np.arange(len(gt))
    rng = np.random.default_rng(seed)
    traj = gt.future[rows][:, None] + rng.normal(0, noise, size=(len(rows), 6, 80, 2))
    prob = rng.random((len(rows), 6)) + 0.05
    prob /= prob.sum(axis=1, keepdims=True)
    return Submission.from_arrays(
        gt.scenario_id[rows],
        gt.track_id[rows],
        traj,
        prob,
        dataset=gt.dataset,
        setting=gt.setting,
        split=split or "test_unseen",
        method=method,
        manifest_sha256=gt.manifest_sha256,
    )


def make_scenario(
    scenario_id: str,
    track_ids: list[str],
    types: list[str],
    *,
    seed: int = 0,
    num_steps: int = 91,
    current: int = 10,
) -> Scenario:
    """A scenario with straight-line tracks; position[i, t] = (1000 + 10 i + t, -500 + 2 t), some gaps."""
    a = len(track_ids)
    t = np.arange(num_steps, dtype=np.float64)
    position = np.zeros((a, num_steps, 3))
    position[:, :, 0] = 1000.0 + 10.0 * np.arange(a)[:, None] + t[None, :]
    position[:, :, 1] = -500.0 + 2.0 * t[None, :]
    valid = np.ones((a, num_steps), dtype=bool)
    rng = np.random.default_rng(seed)
    valid[:, current + 1 :] &= rng.random((a, num_steps - current - 1)) > 0.1
    position[~valid] = np.nan  # values at invalid steps are meaningless
    tracks = Tracks(
        ids=np.array(track_ids),
        object_types=np.array(types),
        position=position,
        heading=np.zeros((a, num_steps)),
        velocity=np.zeros((a, num_steps, 2)),
        size=np.ones((a, num_steps, 3)),
        valid=valid,
    )
    return Scenario(
        scenario_id=scenario_id,
        dataset=DATASET,
        timestamps=t * 0.1,
        current_time_index=current,
        tracks=tracks,
        tracks_to_predict=np.arange(a, dtype=np.int64),
        tracks_to_predict_difficulty=np.zeros(a, dtype=np.int64),
    )


def class_benchmark(
    counts: dict[str, dict[str, int]], errors: dict[str, dict[str, float]], *, method: str = "offset"
) -> tuple[GroundTruth, list[Submission]]:
    """A tiny benchmark whose splits hold ``counts[split][class]`` agents, and predictions whose
    every mode is the truth shifted by ``errors[split][class]`` metres, with all the probability
    on mode 0: each agent's minADE, minFDE and Brier-minFDE are exactly its class's error.

    Returns:
        The ground truth (every future step valid) and one submission per split.
    """
    cls = np.array([c for split in counts for c, n in counts[split].items() for _ in range(n)])
    split = np.array([s for s in counts for c, n in counts[s].items() for _ in range(n)])
    error = np.array([errors[s][c] for s in counts for c, n in counts[s].items() for _ in range(n)])
    n = len(cls)
    rng = np.random.default_rng(0)
    kalman6 = np.select([cls == "easy", cls == "medium", cls == "hard"], [10.0, 40.0, 80.0], -1.0)
    types = np.array(TYPES)[np.arange(n) % len(TYPES)]
    context = np.char.add(np.char.add(types, "/"), (np.arange(n) % 2).astype(str))
    table = pa.table(
        {
            "scenario_id": pa.array([f"scn{i:05d}" for i in range(n)], pa.string()),
            "track_id": pa.array(np.full(n, 7), pa.int64()),
            "object_type": pa.array(types.tolist(), pa.string()),
            "split": pa.array(split.tolist(), pa.string()),
            "c_e": pa.array(context.tolist(), pa.string()),
            "c_s": pa.array(context.tolist(), pa.string()),
            "kalman_2s": kalman6 / 4,
            "kalman_4s": kalman6 / 2,
            "kalman_6s": kalman6,
            "kalman_mean": kalman6 / 2,
            "difficulty_class": pa.array(cls.tolist(), pa.string()),
        }
    )
    future = rng.uniform(-100, 100, size=(n, 1, 2)) + np.cumsum(rng.normal(0, 1, size=(n, 80, 2)), axis=1)
    gt = ground_truth_from_arrays(
        table, SHA, future, np.ones((n, 80), dtype=bool), setting=SETTING, dataset=DATASET
    )
    subs = []
    for name in counts:
        rows = np.flatnonzero(gt.split == name)
        traj = np.repeat(gt.future[rows][:, None], 6, axis=1)
        traj[..., 0] += error[rows][:, None, None]
        subs.append(
            Submission.from_arrays(
                gt.scenario_id[rows],
                gt.track_id[rows],
                traj,
                np.eye(6)[np.zeros(len(rows), dtype=int)],
                dataset=gt.dataset,
                setting=gt.setting,
                split=name,
                method=method,
                manifest_sha256=gt.manifest_sha256,
            )
        )
    return gt, subs
