"""Benchmark of the evaluator: agents per second and peak memory, against a memory-bandwidth floor.

Writes a random ground-truth cache and a sharded submission of N agents to a temporary folder, then,
each in a fresh process (so that peak RSS is the evaluation's own):

* floor: one plain pass reading the prediction arrays from the shards (``np.sum`` per batch);
* evaluate: ``evaluate(..., gt=cache)`` streaming the shards, without and with 1,000 bootstrap
  replicates;
* kernel: the metric kernel alone on in-memory arrays, against ``np.sum`` over the same arrays.

Each measurement is the best of ``--repeat`` runs (the machine may be shared); imports are not timed.

Usage: ``python benchmarks/bench_evaluate.py [--agents 200000] [--shard 25000] [--threads 1] [--repeat 2]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa

from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import ground_truth_from_arrays
from longcomp_bench.evaluation.submission import SubmissionMeta, SubmissionWriter, open_submission

SHA = "0" * 64
CHUNK = 25_000  # agents generated at a time
KERNEL_AGENTS = 25_000  # agents held in memory for the kernel-only measurement (one shard)


def _manifest(n: int, rng: np.random.Generator) -> pa.Table:
    kalman = rng.uniform(0, 90, size=(n, 3))
    cls = np.where(kalman[:, 2] < 30, "easy", np.where(kalman[:, 2] < 60, "medium", "hard"))
    types = np.array(["VEHICLE", "PEDESTRIAN", "CYCLIST"])[rng.integers(0, 3, n)]
    ctx = np.char.add(np.char.add(types, "/"), rng.integers(0, 11, n).astype(str))
    ctx_s = np.char.add(np.char.add(types, "/"), rng.integers(0, 11, n).astype(str))
    return pa.table(
        {
            "scenario_id": [f"{i // 8:016x}" for i in range(n)],
            "track_id": pa.array(np.arange(n, dtype=np.int64) % 8 + 1000),
            "object_type": types.tolist(),
            "split": ["test_unseen"] * n,
            "c_e": ctx.tolist(),
            "c_s": ctx_s.tolist(),
            "kalman_2s": kalman[:, 0],
            "kalman_4s": kalman[:, 1],
            "kalman_6s": kalman[:, 2],
            "kalman_mean": kalman.mean(axis=1),
            "difficulty_class": cls.tolist(),
        }
    )


def prepare(folder: Path, n: int, shard: int) -> None:
    rng = np.random.default_rng(0)
    manifest = _manifest(n, rng)
    origin = rng.uniform(-8000, 8000, size=(n, 1, 2))
    t = (np.arange(1, 81) * 0.1)[None, :, None]
    future = origin + rng.normal(0, 8, size=(n, 1, 2)) * t
    valid = rng.random((n, 80)) > 0.05
    gt = ground_truth_from_arrays(
        manifest, SHA, future, valid, setting="closed_world", dataset="longcomp-synth"
    )
    gt.save(folder / "gt.npz")
    meta = SubmissionMeta("longcomp-synth", "closed_world", "test_unseen", "bench", SHA)
    sid, tid = gt.scenario_id, gt.track_id
    with SubmissionWriter(folder / "pred", meta, shard_size=shard, overwrite=True) as writer:
        for s in range(0, n, CHUNK):
            e = min(n, s + CHUNK)
            traj = (future[s:e, None] + rng.normal(0, 2, size=(e - s, 6, 80, 2))).astype(np.float32)
            prob = np.full((e - s, 6), 1 / 6, dtype=np.float32)
            writer.add(sid[s:e], tid[s:e], traj, prob)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _timed(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time of ``repeat`` runs: the machine is shared, the minimum is the least disturbed."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def child(task: str, folder: Path, threads: int, repeat: int) -> dict:
    if task.startswith("prepare:"):
        _, n, shard = task.split(":")
        start = time.perf_counter()
        prepare(folder, int(n), int(shard))
        return {"n": int(n), "seconds": time.perf_counter() - start, "peak_mb": _peak_mb()}
    # Imports happen before the clock starts (importing the package costs about a second).
    from longcomp_bench.evaluation.api import evaluate
    from longcomp_bench.evaluation.groundtruth import GroundTruth
    from longcomp_bench.evaluation.metrics import agent_metrics

    n = open_submission(folder / "pred").num_agents
    if task == "floor":

        def floor() -> None:
            for _, batch in open_submission(folder / "pred").iter_batches(EvalConfig().batch_agents):
                np.sum(batch.trajectories)
                np.sum(batch.probabilities)

        return {"n": n, "seconds": _timed(floor, repeat), "peak_mb": _peak_mb()}
    if task in ("evaluate", "evaluate_bootstrap"):
        config = EvalConfig(n_bootstrap=1000 if task == "evaluate_bootstrap" else 0, threads=threads)
        seconds = _timed(lambda: evaluate(folder / "pred", gt=folder / "gt.npz", config=config), repeat)
        return {"n": n, "seconds": seconds, "peak_mb": _peak_mb()}
    if task == "kernel":
        # A rate needs no more than the first KERNEL_AGENTS agents in memory.
        _, sub = next(open_submission(folder / "pred").iter_batches(KERNEL_AGENTS))
        gt = GroundTruth.load(folder / "gt.npz")
        m = len(sub)
        future, valid = gt.future[:m], gt.future_valid[:m]
        floor = _timed(lambda: np.sum(sub.trajectories), repeat)
        kernel = _timed(
            lambda: agent_metrics(sub.trajectories, sub.probabilities, future, valid, threads=threads), repeat
        )
        return {"n": m, "seconds": kernel, "floor": floor, "peak_mb": _peak_mb()}
    raise SystemExit(f"unknown task {task}")


def run_child(task: str, folder: Path, threads: int, repeat: int = 1) -> dict:
    out = subprocess.run(
        [
            sys.executable,
            __file__,
            "--child",
            task,
            "--folder",
            str(folder),
            "--threads",
            str(threads),
            "--repeat",
            str(repeat),
        ],
        capture_output=True,
        text=True,
    )
    if out.returncode:
        raise SystemExit(f"step {task} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _report(label: str, r: dict, floor_seconds: float | None) -> None:
    ratio = "" if floor_seconds is None else f", {r['seconds'] / floor_seconds:4.1f}x the floor"
    print(
        f"{label:38s} (streamed from the shards): {r['seconds']:6.2f} s = "
        f"{r['n'] / r['seconds']:>9,.0f} agents/s{ratio}, peak RSS {r['peak_mb']:,.0f} MB"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=200_000)
    parser.add_argument("--shard", type=int, default=25_000, help="agents per submission shard")
    parser.add_argument("--threads", type=int, default=EvalConfig().threads, help="kernel and bootstrap threads")
    parser.add_argument("--repeat", type=int, default=2, help="runs per measurement; the best is printed")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--folder", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.folder, args.threads, args.repeat)))
        return
    with tempfile.TemporaryDirectory(prefix="bench_evaluate_") as tmp:
        folder = Path(tmp)
        # Every step runs in its own process, this one included, so that each peak RSS is that step's.
        t0 = time.perf_counter()
        run_child(f"prepare:{args.agents}:{args.shard}", folder, args.threads)
        shards = len(list((folder / "pred").glob("part-*.npz")))
        print(
            f"agents: {args.agents:,} in {shards} shards of <= {args.shard:,} "
            f"({args.agents * 6 * 80 * 2 * 4 / 1e6:,.0f} MB of float32 trajectories); "
            f"data written in {time.perf_counter() - t0:.1f} s"
        )
        floor = run_child("floor", folder, args.threads, args.repeat)
        _report("floor: np.sum over the prediction arrays", floor, None)
        for task, label in (
            ("evaluate", "evaluate, no bootstrap"),
            ("evaluate_bootstrap", "evaluate, 1,000 bootstrap replicates"),
        ):
            _report(label, run_child(task, folder, args.threads, args.repeat), floor["seconds"])
        k = run_child("kernel", folder, args.threads, args.repeat)
        print(
            f"kernel alone, {k['n']:,} agents in memory: {k['n'] / k['seconds']:,.0f} agents/s, "
            f"{k['seconds'] / k['floor']:.1f}x an in-memory np.sum over them (threads = {args.threads})"
        )


if __name__ == "__main__":
    main()
