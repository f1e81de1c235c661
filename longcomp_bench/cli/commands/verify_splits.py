"""``longcomp verify-splits``: re-check hashes, cards and invariants of every manifest in a folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp verify-splits`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("verify-splits", help=VERBS["verify-splits"])
    p.add_argument("dir", type=Path, help="splits folder (registry.json at its root)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp verify-splits`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.splits.verify import verify_splits

    results = verify_splits(args.dir)
    for r in results:
        print(
            f"ok {r.dataset} {r.setting} v{r.version}: {r.agents} agents, {len(r.invariants)} invariants hold"
        )
    print(f"verified {len(results)} manifests in {args.dir}")
    return 0
