"""Benchmark the synthetic generator: speed, realism and the difficulty mix of each generator version.

Usage::

    python benchmarks/bench_synth.py                                  # 512 scenarios, v1 and v2, 1 and 2 workers
    python benchmarks/bench_synth.py --scenarios 2048 --workers 2 --write --generator v2
    python benchmarks/bench_synth.py --check 2000                     # write, read back, validate
    python benchmarks/bench_synth.py --realism 256                    # the docs' realism table (v1, v2, real)
    python benchmarks/bench_synth.py --difficulty 4096 --generator v2 # the docs' class-mix tables

Speed: one line per measurement with the wall-clock seconds, scenarios per second, the CPU
milliseconds per scenario of this process and its workers, the 10,000-scenario wall time that
CPU cost projects to on two free cores (``10,000 * cpu / 2``), and the load average. On a shared
machine the wall clock depends on the other jobs; the CPU time per scenario much less.

Difficulty: the Kalman difficulty of every focal agent (``tracks_to_predict``), computed with
``longcomp_bench.features.difficulty`` exactly as ``longcomp characterize`` does (same history
window and horizons, positions rounded to float32 as the database stores them), tabulated by
class, by object type and by the planted event the agent takes part in.
"""

from __future__ import annotations

import argparse
import collections
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor
from longcomp_bench.synth import SynthConfig, generate, write_synthetic_database
from longcomp_bench.synth.database import SIMULATION_BLOCK

TARGET = 10_000
TYPES = ("VEHICLE", "PEDESTRIAN", "CYCLIST")


def _count_block(job: tuple[int, int, int, str]) -> int:
    start, count, seed, generator = job
    return sum(
        1
        for _ in generate(
            count, seed=seed, config=SynthConfig.preset(generator), start=start, block_size=SIMULATION_BLOCK
        )
    )


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _executor(workers: int) -> SequentialExecutor | ProcessExecutor:
    return (
        SequentialExecutor(progress=False)
        if workers <= 1
        else ProcessExecutor(workers=workers, progress=False)
    )


def bench_generate(n: int, workers: int, seed: int, generator: str) -> tuple[float, float]:
    size = 256  # jobs of a shard's size, as the database writer uses
    jobs = [(start, min(size, n - start), seed, generator) for start in range(0, n, size)]
    executor = _executor(workers)
    t0, c0 = time.perf_counter(), _cpu()
    done = sum(executor.map(_count_block, jobs))
    elapsed, cpu = time.perf_counter() - t0, _cpu() - c0
    assert done == n
    return elapsed, cpu


def bench_write(n: int, workers: int, seed: int, generator: str, keep: Path | None) -> tuple[float, float]:
    folder = keep or Path(tempfile.mkdtemp(prefix="bench_synth_"))
    t0, c0 = time.perf_counter(), _cpu()
    write_synthetic_database(folder, n, seed, SynthConfig.preset(generator), _executor(workers))
    elapsed, cpu = time.perf_counter() - t0, _cpu() - c0
    if keep is None:
        shutil.rmtree(folder, ignore_errors=True)
    return elapsed, cpu


