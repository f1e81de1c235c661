"""``longcomp split-stats``: sizes, contexts, pairs and Kalman difficulty of every split in a folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.errors import ManifestError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp split-stats`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("split-stats", help=VERBS["split-stats"])
    p.add_argument("dir", type=Path, help="splits folder (registry.json at its root)")
    p.add_argument("--dataset", default=None, help="only this dataset")
    p.add_argument("--version", default=None, help="only this version")
    p.add_argument(
        "--out", type=Path, default=None, help="also write <name>.stats.json and composition figures here"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp split-stats`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.splits.api import load_setting
    from longcomp_bench.splits.registry import read_registry
    from longcomp_bench.splits.report import (
        format_comparison,
        format_statistics,
        settings_comparison,
        split_statistics,
        write_report,
    )

    entries = [
        e
        for e in read_registry(args.dir)
        if (args.dataset is None or e.dataset == args.dataset)
        and (args.version is None or e.version == str(args.version).lstrip("vV"))
    ]
    if not entries:
        raise ManifestError(
            f"no manifest in {args.dir} matches dataset={args.dataset} version={args.version}"
        )
    by_version: dict[tuple[str, str], dict[str, object]] = {}
    for e in entries:
        table, _, _ = load_setting(e.setting, e.dataset, e.version, splits_dir=args.dir, allow_shadowing=True)
        name = f"{e.dataset}_v{e.version}_{e.setting}"
        print(format_statistics(split_statistics(table), title=f"== {e.dataset} v{e.version} {e.setting}"))
        by_version.setdefault((e.dataset, e.version), {})[e.setting] = table
        if args.out is not None:
            write_report(table, args.out, name)
    for (dataset, version), tables in by_version.items():
        if len(tables) > 1:
            print(
                format_comparison(
                    settings_comparison(tables), title=f"== {dataset} v{version}: settings compared"
                )
            )
    where = f"; reports in {args.out}" if args.out is not None else ""
    print(f"statistics of {len(entries)} manifests in {args.dir}{where}")
    return 0
