"""``longcomp demo --out DIR [--quick | --full] [--db PATH]``: the whole benchmark end to end."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from longcomp_bench.cli.commands import VERBS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp demo`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser(
        "demo",
        help=VERBS["demo"],
        description="Without --quick or --full: the frozen benchmark's 1,500 scenarios, the splits checked against the "
        "shipped manifests, and short-trained MTR variants (about 15 minutes on two cores).",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (a rerun resumes it)")
    scale = parser.add_mutually_exclusive_group()
    scale.add_argument(
        "--quick",
        action="store_const",
        const="quick",
        dest="scale",
        help="200 scenarios and a few training steps (a few minutes)",
    )
    scale.add_argument(
        "--full",
        action="store_const",
        const="full",
        dest="scale",
        help="the frozen benchmark's size, all six baselines at the reference budget",
    )
    parser.add_argument(
        "--db", type=Path, default=None, help="run on your own ScenarioNet database instead of synthetic data"
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of every stage (default 0, the benchmark's)"
    )
    parser.add_argument(
        "--agents",
        choices=("auto", "tracks_to_predict", "all"),
        default="auto",
        help="focal agents to characterize (default auto: tracks_to_predict unless a --db "
        "has fewer than 2 per scenario)",
    )
    parser.add_argument(
        "--methods",
        default=None,
        help="comma-separated baselines instead of the scale's (e.g. kalman,mtr,mtr_aux)",
    )
    parser.add_argument(
        "--projection",
        choices=("auto", "umap", "pca"),
        default=None,
        help="2-D projection of the context latents in the figures (default: PCA for --quick "
        "and the default scale, UMAP when installed for --full; UMAP's first use on a "
        "fresh environment compiles for a few minutes)",
    )
    parser.set_defaults(func=run, scale="default")


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp demo`` with the parsed ``args``; returns the exit status."""
    from dataclasses import replace

    from longcomp_bench.demo import plan_for, run_demo

    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None
    command = shlex.join(["longcomp", *sys.argv[1:]]) if sys.argv[1:2] == ["demo"] else None
    plan = (
        None
        if args.projection is None
        else replace(plan_for(args.scale, methods), projection=args.projection)
    )
    result = run_demo(
        args.out,
        args.scale,
        db=args.db,
        workers=args.workers,
        seed=args.seed,
        agents=args.agents,
        methods=methods,
        plan=plan,
        command=command,
    )
    print(result.summary())
    report = result.outputs.get("report")
    verdict = "finished" if result.ok else "finished with failures (see above)"
    print(
        f"demo ({result.plan.scale}, {result.dataset}) {verdict} in {result.seconds / 60:.1f} min: "
        f"table in {result.outputs.get('table', 'n/a')}, report in {report or 'n/a'}, all outputs in {args.out}"
    )
    return 0 if result.ok else 1
