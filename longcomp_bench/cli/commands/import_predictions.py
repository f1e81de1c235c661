"""``longcomp import-predictions --from mtr|unitraj FILE ... --out SUB``: a submission from another codebase's dump."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.core.constants import DEFAULT_DATASET
from longcomp_bench.evaluation.constants import SETTING_NAMES, SPLIT_NAMES
from longcomp_bench.evaluation.importers import FRAMES, IMPORT_FORMATS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp import-predictions`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser(
        "import-predictions",
        help=VERBS["import-predictions"],
        description="Converts the pickled prediction dicts of MTR's or UniTraj's evaluation code (global frame, "
        "80 steps) into a submission for one split, checks it against the split's agents, and writes "
        "it (docs/submission_format.md).",
    )
    p.add_argument(
        "files", nargs="+", type=Path, metavar="FILE", help="prediction dump(s), e.g. MTR's result.pkl"
    )
    p.add_argument(
        "--from",
        dest="fmt",
        choices=tuple(IMPORT_FORMATS),
        required=True,
        help="; ".join(f"{name}: {text}" for name, text in IMPORT_FORMATS.items()),
    )
    p.add_argument(
        "--setting", choices=SETTING_NAMES, required=True, help="setting the model was evaluated on"
    )
    p.add_argument("--split", choices=SPLIT_NAMES, required=True, help="split the dump predicts")
    p.add_argument("--out", type=Path, required=True, help="submission file to write (.npz or .parquet)")
    p.add_argument("--method", default=None, help="method name in the meta (default: the --from format)")
    p.add_argument(
        "--frame",
        choices=FRAMES,
        default="global",
        help="frame of the dumped trajectories (default global, what both codebases write)",
    )
    p.add_argument(
        "--no-frame-check",
        action="store_true",
        help="do not refuse forecasts that do not start near the agents' current positions",
    )
    p.add_argument(
        "--allow-missing", action="store_true", help="accept a dump lacking some of the split's agents"
    )
    p.add_argument("--manifest", type=Path, default=None, help="manifest parquet instead of the frozen split")
    p.add_argument("--dataset", default=DEFAULT_DATASET, help="dataset of the frozen split")
    p.add_argument("--version", default=None, help="split version (default: latest)")
    p.add_argument("--splits-dir", type=Path, default=None, help="splits folder instead of the search path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp import-predictions`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.core.hashing import sha256_file
    from longcomp_bench.evaluation.api import validate_submission
    from longcomp_bench.evaluation.importers import import_predictions

    if args.manifest is not None:
        dataset, sha = args.dataset, sha256_file(args.manifest)
    else:
        from longcomp_bench.splits import load_split

        split = load_split(args.setting, args.split, args.dataset, args.version, splits_dir=args.splits_dir)
        dataset, sha = split.dataset, split.sha256
    submission = import_predictions(
        args.files,
        args.fmt,
        dataset=dataset,
        setting=args.setting,
        split=args.split,
        method=args.method or args.fmt,
        manifest_sha256=sha,
        frame=args.frame,
        check_frame=not args.no_frame_check,
    )
    # Checked against the split's agents before anything is written.
    validate_submission(
        submission,
        setting=None if args.manifest else args.setting,
        split=args.split,
        manifest=args.manifest,
        manifest_sha256=sha if args.manifest else None,
        dataset=dataset,
        version=args.version,
        splits_dir=args.splits_dir,
        allow_missing=args.allow_missing,
    )
    path = submission.write(args.out, overwrite=True)
    print(
        f"wrote the {args.setting}/{args.split} submission of {len(submission)} agents imported from "
        f"{len(args.files)} {args.fmt} dump(s) to {path}"
    )
    return 0
