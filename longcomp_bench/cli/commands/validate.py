"""``longcomp validate``: check a submission (format, meta, agents of the split) without scoring it."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.evaluation.constants import SETTING_NAMES, SPLIT_NAMES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp validate`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("validate", help=VERBS["validate"])
    p.add_argument(
        "predictions", nargs="+", type=Path, help="submission file(s) or folder(s) (.npz / .parquet)"
    )
    p.add_argument(
        "--setting",
        choices=SETTING_NAMES,
        default=None,
        help="setting: compare the agents with the frozen split's",
    )
    p.add_argument(
        "--split",
        choices=SPLIT_NAMES,
        default=None,
        help="split the submission must be for; its agents are compared with the frozen split's "
        "(of --setting, else of the setting the submission's meta names)",
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--gt", type=Path, nargs="+", help="ground-truth cache(s) to take the split's agents from"
    )
    source.add_argument("--manifest", type=Path, help="manifest parquet to take the split's agents from")
    p.add_argument("--allow-missing", action="store_true", help="accept a submission lacking some agents")
    p.add_argument("--dataset", default=None, help="dataset the submission must be for")
    p.add_argument("--version", default=None, help="split version (default: latest)")
    p.add_argument("--splits-dir", type=Path, default=None, help="splits folder instead of the search path")
    p.add_argument(
        "--allow-shadowing",
        action="store_true",
        help="accept a split that claims a shipped frozen dataset/version with another manifest "
        "(warns; the result records it)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp validate`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.evaluation.api import validate_submission

    reports = validate_submission(
        list(args.predictions),
        setting=args.setting,
        split=args.split,
        gt=list(args.gt) if args.gt else None,
        manifest=args.manifest,
        dataset=args.dataset,
        version=args.version,
        splits_dir=args.splits_dir,
        allow_missing=args.allow_missing,
        progress=True,
        allow_shadowing=args.allow_shadowing,
    )
    for report in reports[:-1]:
        print(report.summary())
    print(reports[-1].summary())
    return 0
