"""Benchmark of the evaluator: agents per second against the memory-read floor, in memory and streamed.

In memory (default), for each ``--agents`` count, on synthetic agents with gaps and truncated
futures (6 modes x 80 steps), all in one process on the same arrays:

* floor: ``np.sum`` over the float32 predictions (each byte read once);
* a plain float64 numpy pass (the metrics written the obvious way, in 512-agent blocks), which is
  also the reference the kernels' values are compared with;
* ``agent_metrics`` with the compiled and the numpy kernel, on 1 and 2 threads;
* ``evaluate()`` end to end (keys checked, batches validated, scored, aggregated, no bootstrap)
  on an in-memory ``Submission`` and ``GroundTruth``, with the predictions in ground-truth order
  and in another order; the ground-truth object is new for every run, so nothing cached by an
  earlier run is reused (its label encodings and key index are built each time), and once more
  with one ground-truth object kept across runs, as a training loop that evaluates every epoch
  would.

Times are CPU seconds of this process (steady on a shared machine) and wall seconds, the best of
``--repeat`` runs; imports and kernel compilation are not timed. The load average is printed.

``--streamed N`` also writes a ground-truth cache and a sharded submission of N agents to a
temporary folder and times, each in a fresh process (so that peak RSS is the step's own), a
plain pass reading the predictions from the shards and ``evaluate(..., gt=cache)`` streaming
them, without and with 1,000 bootstrap replicates.

Usage: ``python benchmarks/bench_evaluate.py [--agents 20000 200000] [--repeat 3] [--streamed 200000]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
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
PLAIN_BLOCK_AGENTS = 512  # agents per block of the plain numpy pass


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


# ------------------------------------------------------------------------------------------------
# in memory: the read floor, a plain float64 numpy pass, the kernel and evaluate() on the same arrays


def synthetic_agents(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(trajectories, probabilities, future, future_valid) of ``n`` agents, 6 modes x 80 steps.

    Agents lie anywhere in a 16 km square (so float32 predictions carry WOMD-like magnitudes);
    5% of the future steps are missing, 20% of the futures end early and 1% have no valid step.
    """
    rng = np.random.default_rng(seed)
    origin = rng.uniform(-8000, 8000, size=(n, 1, 2))
    t = (np.arange(1, 81) * 0.1)[None, :, None]
    future = origin + rng.normal(0, 8, size=(n, 1, 2)) * t
    valid = rng.random((n, 80)) > 0.05
    truncated = rng.random(n) < 0.2
    valid[truncated] &= np.arange(80)[None, :] < rng.integers(1, 80, size=(int(truncated.sum()), 1))
    valid[rng.random(n) < 0.01] = False
    future[~valid] = 0.0
    traj = np.empty((n, 6, 80, 2), dtype=np.float32)
    for s in range(0, n, CHUNK):  # the noise is drawn in chunks to bound memory
        e = min(n, s + CHUNK)
        traj[s:e] = future[s:e, None] + rng.normal(0, 2, size=(e - s, 6, 80, 2))
    prob = rng.dirichlet(np.ones(6), size=n).astype(np.float32)
    return traj, prob, future, valid


def plain_numpy_metrics(
    traj: np.ndarray, prob: np.ndarray, future: np.ndarray, valid: np.ndarray, block: int = PLAIN_BLOCK_AGENTS
) -> np.ndarray:
    """The metrics written the obvious way in float64 numpy, ``block`` agents at a time (the reference)."""
    n = len(traj)
    out = np.full((n, 4), np.nan)
    steps = np.arange(traj.shape[2])
    for s in range(0, n, block):
        e = min(n, s + block)
        diff = traj[s:e] - future[s:e, None]  # float64 (b, K, 80, 2)
        dist = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
        v = valid[s:e]
        count = v.sum(axis=1)
        ade = (dist * v[:, None, :]).sum(axis=-1) / np.maximum(count, 1)[:, None]
        last = np.where(v, steps[None, :], -1).max(axis=1)
        fde = dist[np.arange(e - s), :, np.maximum(last, 0)]
        best = fde.argmin(axis=1)
        min_fde = fde[np.arange(e - s), best]
        rows = np.flatnonzero(count > 0) + s
        ok = count > 0
        out[rows, 0] = ade.min(axis=1)[ok]
        out[rows, 1] = min_fde[ok]
        out[rows, 2] = (min_fde + (1.0 - prob[s:e][np.arange(e - s), best].astype(np.float64)) ** 2)[ok]
        out[rows, 3] = (min_fde > 2.0)[ok]
    return out


