"""Argument helpers shared by the verbs."""

from __future__ import annotations

import argparse

from longcomp_bench.parallel import EXECUTOR_NAMES, Executor, get_executor


def add_executor_args(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor`` and ``--address``, as every sharded job takes them."""
    parser.add_argument("--workers", type=int, default=1, help="parallel workers (default 1)")
    parser.add_argument(
        "--executor",
        choices=EXECUTOR_NAMES,
        default=None,
        help="back end: sequential, process (default when --workers > 1) or ray",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (e.g. 'auto' after 'ray start --head'); only with --executor ray",
    )


def executor_from_args(args: argparse.Namespace) -> Executor:
    """The executor chosen by ``--executor`` and ``--workers`` (process pool when more than one worker)."""
    name = args.executor or ("process" if args.workers > 1 else "sequential")
    return get_executor(name, workers=args.workers, address=args.address)