def _peak_rss_mb() -> float:
    """Largest resident set (MB) of this process and of any finished worker so far."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024


def report(what: str, generator: str, n: int, workers: int, timing: tuple[float, float]) -> None:
    seconds, cpu = timing
    ms = 1000 * cpu / n
    print(
        f"{what:9s} {generator} n={n:6d} workers={workers}  {seconds:8.2f} s  {n / seconds:7.1f} scenarios/s  "
        f"cpu {ms:6.1f} ms/scenario  -> {TARGET * ms / 2000:6.1f} s for {TARGET:,} on 2 free cores  "
        f"peak rss {_peak_rss_mb():5.0f} MB  load {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )


def check(n: int, workers: int, generator: str) -> None:
    from longcomp_bench.io.database import read_database
    from longcomp_bench.io.validate import validate_scenario

    folder = Path(tempfile.mkdtemp(prefix="check_synth_"))
    try:
        report("write", generator, n, workers, bench_write(n, workers, 0, generator, folder))
        t0 = time.perf_counter()
        db = read_database(folder)
        for scenario in db:
            validate_scenario(scenario)
        print(
            f"read back and validated {len(db)} scenarios in {time.perf_counter() - t0:.1f} s; "
            f"{sum(p.stat().st_size for p in folder.rglob('*.pkl')) / 1e6:.0f} MB on disk"
        )
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def realism(n: int, generators: list[str], data: Path) -> None:
    from longcomp_bench.synth.realism import markdown_table, summarize

    columns = {
        f"synthetic {g}": summarize(generate(n, seed=0, config=SynthConfig.preset(g))) for g in generators
    }
    raw = data / "womd_raw" / "motion_data_one_scenario.tfrecord"
    if raw.exists():
        from longcomp_bench.io.womd import read_womd_tfrecord

        columns["WOMD (raw sample)"] = summarize(read_womd_tfrecord(raw))
    overpass = data / "scenarionet" / "overpass"
    if overpass.exists():
        from longcomp_bench.io.database import read_database

        columns["WOMD (ScenarioNet, 20 s)"] = summarize(read_database(overpass))
    print(markdown_table(columns))


def focal_classes(scenarios: Iterable) -> Iterable[tuple[str, str, str]]:
    """``(difficulty class, object type, event type or "none")`` of every focal agent."""
    from longcomp_bench.features.config import FeatureConfig
    from longcomp_bench.features.difficulty import difficulty_class, kalman_difficulty

    config = FeatureConfig()
    for scenario in scenarios:
        cur = scenario.current_time_index
        start = max(0, cur + 1 - config.history_steps)
        rows = np.asarray(scenario.tracks_to_predict, dtype=np.int64)
        # As stored: ScenarioNet files hold float32 positions.
        xy = scenario.tracks.position[rows, :, :2].astype(np.float32).astype(np.float64)
        valid = scenario.tracks.valid[rows]
        kalman = kalman_difficulty(
            xy[:, start : cur + 1],
            valid[:, start : cur + 1],
            xy[:, cur + 1 :],
            valid[:, cur + 1 :],
            horizons=config.kalman_horizons,
            process_noise=config.kalman_process_noise,
            measurement_noise=config.kalman_measurement_noise,
        )
        classes = difficulty_class(kalman, config.difficulty_thresholds)
        event_of = {}
        for ev in scenario.extra_metadata["synth_events"]:
            for track in ev["track_ids"]:
                event_of.setdefault(scenario.tracks.index_of(track), ev["type"])
        for row, cls in zip(rows.tolist(), classes.tolist()):
            yield str(cls), str(scenario.tracks.object_types[row]), event_of.get(row, "none")


def difficulty(n: int, generators: list[str], seed: int) -> None:
    from longcomp_bench.features.difficulty import DIFFICULTY_LABELS

    for generator in generators:
        t0 = time.perf_counter()
        rows = list(focal_classes(generate(n, seed=seed, config=SynthConfig.preset(generator))))
        by_class = collections.Counter(c for c, _, _ in rows)
        by_type = collections.Counter((t, c) for c, t, _ in rows)
        by_event = collections.Counter((e, c) for c, _, e in rows)
        total = len(rows)
        print(
            f"\n{generator}: {n} scenarios (seed {seed}), {total} focal agents ({total / n:.2f} per scenario), "
            f"{time.perf_counter() - t0:.0f} s\n"
        )
        header = "| | " + " | ".join(DIFFICULTY_LABELS) + " | total |"
        print(header + "\n|---|" + "---|" * (len(DIFFICULTY_LABELS) + 1))
        print(
            "| all | "
            + " | ".join(f"{by_class[c]:,} ({100 * by_class[c] / total:.1f} %)" for c in DIFFICULTY_LABELS)
            + f" | {total:,} |"
        )
        for kind in TYPES:
            count = sum(by_type[(kind, c)] for c in DIFFICULTY_LABELS)
            if count:
                print(
                    f"| {kind} | "
                    + " | ".join(
                        f"{by_type[(kind, c)]:,} ({100 * by_type[(kind, c)] / count:.1f} %)"
                        for c in DIFFICULTY_LABELS
                    )
                    + f" | {count:,} |"
                )
        print("\n| focal agent's event | " + " | ".join(DIFFICULTY_LABELS) + " | total |")
        print("|---|" + "---|" * (len(DIFFICULTY_LABELS) + 1))
        events = sorted({e for _, _, e in rows}, key=lambda e: (e == "none", e))
        for event in events:
            cells = [by_event[(event, c)] for c in DIFFICULTY_LABELS]
            print(f"| {event} | " + " | ".join(f"{x:,}" for x in cells) + f" | {sum(cells):,} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=512)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--generator", nargs="+", default=["v1", "v2"], choices=["v1", "v2"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="also time writing the ScenarioNet database")
    parser.add_argument("--check", type=int, default=0, help="write N scenarios, read back and validate")
    parser.add_argument("--realism", type=int, default=0, help="print the realism table over N scenarios")
    parser.add_argument("--difficulty", type=int, default=0, help="print the class mix over N scenarios")
    parser.add_argument(
        "--data",
        type=Path,
        default=Path(__file__).resolve().parents[1].parent / "shared" / "data",
        help="folder of the real samples for --realism (default: ../shared/data)",
    )
    args = parser.parse_args(argv)
    if args.realism:
        realism(args.realism, args.generator, args.data)
        return 0
    if args.difficulty:
        difficulty(args.difficulty, args.generator, args.seed)
        return 0
    if args.check:
        for generator in args.generator:
            check(args.check, max(args.workers), generator)
        return 0
    for generator in args.generator:
        for workers in args.workers:
            report(
                "generate",
                generator,
                args.scenarios,
                workers,
                bench_generate(args.scenarios, workers, args.seed, generator),
            )
            if args.write:
                report(
                    "write",
                    generator,
                    args.scenarios,
                    workers,
                    bench_write(args.scenarios, workers, args.seed, generator, None),
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
