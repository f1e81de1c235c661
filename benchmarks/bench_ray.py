"""The Ray back end against the process pool: per-scenario cost of conversion and characterization.

Starts a local Ray instance with ``--workers`` CPUs (a one-node cluster) and, on the same data,
times each sharded stage with ``ProcessExecutor(workers)`` and ``RayExecutor(workers=...)``:

* convert: ``convert_womd`` of ``--files`` TFRecord files holding copies of one record (a real
  WOMD ``Scenario`` from ``--input``, or the synthetic record of ``bench_convert.py``) under
  distinct scenario ids;
* characterize: ``characterize_database`` of databases of synthetic scenarios
  (``tracks_to_predict``, shards of 64).

Each stage runs at two sizes, ``--copies`` records per file (``--scenarios`` scenarios) and
twice that. The per-scenario cost is the difference of the two wall times over the difference
of the counts, so every fixed cost cancels out (the pool's spawn and imports, Ray's scheduling
set-up, the database scan, the final merge); the fixed cost is printed as well. Back ends
alternate, ``--repeat`` times; the best time of each job is kept before the difference is taken.
The ratio Ray / process is printed (goal: within 20%) for wall time (what a user waits; noisy on
a shared machine) and for CPU time in the workers and this driver (steadier); the CPU of Ray's
own daemons (GCS, raylet, agents) is printed apart: it runs whatever the job. The peak resident memory of the pool's workers (``ru_maxrss`` of the largest
child) is the memory a worker of that stage needs.

Usage: ``python benchmarks/bench_ray.py [--input WOMD.tfrecord] [--files 4] [--copies 12]
[--scenarios 256] [--workers 2] [--repeat 2]``
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_convert import replicate, synthetic_payload  # noqa: E402

from longcomp_bench.features import characterize_database  # noqa: E402
from longcomp_bench.io.tfrecord import iter_records, write_records  # noqa: E402
from longcomp_bench.io.womd import convert_womd  # noqa: E402
from longcomp_bench.parallel import (  # noqa: E402
    Executor,
    ProcessExecutor,
    RayExecutor,
    SequentialExecutor,
    require_ray,
)
from longcomp_bench.synth.database import write_synthetic_database  # noqa: E402


def _warm(_: int) -> int:
    """Import what the stages run, in a Ray worker: Ray starts its workers on first use and keeps them."""
    import longcomp_bench.features.pipeline  # noqa: F401
    import longcomp_bench.io.womd  # noqa: F401

    return os.getpid()


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _children_peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0  # Linux reports KiB


def _reaped_children_cpu() -> float:
    """CPU seconds of this process's finished children (the pool's workers, once it shut down)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _ray_cpu() -> tuple[float, float]:
    """CPU seconds of the running descendants of this process, i.e. the Ray instance, read from
    /proc: (its workers, its daemons: GCS, raylet, agents, monitors)."""
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(entry)] = int(fields[1])
        cpu[int(entry)] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    ours = {os.getpid()}
    grew = True
    while grew:
        more = {pid for pid, ppid in parent.items() if ppid in ours and pid not in ours}
        ours |= more
        grew = bool(more)
    workers = daemons = 0.0
    for pid in ours - {os.getpid()}:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                command = fh.read()
        except OSError:
            continue
        if command.startswith(b"ray::") or b"default_worker.py" in command:
            workers += cpu[pid]
        else:
            daemons += cpu[pid]
    return workers, daemons


