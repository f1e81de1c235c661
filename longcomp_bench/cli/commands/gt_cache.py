"""``longcomp gt-cache``: extract the futures and labels of a split's agents into a ground-truth cache."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.core.constants import DEFAULT_DATASET
from longcomp_bench.evaluation.api import resolve_ground_truth
from longcomp_bench.evaluation.constants import SETTING_NAMES, SPLIT_NAMES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp gt-cache`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("gt-cache", help=VERBS["gt-cache"])
    p.add_argument("--setting", choices=SETTING_NAMES, required=True, help="setting of the split(s)")
    p.add_argument("--split", choices=SPLIT_NAMES, nargs="+", required=True, help="split(s) to include")
    p.add_argument("--db", type=Path, required=True, help="scenario database (ScenarioNet folder)")
    p.add_argument("--out", type=Path, required=True, help="cache file to write (.npz)")
    p.add_argument("--manifest", type=Path, default=None, help="manifest parquet instead of the frozen split")
    p.add_argument("--dataset", default=DEFAULT_DATASET, help="dataset of the frozen split")
    p.add_argument("--version", default=None, help="split version (default: latest)")
    p.add_argument("--splits-dir", type=Path, default=None, help="splits folder instead of the search path")
    p.add_argument(
        "--allow-shadowing",
        action="store_true",
        help="accept a split that claims a shipped frozen dataset/version with another manifest "
        "(warns; the result records it)",
    )
    add_executor_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Finished extraction shards wait beside the output, so an interrupted run resumes where it stopped.
    """Run ``longcomp gt-cache`` with the parsed ``args``; returns the exit status."""
    work = args.out.with_name(args.out.name + ".parts")
    truth = resolve_ground_truth(
        list(args.split),
        setting=args.setting,
        db=args.db,
        manifest=args.manifest,
        dataset=args.dataset,
        version=args.version,
        splits_dir=args.splits_dir,
        executor=executor_from_args(args),
        work_dir=work,
        progress=True,
        allow_shadowing=args.allow_shadowing,
    )
    truth.save(args.out)
    shutil.rmtree(work, ignore_errors=True)
    print(
        f"wrote ground truth of {len(truth)} agents ({args.setting}/{'+'.join(truth.splits())}, "
        f"manifest {truth.manifest_sha256[:12]}) to {args.out}"
    )
    return 0
