"""Characterization speed: focal agents per core in memory, and scenarios per second through the library.

In memory: times ``characterize_scenario`` (ego + social vectors + Kalman difficulty, scenarios
already in memory) on synthetic scenarios and, when given, on a real WOMD TFRecord and
ScenarioNet databases, for both focal-agent selections (CPU time of this process).

Library path (``--library DB`` and/or ``--library-synthetic N``): times the whole
``characterize_database`` job (read the database, characterize, write the parquet parts) with
``--workers`` processes, for both selections, and prints scenarios per second (wall, with the load
average: the machine may be shared) and the CPU milliseconds per scenario of all processes
together, split into the worker start-up and the steady work. ``2 cores / (steady CPU per
scenario)`` is the rate two free cores sustain on a large database. A one-process breakdown
per scenario (read, characterize, write) follows.

    python benchmarks/bench_characterize.py --synthetic 200 --womd PATH/TO/file.tfrecord --db PATH/TO/db
    python benchmarks/bench_characterize.py --synthetic 0 --library-synthetic 1024 --library PATH/TO/db --workers 1 2
    python benchmarks/bench_characterize.py --synthetic 0 --library-womd PATH/TO/file.tfrecord --womd-copies 64
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from longcomp_bench.features import characterize_database, characterize_scenario, ego_schema, social_schema
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor

_SELECTIONS = ("tracks_to_predict", "all")


def time_agents(scenarios: Sequence[Scenario], agents: str, repeat: int) -> tuple[int, float, float]:
    """(focal agents, best CPU seconds, best wall seconds over ``repeat`` passes) for all scenarios.

    CPU time of this process is the per-core cost even on a machine shared with other jobs;
    numpy runs these element-wise operations on one thread.
    """
    best_cpu = best_wall = float("inf")
    count = 0
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        count = sum(len(characterize_scenario(s, agents=agents, validate=False)) for s in scenarios)
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return count, best_cpu, best_wall


def report(name: str, scenarios: Sequence[Scenario], repeat: int) -> None:
    for agents in ("tracks_to_predict", "all"):
        count, cpu, wall = time_agents(scenarios, agents, repeat)
        print(
            f"{name:<26} {agents:<17} {len(scenarios):>4} scenarios {count:>6} agents "
            f"{cpu * 1e3 / max(len(scenarios), 1):7.2f} ms/scenario "
            f"{count / cpu if cpu > 0 else float('nan'):7.0f} focal agents/s per core (CPU time), "
            f"{count / wall if wall > 0 else float('nan'):7.0f} wall"
        )


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _startup_cpu_seconds() -> float:
    """CPU seconds a fresh worker process spends importing what a characterization shard needs."""
    code = "import longcomp_bench.features.pipeline, longcomp_bench.io.database, pyarrow.parquet"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def library(db: Path, workers: Sequence[int], label: str) -> None:
    """``characterize_database`` on ``db`` with each worker count and both selections."""
    from longcomp_bench.io.database import read_database

    n = len(read_database(db))
    startup = min(_startup_cpu_seconds() for _ in range(3))
    print(
        f"\nlibrary path, {label}: {n} scenarios; worker start-up {startup * 1e3:.0f} ms CPU each; "
        f"load average {_load()}"
    )
    for agents in _SELECTIONS:
        for count in workers:
            executor = (
                ProcessExecutor(workers=count, progress=False)
                if count > 1
                else SequentialExecutor(progress=False)
            )
            with tempfile.TemporaryDirectory() as tmp:
                wall, cpu = time.perf_counter(), _cpu_seconds()
                characterize_database(db, Path(tmp) / "features", agents=agents, executor=executor)
                wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
            # The pool spawns at most one worker per shard of 64 scenarios, none for a single shard.
            shards = -(-n // 64)
            spawned = min(count, shards) if count > 1 and shards > 1 else 0
            steady = (cpu - startup * spawned) / n
            print(
                f"  {agents:<17} {count} worker{'s' if count > 1 else ' '}: {n / wall:7.1f} scenarios/s wall "
                f"({wall:6.2f} s, load {os.getloadavg()[0]:.2f}); CPU {cpu / n * 1e3:6.2f} ms/scenario, "
                f"{steady * 1e3:6.2f} without start-up -> {2 / steady:6.1f} scenarios/s on 2 free cores"
            )
    breakdown(db)


def breakdown(db: Path) -> None:
    """Per-scenario CPU of reading, characterizing and writing, in this process (best of 2 passes)."""
    from longcomp_bench.features.pipeline import concat_tables
    from longcomp_bench.features.store import write_part
    from longcomp_bench.io.database import read_database

    for agents in _SELECTIONS:
        best = [float("inf")] * 3
        for _ in range(2):
            spent = [0.0, 0.0, 0.0]
            database = read_database(db)
            with tempfile.TemporaryDirectory() as tmp:
                for start in range(0, len(database), 64):
                    clock = time.process_time()
                    scenarios = list(database[start : start + 64])
                    spent[0] += time.process_time() - clock
                    clock = time.process_time()
                    tables = [characterize_scenario(s, agents=agents, validate=False) for s in scenarios]
                    spent[1] += time.process_time() - clock
                    clock = time.process_time()
                    write_part(
                        concat_tables(tables, ego_schema(), social_schema()), Path(tmp) / f"{start}.parquet"
                    )
                    spent[2] += time.process_time() - clock
            best = [min(b, x / len(database) * 1e3) for b, x in zip(best, spent)]
        print(
            f"  one process, {agents:<17}: read {best[0]:.2f} + characterize {best[1]:.2f} + write {best[2]:.2f} "
            f"= {sum(best):.2f} ms CPU per scenario"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--synthetic", type=int, default=200, help="synthetic scenarios (0 to skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--womd", type=Path, action="append", default=[], help="WOMD TFRecord file(s)")
    parser.add_argument("--db", type=Path, action="append", default=[], help="ScenarioNet database folder(s)")
    parser.add_argument("--repeat", type=int, default=3, help="passes per measurement (best is kept)")
    parser.add_argument(
        "--womd-copies",
        type=int,
        default=20,
        help="passes over a WOMD file per timing (a sample file may hold one scenario)",
    )
    parser.add_argument("--end-to-end", type=Path, default=None, help="also time a characterize_database job")
    parser.add_argument(
        "--library",
        type=Path,
        action="append",
        default=[],
        help="time characterize_database on this database (repeatable)",
    )
    parser.add_argument(
        "--library-synthetic",
        type=int,
        default=0,
        metavar="N",
        help="time characterize_database on a temporary database of N synthetic scenarios",
    )
    parser.add_argument(
        "--library-womd",
        type=Path,
        default=None,
        metavar="TFRECORD",
        help="time characterize_database on a temporary database converted from --womd-copies "
        "copies of this WOMD record (distinct scenario ids)",
    )
    parser.add_argument(
        "--workers", type=int, nargs="+", default=[1, 2], help="worker counts of the library path"
    )
    args = parser.parse_args()

    print(f"vector sizes: ego {ego_schema().dim}, social {social_schema().dim}")
    if args.synthetic > 0:
        from longcomp_bench.synth import generate

        scenarios = list(generate(args.synthetic, seed=args.seed))
        report(f"synthetic (seed {args.seed})", scenarios, args.repeat)
    for path in args.womd:
        from longcomp_bench.io.womd import read_womd_tfrecord

        scenarios = list(read_womd_tfrecord(path)) * args.womd_copies
        report(f"WOMD {path.name[:22]}", scenarios, args.repeat)
    for path in args.db:
        from longcomp_bench.io.database import read_database

        report(f"db {path.name[:25]}", list(read_database(path)), args.repeat)
    if args.end_to_end is not None:
        with tempfile.TemporaryDirectory() as tmp:
            for agents in ("tracks_to_predict", "all"):
                start = time.perf_counter()
                out = characterize_database(
                    args.end_to_end,
                    Path(tmp) / agents,
                    agents=agents,
                    executor=SequentialExecutor(progress=False),
                )
                seconds = time.perf_counter() - start
                from longcomp_bench.features import read_features

                count = len(read_features(out))
                print(
                    f"end-to-end {args.end_to_end.name[:17]:<17} {agents:<18} {count:>7} agents "
                    f"{seconds:8.2f} s {count / seconds:9.0f} focal agents/s (read + characterize + write)"
                )
    if args.library_synthetic > 0:
        from longcomp_bench.synth.database import write_synthetic_database

        with tempfile.TemporaryDirectory() as tmp:
            db = Path(tmp) / "synthetic"
            write_synthetic_database(
                db, args.library_synthetic, seed=args.seed, executor=SequentialExecutor(progress=False)
            )
            library(db, args.workers, f"synthetic (seed {args.seed})")
    if args.library_womd is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_convert import replicate

        from longcomp_bench.io.tfrecord import iter_records, write_records
        from longcomp_bench.io.womd import convert_womd

        with tempfile.TemporaryDirectory() as tmp:
            record = Path(tmp) / "training.tfrecord-00000-of-00001"
            write_records(record, replicate(next(iter(iter_records(args.library_womd))), args.womd_copies))
            db = convert_womd([record], Path(tmp) / "db", SequentialExecutor(progress=False), progress=False)
            library(db, args.workers, f"{args.womd_copies} copies of {args.library_womd.name}")
    for path in args.library:
        library(path, args.workers, path.name)


if __name__ == "__main__":
    main()
