"""Context model fit and labelling speed on planted data at the real feature widths.

    python benchmarks/bench_contexts.py [--agents 10000] [--size small|full] [--threads 1]

Prints the fit time per (axis, type) space, agents per second for fitting and for labelling,
parameter counts and held-out silhouettes.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np
from sklearn.metrics import adjusted_rand_score

from longcomp_bench.contexts import ContextConfig, ContextFallbackWarning, fit_contexts, make_planted_features
from longcomp_bench.features import FeatureConfig, ego_schema, social_schema


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--agents", type=int, default=10_000, help="vehicles (pedestrians: 1/4, cyclists: 1/10)"
    )
    parser.add_argument("--size", choices=("auto", "small", "full"), default="auto")
    parser.add_argument("--threads", type=int, default=1, help="torch threads while fitting")
    parser.add_argument("--pretrain-epochs", type=int, default=ContextConfig.pretrain_epochs)
    parser.add_argument("--dec-epochs", type=int, default=ContextConfig.dec_epochs)
    args = parser.parse_args()

    # The planted vectors have as many columns as the real schemas (6 of them one-hot / valid).
    ego_dim = ego_schema(FeatureConfig()).dim - 6
    social_dim = social_schema(FeatureConfig()).dim - 6
    counts = {"VEHICLE": args.agents, "PEDESTRIAN": args.agents // 4, "CYCLIST": args.agents // 10}
    planted = make_planted_features(counts, n_groups=11, seed=0, ego_dim=ego_dim, social_dim=social_dim)
    table = planted.table
    config = replace(
        ContextConfig(),
        size=args.size,
        num_threads=args.threads,
        pretrain_epochs=args.pretrain_epochs,
        dec_epochs=args.dec_epochs,
    )
    print(
        f"agents {len(table)} ({counts}), ego dim {table.ego.shape[1]}, social dim {table.social.shape[1]}, "
        f"size {args.size}, threads {args.threads}"
    )

    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContextFallbackWarning)
        model = fit_contexts(table, config=config, progress=True)
    fit_s = time.perf_counter() - start
    start = time.perf_counter()
    out = model.assign(table)
    label_s = time.perf_counter() - start

    print(f"{'space':<20} {'method':<13} {'hidden':<12} {'params':>8} {'epochs':>7} {'silh':>6} {'ARI':>6}")
    for key, space in model.spaces.items():
        report = space.report or {}
        axis, object_type = key.split("/")
        rows = table.object_type == object_type
        labels = out.c_e if axis == "ego" else out.c_s
        truth = planted.ego_group if axis == "ego" else planted.social_group
        training = report.get("training", {})
        epochs = f"{training.get('pretrain_epochs', 0)}+{training.get('dec_epochs', 0)}"
        print(
            f"{key:<20} {space.method:<13} {str(tuple(report.get('hidden', ()))):<12} {report['parameters']:>8} "
            f"{epochs:>7} {report['silhouette']:>6.3f} {adjusted_rand_score(truth[rows], labels[rows]):>6.3f}"
        )
    print(f"fit   {fit_s:8.1f} s  {len(table) / fit_s:10.0f} agents/s")
    print(f"label {label_s:8.2f} s  {len(table) / label_s:10.0f} agents/s")
    assert np.isfinite(out.z_e).all()


if __name__ == "__main__":
    main()
