"""``longcomp predict --run RUN --split S --out preds.npz``: a submission from a trained run."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.core.constants import SPLIT_NAMES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp predict`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("predict", help=VERBS["predict"])
    parser.add_argument("--run", type=Path, required=True, help="run folder written by 'longcomp train'")
    parser.add_argument("--split", choices=SPLIT_NAMES, required=True)
    parser.add_argument("--out", type=Path, required=True, help="submission file (.npz or .parquet)")
    parser.add_argument("--db", type=Path, default=None, help="scenario database (default: the run's)")
    parser.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder instead of the shipped ones"
    )
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="agent-centric caches (default RUN/cache)"
    )
    parser.add_argument("--device", default=None, help="auto, cpu, cuda, cuda:N (default: the run's)")
    add_executor_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp predict`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.baselines.runner import predict_run

    path = predict_run(
        args.run,
        args.split,
        args.out,
        args.db,
        splits_dir=args.splits_dir,
        cache_dir=args.cache_dir,
        device=args.device,
        executor=executor_from_args(args),
    )
    print(f"wrote the {args.split} submission of {args.run} to {path}")
    return 0
