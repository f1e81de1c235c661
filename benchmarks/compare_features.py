"""Check that two versions of the code characterize the same scenarios into identical feature tables.

Features feed frozen artifacts, so a speed-up must not move a single bit. ``dump`` writes, with
the code it runs, the float64 ego and social vectors (before the float32 cast of the stored
tables), the stored float32 tables, the Kalman values and the difficulty classes of synthetic
scenarios and of the real samples given, for both focal-agent selections; ``compare`` reports
every array that differs between two dumps (exact equality, dtype included).

    git stash; python benchmarks/compare_features.py dump before --db PATH ... --womd FILE
    git stash pop; python benchmarks/compare_features.py dump after --db PATH ... --womd FILE
    python benchmarks/compare_features.py compare before after

(or run ``dump`` from two checkouts with ``PYTHONPATH`` pointing at each).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from longcomp_bench.features import characterize_scenario
from longcomp_bench.features.config import FeatureConfig
from longcomp_bench.features.ego import ego_vectors
from longcomp_bench.features.history import AgentHistory
from longcomp_bench.features.mapindex import MapIndex
from longcomp_bench.features.pipeline import select_focal_agents
from longcomp_bench.features.social import social_vectors


def dump(out: Path, synthetic: int, seed: int, dbs: list[Path], womd: list[Path]) -> None:
    from longcomp_bench.io.database import read_database
    from longcomp_bench.io.womd import read_womd_tfrecord
    from longcomp_bench.synth import generate

    sources = {f"synthetic{synthetic}_seed{seed}": list(generate(synthetic, seed=seed))} if synthetic else {}
    sources.update({f"db_{p.name}": list(read_database(p)) for p in dbs})
    sources.update({f"womd_{p.name}": list(read_womd_tfrecord(p)) for p in womd})
    config = FeatureConfig()
    out.mkdir(parents=True, exist_ok=True)
    for name, scenarios in sources.items():
        for agents in ("tracks_to_predict", "all"):
            arrays: dict[str, list[np.ndarray]] = {
                k: []
                for k in ("ego64", "social64", "ego", "social", "kalman", "difficulty_class", "track_id")
            }
            for scenario in scenarios:
                table = characterize_scenario(scenario, config, agents, validate=False)
                for key in ("ego", "social", "kalman", "difficulty_class", "track_id"):
                    arrays[key].append(np.asarray(getattr(table, key)))
                focal = select_focal_agents(scenario, agents)
                if focal.size:
                    history = AgentHistory.from_scenario(scenario, config)
                    map_index = MapIndex(scenario, config, history.start)
                    arrays["ego64"].append(ego_vectors(history, focal, map_index, config))
                    arrays["social64"].append(social_vectors(history, focal, config))
            merged = {k: np.concatenate(v) if v else np.zeros(0) for k, v in arrays.items()}
            np.savez(out / f"{name}_{agents}.npz", **merged)
            print(f"{name} {agents}: {len(merged['track_id'])} agents")


def compare(a: Path, b: Path) -> int:
    differences = 0
    for path in sorted(a.glob("*.npz")):
        other = b / path.name
        if not other.is_file():
            print(f"{path.name}: missing from {b}")
            differences += 1
            continue
        x, y = np.load(path), np.load(other)
        for key in x.files:
            same = (
                x[key].dtype == y[key].dtype
                and x[key].shape == y[key].shape
                and np.array_equal(x[key], y[key])
            )
            if not same:
                differences += 1
                detail = ""
                if x[key].shape == y[key].shape and x[key].dtype.kind == "f":
                    detail = f": {int((x[key] != y[key]).sum())} values differ, max {np.nanmax(np.abs(x[key] - y[key])):.3g}"
                print(f"{path.name} {key} differs{detail}")
    print("identical" if differences == 0 else f"{differences} arrays differ")
    return 1 if differences else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump", help="write the feature tables computed by this code")
    d.add_argument("out", type=Path)
    d.add_argument("--synthetic", type=int, default=256, help="synthetic scenarios (0 to skip)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--db", type=Path, action="append", default=[], help="ScenarioNet database (repeatable)")
    d.add_argument("--womd", type=Path, action="append", default=[], help="WOMD TFRecord (repeatable)")
    c = sub.add_parser("compare", help="compare two dumps exactly")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.out, args.synthetic, args.seed, args.db, args.womd)
    else:
        sys.exit(compare(args.a, args.b))


if __name__ == "__main__":
    main()
