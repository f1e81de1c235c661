"""``longcomp synth``: generate the built-in synthetic WOMD-like dataset as a ScenarioNet database."""

from __future__ import annotations

import argparse

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.synth.config import GENERATOR_VERSIONS, SynthConfig
from longcomp_bench.synth.database import DEFAULT_SHARD_SIZE, write_synthetic_database


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp synth`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("synth", help=VERBS["synth"])
    parser.add_argument("--scenarios", type=int, required=True, help="number of scenarios")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--out", required=True, help="output database folder")
    parser.add_argument(
        "--shard-size",
        type=int,
        default=DEFAULT_SHARD_SIZE,
        help=f"scenarios per shard (default {DEFAULT_SHARD_SIZE})",
    )
    parser.add_argument(
        "--float64", action="store_true", help="store float64 arrays (default float32, as WOMD)"
    )
    parser.add_argument(
        "--generator",
        choices=sorted(GENERATOR_VERSIONS),
        default="v1",
        help="generator version (default v1, frozen with longcomp-synth v1; v2 has a real difficulty tail)",
    )
    add_executor_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp synth`` with the parsed ``args``; returns the exit status."""
    out = write_synthetic_database(
        args.out,
        args.scenarios,
        seed=args.seed,
        config=SynthConfig.preset(args.generator),
        executor=executor_from_args(args),
        shard_size=args.shard_size,
        float_dtype="float64" if args.float64 else "float32",
    )
    print(
        f"wrote {args.scenarios} synthetic scenarios (generator {args.generator}, seed {args.seed}) to {out}"
    )
    return 0
