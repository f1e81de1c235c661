"""How stable the context labels are, and how exactly a shipped model reproduces a benchmark.

    python benchmarks/bench_context_stability.py --features FEATURES [--fits 5] [--bootstraps 2] \
        [--variant paper --variant anchor] [--types VEHICLE] [--workers 2]
    python benchmarks/bench_context_stability.py --features FEATURES --benchmark longcomp-synth/v2

Stability: for each variant of the fitting procedure, fits every (axis, type) space ``--fits``
times with independent seeds and ``--bootstraps`` more times on bootstrap resamples, and prints
per space the held-out silhouette of the kept fit, the adjusted Rand index (ARI) between the
seeded fits (mean and min over the pairs) and the ARI of the bootstrap fits against the kept one.

Regeneration: with ``--benchmark``, labels the features with the benchmark's shipped context
model and prints, per setting, the share of agents whose ``c_e``/``c_s`` equal the manifest's,
and the agents within rounding of a cluster border. The features must be those of the
benchmark's database (``longcomp materialize`` + ``longcomp characterize``).

Variants: ``paper`` (k-means restarts on the pretrained latent, the paper's procedure),
``anchor`` (``ContextConfig.dec_init = "anchor"``).
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from longcomp_bench.contexts import ContextConfig, ContextFallbackWarning, fit_contexts
from longcomp_bench.features.store import read_features
from longcomp_bench.parallel import get_executor

VARIANTS = {"paper": {"dec_init": "kmeans"}, "anchor": {"dec_init": "anchor"}}


def stability(args: argparse.Namespace) -> None:
    features = read_features(args.features)
    subset = np.isin(features.object_type, args.types) if args.types else None
    executor = get_executor(
        "process" if args.workers > 1 else "sequential", workers=args.workers, progress=False
    )
    print(
        f"{len(features)} agents; {args.fits} seeded fits + {args.bootstraps} bootstrap fits per space; "
        f"max_fit_agents={args.max_fit_agents or 'all'}"
    )
    print(
        f"{'variant':8s} {'space':20s} {'silhouette':>10s} {'ARI fits mean':>14s} {'min':>6s} "
        f"{'ARI bootstrap':>14s} {'CPU min':>8s}"
    )
    for name in args.variant:
        config = replace(
            ContextConfig(seed=args.seed),
            n_fits=args.fits,
            stability_bootstraps=args.bootstraps,
            max_fit_agents=args.max_fit_agents,
            **VARIANTS[name],
        )
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ContextFallbackWarning)
            model = fit_contexts(features, subset=subset, config=config, executor=executor)
        wall = (time.perf_counter() - start) / 60
        for key, value in model.stability().items():

            def fmt(v: float | None) -> str:
                return "n/a" if v is None else f"{v:.3f}"

            print(
                f"{name:8s} {key:20s} {fmt(value['silhouette']):>10s} {fmt(value['ari_between_fits']):>14s} "
                f"{fmt(value['ari_between_fits_min']):>6s} {fmt(value['ari_bootstrap']):>14s} "
                f"{'det.' if value['deterministic'] else ''}"
            )
        print(f"{name:8s} fitted in {wall:.1f} min wall on {args.workers} worker(s)")


def regeneration(args: argparse.Namespace) -> None:
    import pyarrow as pa

    from longcomp_bench.contexts.pipeline import contexts_of
    from longcomp_bench.splits import load_split
    from longcomp_bench.splits.config import SETTINGS, SPLITS
    from longcomp_bench.splits.context_model import load_context_model, parse_model_reference

    dataset, version = parse_model_reference(args.benchmark) or (args.benchmark, None)
    version = version[1:] if version and version[0] in "vV" else version
    model = load_context_model(dataset, version)
    features = read_features(args.features)
    assignments = model.assign(features)
    table = contexts_of(model, features)
    mine = {
        (s, int(t)): (e, c) for s, t, e, c in zip(table.scenario_id, table.track_id, table.c_e, table.c_s)
    }
    print(
        f"{dataset} v{version}: {len(features)} agents relabelled with the shipped model; "
        f"agents within rounding of a border: {assignments.near_border()}"
    )
    for setting in SETTINGS:
        manifest = pa.concat_tables(
            [load_split(setting, split, dataset, version).manifest for split in SPLITS]
        )
        keys = list(zip(manifest.column("scenario_id").to_pylist(), manifest.column("track_id").to_pylist()))
        missing = sum(k not in mine for k in keys)
        got = [mine.get(k, ("", "")) for k in keys]
        c_e = np.mean([g[0] == want for g, want in zip(got, manifest.column("c_e").to_pylist())])
        c_s = np.mean([g[1] == want for g, want in zip(got, manifest.column("c_s").to_pylist())])
        print(
            f"  {setting}: {len(keys)} manifest agents ({missing} not in the features); "
            f"c_e agreement {c_e:.4%}, c_s agreement {c_s:.4%}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--features", required=True, help="feature store folder (longcomp characterize)")
    parser.add_argument("--fits", type=int, default=5)
    parser.add_argument("--bootstraps", type=int, default=2)
    parser.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None)
    parser.add_argument("--types", nargs="+", default=None, help="object types to fit (default: all)")
    parser.add_argument("--max-fit-agents", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--benchmark", default=None, help="also check regeneration with this benchmark's model"
    )
    args = parser.parse_args()
    args.variant = args.variant or ["paper"]
    if args.benchmark:
        regeneration(args)
    if args.fits or args.bootstraps:
        stability(args)


if __name__ == "__main__":
    main()
