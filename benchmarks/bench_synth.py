"""Benchmark the synthetic generator: scenarios per second, generation alone and written to disk.

Usage::

    python benchmarks/bench_synth.py                      # 512 scenarios, 1 and 2 workers
    python benchmarks/bench_synth.py --scenarios 10000 --workers 2 --write
    python benchmarks/bench_synth.py --check 2000         # write, read back, validate
    python benchmarks/bench_synth.py --realism 256        # the docs' realism table

Prints one line per measurement: wall-clock seconds, scenarios per second, the time the target
(10,000 scenarios) would take at that rate, and the CPU seconds per scenario of this process
and its workers (on a shared machine, ``2 / cpu`` is the rate two free cores would give).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor
from longcomp_bench.synth import SynthConfig, generate, write_synthetic_database

TARGET = 10_000


def _count_block(job: tuple[int, int, int]) -> int:
    start, count, seed = job
    return sum(1 for _ in generate(count, seed=seed, start=start))


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_generate(n: int, workers: int, seed: int) -> tuple[float, float]:
    size = SynthConfig().batch_size
    jobs = [(start, min(size * 4, n - start), seed) for start in range(0, n, size * 4)]
    executor = SequentialExecutor(progress=False) if workers <= 1 else ProcessExecutor(workers=workers, progress=False)
    t0, c0 = time.perf_counter(), _cpu()
    done = sum(executor.map(_count_block, jobs))
    elapsed, cpu = time.perf_counter() - t0, _cpu() - c0
    assert done == n
    return elapsed, cpu


def bench_write(n: int, workers: int, seed: int, keep: Path | None) -> tuple[float, float]:
    folder = keep or Path(tempfile.mkdtemp(prefix="bench_synth_"))
    executor = SequentialExecutor(progress=False) if workers <= 1 else ProcessExecutor(workers=workers, progress=False)
    t0, c0 = time.perf_counter(), _cpu()
    write_synthetic_database(folder, n, seed, SynthConfig(), executor)
    elapsed, cpu = time.perf_counter() - t0, _cpu() - c0
    if keep is None:
        shutil.rmtree(folder, ignore_errors=True)
    return elapsed, cpu


def report(what: str, n: int, workers: int, timing: tuple[float, float]) -> None:
    seconds, cpu = timing
    rate = n / seconds
    print(f"{what:9s} n={n:6d} workers={workers}  {seconds:8.2f} s  {rate:8.1f} scenarios/s  "
          f"({TARGET / rate:6.1f} s for {TARGET:,})  cpu {1000 * cpu / n:6.1f} ms/scenario  "
          f"load {os.getloadavg()[0]:.1f}")


def check(n: int, workers: int) -> None:
    from longcomp_bench.io.database import read_database
    from longcomp_bench.io.validate import validate_scenario

    folder = Path(tempfile.mkdtemp(prefix="check_synth_"))
    try:
        report("write", n, workers, bench_write(n, workers, 0, folder))
        t0 = time.perf_counter()
        db = read_database(folder)
        for scenario in db:
            validate_scenario(scenario)
        print(f"read back and validated {len(db)} scenarios in {time.perf_counter() - t0:.1f} s; "
              f"{sum(p.stat().st_size for p in folder.rglob('*.pkl')) / 1e6:.0f} MB on disk")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def realism(n: int) -> None:
    from longcomp_bench.synth.realism import markdown_table, summarize

    columns = {"synthetic": summarize(generate(n, seed=0))}
    data = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    raw = data / "womd_raw" / "motion_data_one_scenario.tfrecord"
    if raw.exists():
        from longcomp_bench.io.womd import read_womd_tfrecord

        columns["WOMD (raw sample)"] = summarize(read_womd_tfrecord(raw))
    overpass = data / "scenarionet" / "overpass"
    if overpass.exists():
        from longcomp_bench.io.database import read_database

        columns["WOMD (ScenarioNet, 20 s)"] = summarize(read_database(overpass))
    print(markdown_table(columns))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=512)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="also time writing the ScenarioNet database")
    parser.add_argument("--check", type=int, default=0, help="write N scenarios, read back and validate")
    parser.add_argument("--realism", type=int, default=0, help="print the realism table over N scenarios")
    args = parser.parse_args(argv)
    if args.realism:
        realism(args.realism)
        return 0
    if args.check:
        check(args.check, max(args.workers))
        return 0
    for workers in args.workers:
        report("generate", args.scenarios, workers, bench_generate(args.scenarios, workers, args.seed))
        if args.write:
            report("write", args.scenarios, workers, bench_write(args.scenarios, workers, args.seed, None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
