"""Time the split construction on synthetic agents: holdout, uniform split, invariants, manifest.

    python benchmarks/bench_splits.py --agents 100000 500000

Prints, per size and setting, the seconds of each stage and the manifest size. The inputs are
random context labels (3 object types x 11 ego x 11 social clusters, Zipf-like popularity) with a
context-dependent Kalman difficulty, the shape of real labels.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.assign import assign_splits
from longcomp_bench.splits.config import SETTINGS, SplitConfig
from longcomp_bench.splits.holdout import greedy_holdout
from longcomp_bench.splits.invariants import check_invariants
from longcomp_bench.splits.manifest import content_sha256, manifest_bytes, manifest_table
from longcomp_bench.splits.report import split_statistics

TYPES = np.array(["VEHICLE", "PEDESTRIAN", "CYCLIST"])


def synthetic_agents(n: int, seed: int = 0) -> SplitAgents:
    rng = np.random.default_rng(seed)
    per_scenario = 8
    sid = np.char.add("scn", (np.arange(n) // per_scenario).astype(str))
    tid = (np.arange(n) % per_scenario).astype(np.int64) * 13 + 1
    otype = TYPES[rng.choice(3, size=n, p=(0.7, 0.2, 0.1))]
    pop = 1.0 / np.arange(1, 12)
    k_e = rng.choice(11, size=n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (3 * k_e) % 11, rng.choice(11, size=n, p=pop / pop.sum()))
    c_e = np.char.add(np.char.add(otype, "/"), k_e.astype(str))
    c_s = np.char.add(np.char.add(otype, "/"), k_s.astype(str))
    scale = rng.uniform(1, 20, 11)
    k2 = (scale[k_e] + scale[k_s]) * rng.lognormal(0, 0.5, n) * 0.3
    kalman = np.stack([k2, 2.2 * k2, 3.5 * k2], 1)
    return SplitAgents.from_arrays(sid, tid, otype, c_e, c_s, kalman)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[100_000])
    args = parser.parse_args()
    config = SplitConfig()
    print(
        f"{'agents':>9} {'setting':<13}{'holdout':>9}{'assign':>8}{'invar':>8}{'table':>8}{'parquet':>9}"
        f"{'hash':>7}{'stats':>7}{'total s':>9}{'MB':>7}"
    )
    for n in args.agents:
        agents = synthetic_agents(n)
        for setting in SETTINGS:
            times = []
            t0 = time.perf_counter()
            h = greedy_holdout(
                agents.c_e, agents.c_s, agents.kalman_mean, setting, config.test_unseen_fraction
            )
            times.append(time.perf_counter())
            a = assign_splits(agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, h.unseen, config)
            times.append(time.perf_counter())
            check_invariants(setting, agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, a.names)
            times.append(time.perf_counter())
            table = manifest_table(agents, a.names)
            times.append(time.perf_counter())
            data = manifest_bytes(table)
            times.append(time.perf_counter())
            content_sha256(table)
            times.append(time.perf_counter())
            split_statistics(table)
            times.append(time.perf_counter())
            steps = np.diff([t0, *times])
            print(
                f"{n:>9} {setting:<13}"
                + "".join(f"{s:>{w}.2f}" for s, w in zip(steps, (9, 8, 8, 8, 9, 7, 7)))
                + f"{times[-1] - t0:>9.2f}{len(data) / 1e6:>7.2f}"
            )


if __name__ == "__main__":
    main()
