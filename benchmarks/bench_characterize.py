"""Characterization speed: focal agents per second on one core.

Times ``characterize_scenario`` (ego + social vectors + Kalman difficulty, scenarios already in
memory) on synthetic scenarios and, when given, on a real WOMD TFRecord and ScenarioNet databases,
for both focal-agent selections. Reading files is not included; ``--end-to-end DB`` also times a
whole ``characterize_database`` job (reading, characterizing, writing parquet) on one worker.

    python benchmarks/bench_characterize.py --synthetic 200 --womd PATH/TO/file.tfrecord --db PATH/TO/db
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from longcomp_bench.features import characterize_database, characterize_scenario, ego_schema, social_schema
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.parallel import SequentialExecutor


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
        print(f"{name:<26} {agents:<17} {len(scenarios):>4} scenarios {count:>6} agents "
              f"{cpu * 1e3 / max(len(scenarios), 1):7.2f} ms/scenario "
              f"{count / cpu if cpu > 0 else float('nan'):7.0f} focal agents/s per core (CPU time), "
              f"{count / wall if wall > 0 else float('nan'):7.0f} wall")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--synthetic", type=int, default=200, help="synthetic scenarios (0 to skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--womd", type=Path, action="append", default=[], help="WOMD TFRecord file(s)")
    parser.add_argument("--db", type=Path, action="append", default=[], help="ScenarioNet database folder(s)")
    parser.add_argument("--repeat", type=int, default=3, help="passes per measurement (best is kept)")
    parser.add_argument("--womd-copies", type=int, default=20,
                        help="passes over a WOMD file per timing (a sample file may hold one scenario)")
    parser.add_argument("--end-to-end", type=Path, default=None, help="also time a characterize_database job")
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
                out = characterize_database(args.end_to_end, Path(tmp) / agents, agents=agents,
                                            executor=SequentialExecutor(progress=False))
                seconds = time.perf_counter() - start
                from longcomp_bench.features import read_features

                count = len(read_features(out))
                print(f"end-to-end {args.end_to_end.name[:17]:<17} {agents:<18} {count:>7} agents "
                      f"{seconds:8.2f} s {count / seconds:9.0f} focal agents/s (read + characterize + write)")


if __name__ == "__main__":
    main()