def _best(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(best CPU seconds of this process, best wall seconds) over ``repeat`` runs of ``fn``."""
    best_cpu = best_wall = float("inf")
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return best_cpu, best_wall


def in_memory(n: int, repeat: int) -> None:
    """Every in-memory measurement on one set of ``n`` agents, printed as one table."""
    from longcomp_bench.evaluation.api import evaluate
    from longcomp_bench.evaluation.groundtruth import GroundTruth
    from longcomp_bench.evaluation.metrics import agent_metrics, resolve_kernel
    from longcomp_bench.evaluation.submission import Submission, SubmissionMeta

    traj, prob, future, valid = synthetic_agents(n)
    rng = np.random.default_rng(1)
    gt = ground_truth_from_arrays(
        _manifest(n, rng), SHA, future, valid, setting="closed_world", dataset="longcomp-synth"
    )
    meta = SubmissionMeta("longcomp-synth", "closed_world", "test_unseen", "bench", SHA)
    sub = Submission(gt.scenario_id, gt.track_id, traj, prob, meta)
    # The same agents in another order than the ground truth's: every key is looked up.
    order = rng.permutation(n)
    shuffled_gt = gt.take(order)

    def fresh(truth: GroundTruth) -> GroundTruth:
        # A new object over the same arrays: no label encodings or key index cached from a former run.
        return dataclasses.replace(truth)

    def run_evaluate(truth: GroundTruth, threads: int, kernel: str, reuse: bool = False) -> None:
        config = EvalConfig(n_bootstrap=0, threads=threads, kernel=kernel)
        evaluate(sub, gt=truth if reuse else fresh(truth), config=config)

    compiled = resolve_kernel("auto") == "compiled"
    agent_metrics(traj[:8], prob[:8], future[:8], valid[:8])  # compile (or load) the kernel before timing
    reference = plain_numpy_metrics(traj, prob, future, valid)
    kernel_values = agent_metrics(traj, prob, future, valid).values
    numpy_values = agent_metrics(traj, prob, future, valid, kernel="numpy").values
    rows: list[tuple[str, tuple[float, float]]] = [
        ("floor: np.sum over the float32 predictions", _best(lambda: np.sum(traj), repeat)),
        (
            f"plain float64 numpy pass ({PLAIN_BLOCK_AGENTS}-agent blocks)",
            _best(lambda: plain_numpy_metrics(traj, prob, future, valid), repeat),
        ),
    ]
    kernels = (["compiled"] if compiled else []) + ["numpy"]
    for kernel in kernels:
        for threads in (1, 2):
            rows.append(
                (
                    f"agent_metrics, {kernel} kernel, {threads} thread{'s' if threads > 1 else ''}",
                    _best(
                        lambda k=kernel, t=threads: agent_metrics(
                            traj, prob, future, valid, kernel=k, threads=t
                        ),
                        repeat,
                    ),
                )
            )
    if compiled:
        strict = strict_order_kernel()
        out, finite = np.empty((n, 4)), np.empty(n, dtype=bool)
        rows_all = np.arange(n, dtype=np.int64)
        strict(traj[:8], prob[:8], future, valid, rows_all[:8], 2.0, out[:8], finite[:8])  # compile first
        rows.append(
            (
                "variant: compiled, strict float order (no SIMD sum)",
                _best(lambda: strict(traj, prob, future, valid, rows_all, 2.0, out, finite), repeat),
            )
        )
    for kernel in kernels[:1]:
        for threads in (1, 2):
            plural = "s" if threads > 1 else ""
            rows.append(
                (
                    f"evaluate(), in ground-truth order, {threads} thread{plural}",
                    _best(lambda t=threads, k=kernel: run_evaluate(gt, t, k), repeat),
                )
            )
            rows.append(
                (
                    f"evaluate(), in another order, {threads} thread{plural}",
                    _best(lambda t=threads, k=kernel: run_evaluate(shuffled_gt, t, k), repeat),
                )
            )
        run_evaluate(gt, 1, kernel, reuse=True)  # encodes the labels once, as a kept ground truth has
        rows.append(
            (
                "evaluate(), in ground-truth order, ground truth kept, 1 thread",
                _best(lambda k=kernel: run_evaluate(gt, 1, k, reuse=True), repeat),
            )
        )
    floor_cpu = rows[0][1][0]
    kernel_cpu = dict(rows)[f"agent_metrics, {kernels[0]} kernel, 1 thread"][0]
    print(
        f"\n{n:,} agents in memory ({traj.nbytes / 1e6:,.0f} MB of float32 predictions), best of {repeat}; "
        f"load average {_load()}"
    )
    print(
        f"{'':58s} {'CPU s':>8s} {'agents/s (CPU)':>15s} {'x floor':>8s} {'x kernel':>9s} {'wall s':>8s} "
        f"{'agents/s (wall)':>16s}"
    )
    for label, (cpu, wall) in rows:
        print(
            f"{label:58s} {cpu:8.3f} {n / cpu:15,.0f} {cpu / floor_cpu:8.1f} {cpu / kernel_cpu:9.2f} "
            f"{wall:8.3f} {n / wall:16,.0f}"
        )
    print("(threads > 1: the CPU columns add up the threads; their speed-up shows in the wall columns)")
    ok = ~np.isnan(reference)
    for name, values in (("kernel (auto)", kernel_values), ("numpy kernel", numpy_values)):
        same_nan = np.array_equal(np.isnan(values), ~ok)
        print(
            f"{name} vs plain float64 pass: max |difference| {np.abs(values[ok] - reference[ok]).max():.2e} m"
            f"{'' if same_nan else ' (NaN rows differ!)'}"
        )


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def strict_order_kernel() -> Callable[..., None]:
    """The package's compiled kernel recompiled without ``fastmath``: the 80-step sums stay in
    strict left-to-right order, so the compiler cannot spread them over SIMD lanes."""
    import types

    import numba

    from longcomp_bench.evaluation import compiled_metrics

    options = {"nogil": True, "error_model": "numpy"}
    inner = numba.njit(**options)(compiled_metrics._mode_distance_sum.py_func)
    outer = compiled_metrics.metrics_kernel.py_func
    namespace = {**outer.__globals__, "_mode_distance_sum": inner}
    return numba.njit(**options)(types.FunctionType(outer.__code__, namespace, outer.__name__))


def streamed(n: int, shard: int, threads: int, repeat: int) -> None:
    """The streamed measurements: a sharded submission on disk, each step in a fresh process."""
    with tempfile.TemporaryDirectory(prefix="bench_evaluate_") as tmp:
        folder = Path(tmp)
        # Every step runs in its own process, this one included, so that each peak RSS is that step's.
        t0 = time.perf_counter()
        run_child(f"prepare:{n}:{shard}", folder, threads)
        shards = len(list((folder / "pred").glob("part-*.npz")))
        print(
            f"\nstreamed: {n:,} agents in {shards} shards of <= {shard:,} "
            f"({n * 6 * 80 * 2 * 4 / 1e6:,.0f} MB of float32 trajectories); "
            f"data written in {time.perf_counter() - t0:.1f} s; threads = {threads}; load average {_load()}"
        )
        floor = run_child("floor", folder, threads, repeat)
        _report("floor: np.sum over the prediction arrays", floor, None)
        for task, label in (
            ("evaluate", "evaluate, no bootstrap"),
            ("evaluate_bootstrap", "evaluate, 1,000 bootstrap replicates"),
        ):
            _report(label, run_child(task, folder, threads, repeat), floor["seconds"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--agents",
        type=int,
        nargs="*",
        default=[20_000, 200_000],
        help="agent counts of the in-memory measurements",
    )
    parser.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best is printed")
    parser.add_argument(
        "--streamed",
        type=int,
        default=0,
        metavar="N",
        help="also time evaluation streamed from a sharded submission of N agents",
    )
    parser.add_argument("--shard", type=int, default=25_000, help="agents per submission shard (--streamed)")
    parser.add_argument(
        "--threads",
        type=int,
        default=EvalConfig().threads,
        help="kernel and bootstrap threads of the streamed measurements",
    )
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--folder", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.folder, args.threads, args.repeat)))
        return
    # The streamed steps first: a child process inherits its parent's peak RSS on Linux, so the
    # parent must not have held the in-memory arrays yet.
    if args.streamed:
        streamed(args.streamed, args.shard, args.threads, args.repeat)
    for n in args.agents:
        in_memory(n, args.repeat)


if __name__ == "__main__":
    main()
