"""``longcomp materialize longcomp-synth/v1 --out DB``: the scenario database a frozen benchmark was built from."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.frozen import FROZEN_RECIPES, benchmark_name


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp materialize`` sub-command and its options to ``subparsers``."""
    names = [benchmark_name(r) for r in FROZEN_RECIPES.values()]
    parser = subparsers.add_parser(
        "materialize",
        help=VERBS["materialize"],
        description="Generates the benchmark's scenarios from its recipe (longcomp_bench/frozen.py), then checks the "
        "database fingerprint against the one its split cards record. Resumable. For longcomp-synth/v1: "
        "1,500 scenarios, about 1 to 2.5 minutes on two cores (docs/synthetic_data.md).",
    )
    parser.add_argument(
        "benchmark",
        choices=names,
        metavar="BENCHMARK",
        help=f"the frozen benchmark, one of: {', '.join(names)}",
    )
    parser.add_argument("--out", type=Path, required=True, help="database folder to write")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder holding the benchmark's cards"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp materialize`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.frozen import materialize, parse_benchmark

    done = materialize(
        parse_benchmark(args.benchmark), args.out, workers=args.workers, splits_dir=args.splits_dir
    )
    if done.exact:
        check = f"fingerprint {done.fingerprint[:16]}..., as its split cards record: byte-identical"
    else:
        assert done.content is not None
        check = (
            f"fingerprint {done.fingerprint[:16]}... differs from its split cards' because this CPU's vector "
            f"math rounds the generator's floats differently; content verified against the manifests: "
            f"{done.content.agents} agents of {done.content.scenarios} scenarios, Kalman difficulty within "
            f"{done.content.kalman_max_abs_diff_m:.1e} m, difficulty classes identical"
        )
        print(f"longcomp materialize: note: {check}", file=sys.stderr)
    print(
        f"materialized {args.benchmark}: {done.scenarios} scenarios in {done.path} in {done.seconds:.0f} s ({check})"
    )
    return 0