def compare(
    stage: str,
    job: Callable[[Executor, Path, int], int],
    sizes: tuple[int, int],
    workers: int,
    repeat: int,
    tmp: Path,
) -> None:
    """Per-scenario cost (difference of two job sizes) of ``job`` on each back end, and their ratio."""
    executors = {
        "process": ProcessExecutor(workers=workers, progress=False),
        "ray": RayExecutor(workers=workers, progress=False),
    }
    # Best (least disturbed) wall and CPU time of each job size and back end, then the difference.
    # CPU: the pool's workers (reaped when the job's pool shuts down) or the Ray instance's
    # processes (daemons and workers), so it holds every process the back end runs.
    walls: dict[tuple[str, int], float] = {}
    cpus: dict[tuple[str, int, str], float] = {}  # (back end, size, "workers" or "daemons")
    counts: dict[int, int] = {}

    def probe(name: str) -> tuple[float, float]:
        if name == "process":
            usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the pool's workers, once reaped
            return usage.ru_utime + usage.ru_stime + time.process_time(), 0.0
        workers, daemons = _ray_cpu()
        return workers + time.process_time(), daemons

    for attempt in range(repeat):
        for name, executor in executors.items():
            for size in sizes:
                before, wall = probe(name), time.perf_counter()
                counts[size] = job(executor, tmp / f"{stage}-{name}-{attempt}-{size}", size)
                wall, after = time.perf_counter() - wall, probe(name)
                walls[name, size] = min(walls.get((name, size), float("inf")), wall)
                for part, spent in zip(("workers", "daemons"), (after[0] - before[0], after[1] - before[1])):
                    cpus[name, size, part] = min(cpus.get((name, size, part), float("inf")), spent)
    small, large = sizes
    span = counts[large] - counts[small]
    best: dict[str, tuple[float, float, float, float]] = {}
    for name in executors:
        per_scenario = (walls[name, large] - walls[name, small]) / span
        work = (cpus[name, large, "workers"] - cpus[name, small, "workers"]) / span
        daemons = (cpus[name, large, "daemons"] - cpus[name, small, "daemons"]) / span
        best[name] = (per_scenario, walls[name, small] - counts[small] * per_scenario, work, daemons)
    for name, (per_scenario, fixed, work, daemons) in best.items():
        extra = f" + {daemons * 1e3:5.2f} in Ray's daemons" if name == "ray" else ""
        print(
            f"  {stage:<12} {name:<8} {per_scenario * 1e3:7.2f} ms/scenario wall ({1 / per_scenario:6.1f} scenarios/s "
            f"on {workers} workers); CPU {work * 1e3:6.2f} ms/scenario in workers and driver{extra}; "
            f"fixed cost per job {fixed:5.2f} s"
        )
    cpu_ratio = best["ray"][2] / best["process"][2]
    print(
        f"  {stage:<12} ray / process CPU per scenario (workers and driver): {cpu_ratio:.2f} "
        f"({'within' if abs(cpu_ratio - 1.0) <= 0.2 else 'NOT within'} 20%)"
    )
    ratio = best["ray"][0] / best["process"][0]
    verdict = "within 20%" if abs(ratio - 1.0) <= 0.2 else "NOT within 20%"
    print(
        f"  {stage:<12} ray / process wall per scenario: {ratio:.2f} ({verdict}); "
        f"process workers' peak RSS so far {_children_peak_mb():,.0f} MB; load average {_load()}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--input", type=Path, default=None, help="a WOMD Scenario TFRecord; its first record is used"
    )
    parser.add_argument("--files", type=int, default=4, help="TFRecord files to convert (one shard each)")
    parser.add_argument("--copies", type=int, default=12, help="records per file of the smaller conversion")
    parser.add_argument(
        "--scenarios", type=int, default=256, help="scenarios of the smaller characterization"
    )
    parser.add_argument(
        "--workers", type=int, default=2, help="processes of the pool and CPUs of the Ray instance"
    )
    parser.add_argument("--repeat", type=int, default=2, help="runs per back end; the best is kept")
    args = parser.parse_args()

    ray = require_ray()
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    warm = time.perf_counter()
    pids = set(RayExecutor(workers=args.workers, progress=False).map(_warm, list(range(8 * args.workers))))
    print(
        f"local Ray instance with {args.workers} CPUs (ray {ray.__version__}), {len(pids)} workers up in "
        f"{time.perf_counter() - warm:.1f} s; load average {_load()}"
    )
    payload = next(iter(iter_records(args.input))) if args.input else synthetic_payload()
    with tempfile.TemporaryDirectory(prefix="bench_ray_") as name:
        tmp = Path(name)
        raw: dict[int, list[Path]] = {}
        for copies in (args.copies, 2 * args.copies):
            folder = tmp / f"raw{copies}"
            folder.mkdir()
            raw[copies] = []
            for f in range(args.files):
                path = folder / f"training.tfrecord-{f:05d}-of-{args.files:05d}"
                # Scenario ids must be distinct across files too: the first two characters name the file.
                write_records(path, _renamed(replicate(payload, copies), f))
                raw[copies].append(path)
        source = str(args.input) if args.input else "synthetic record"
        print(
            f"convert: {args.files} files x {args.copies} and {2 * args.copies} records of "
            f"{len(payload) / 1e6:.2f} MB ({source})"
        )

        def convert(executor: Executor, out: Path, copies: int) -> int:
            convert_womd(raw[copies], out, executor, progress=False)
            return args.files * copies

        compare("convert", convert, (args.copies, 2 * args.copies), args.workers, args.repeat, tmp)

        for count in (args.scenarios, 2 * args.scenarios):
            write_synthetic_database(
                tmp / f"synthetic{count}", count, seed=0, executor=SequentialExecutor(progress=False)
            )
        print(
            f"characterize: {args.scenarios} and {2 * args.scenarios} synthetic scenarios, tracks_to_predict"
        )

        def characterize(executor: Executor, out: Path, count: int) -> int:
            characterize_database(tmp / f"synthetic{count}", out, executor=executor)
            return count

        compare(
            "characterize", characterize, (args.scenarios, 2 * args.scenarios), args.workers, args.repeat, tmp
        )
    ray.shutdown()


def _renamed(records: list[bytes], file_index: int) -> list[bytes]:
    """The records with scenario ids unique across files (the first two characters name the file)."""
    from longcomp_bench.io.womd_proto import SCENARIO_CLASS

    out = []
    for record in records:
        msg = SCENARIO_CLASS.FromString(record)
        msg.scenario_id = f"{file_index:02d}{msg.scenario_id[2:]}"
        out.append(msg.SerializeToString())
    return out


if __name__ == "__main__":
    main()
