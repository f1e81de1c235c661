"""How many agents change split when a few context labels change.

    python benchmarks/bench_split_stability.py [--dataset longcomp-synth --version 1] [--repeats 5]

Takes a shipped benchmark's agents (labels and Kalman difficulty from its manifests), rebuilds
both settings, then rebuilds them after reassigning 0.1% and 1% of the agents' ego or social
labels at random (to another label of the agent's type, axis chosen at random), and prints, per
setting and rate, the share of agents whose split changed (mean and max over ``--repeats`` draws),
the share that moved between seen and unseen, and whether the set of held-out contexts changed.
A perturbed agent itself may change split because its label changed; the count of the others is
printed separately, as that part is the sensitivity of the construction.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pyarrow as pa

from longcomp_bench.splits import load_split
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.build import build_setting
from longcomp_bench.splits.config import CLOSED_WORLD_RULES, SETTINGS, SPLITS, SplitConfig


def shipped_agents(dataset: str, version: str) -> tuple[SplitAgents, SplitConfig]:
    tables = [load_split("closed_world", name, dataset, version) for name in SPLITS]
    table = pa.concat_tables([t.manifest for t in tables])
    col = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    kalman = np.stack([col["kalman_2s"], col["kalman_4s"], col["kalman_6s"]], axis=1).astype(np.float64)
    agents = SplitAgents(
        scenario_id=col["scenario_id"].astype(str),
        track_id=col["track_id"].astype(np.int64),
        object_type=col["object_type"].astype(str),
        c_e=col["c_e"].astype(str),
        c_s=col["c_s"].astype(str),
        kalman=kalman,
        kalman_mean=col["kalman_mean"].astype(np.float64),
        difficulty_class=col["difficulty_class"].astype(str),
    )
    return agents, SplitConfig.from_dict(tables[0].card["config"])


def perturb(agents: SplitAgents, rate: float, rng: np.random.Generator) -> tuple[SplitAgents, np.ndarray]:
    n = len(agents)
    rows = rng.choice(n, size=max(1, int(round(rate * n))), replace=False)
    c_e, c_s = agents.c_e.copy(), agents.c_s.copy()
    for row in rows:  # a few hundred rows at most: a loop is clearer than a vectorised draw
        target = c_e if rng.random() < 0.5 else c_s
        same_type = np.unique(target[agents.object_type == agents.object_type[row]])
        others = same_type[same_type != target[row]]
        if others.size:
            target[row] = others[rng.integers(others.size)]
    changed = SplitAgents(
        agents.scenario_id,
        agents.track_id,
        agents.object_type,
        c_e,
        c_s,
        agents.kalman,
        agents.kalman_mean,
        agents.difficulty_class,
    )
    return changed, rows


def split_of(
    agents: SplitAgents, setting: str, config: SplitConfig
) -> tuple[dict[tuple[str, int], str], set]:
    built = build_setting(agents, setting, config)
    t = built.table
    keys = zip(t.column("scenario_id").to_pylist(), t.column("track_id").to_pylist())
    held = {(s.axis, s.context) for s in built.holdout.steps}
    return dict(zip(keys, t.column("split").to_pylist())), held


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="longcomp-synth")
    parser.add_argument("--version", default="1")
    parser.add_argument("--rates", type=float, nargs="+", default=[0.001, 0.01])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--closed-world-rule",
        choices=CLOSED_WORLD_RULES,
        nargs="+",
        default=None,
        help="rebuild with these rules (default: the card's own)",
    )
    args = parser.parse_args()
    agents, card_config = shipped_agents(args.dataset, args.version)
    for rule in args.closed_world_rule or [card_config.closed_world_rule]:
        report(agents, replace(card_config, closed_world_rule=rule), args)


def report(agents: SplitAgents, config: SplitConfig, args: argparse.Namespace) -> None:
    print(f"{args.dataset} v{args.version}: {len(agents)} agents; split config {config.to_dict()}")
    print(
        "setting       rate    changed split (mean / max)   of them not perturbed   seen<->unseen   "
        "holdout contexts changed"
    )
    for setting in SETTINGS:
        base, base_held = split_of(agents, setting, config)
        for rate in args.rates:
            changed_share, others_share, cross_share, held_changed = [], [], [], 0
            for repeat in range(args.repeats):
                rng = np.random.default_rng(1000 * repeat + int(rate * 1e6))
                noisy, rows = perturb(agents, rate, rng)
                now, now_held = split_of(noisy, setting, config)
                moved = [k for k, v in base.items() if now[k] != v]
                perturbed = set(zip(agents.scenario_id[rows].tolist(), agents.track_id[rows].tolist()))
                changed_share.append(len(moved) / len(base))
                others_share.append(sum(k not in perturbed for k in moved) / len(base))
                cross_share.append(
                    sum((base[k] == "test_unseen") != (now[k] == "test_unseen") for k in moved) / len(base)
                )
                held_changed += now_held != base_held
            print(
                f"{setting:13s} {rate:6.3%}  {np.mean(changed_share):8.3%} / {np.max(changed_share):7.3%}"
                f"          {np.mean(others_share):8.3%}            {np.mean(cross_share):8.3%}      "
                f"{held_changed}/{args.repeats}"
            )


if __name__ == "__main__":
    main()
