"""``longcomp evaluate``: score a submission, print the table, write results.json."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.constants import SETTING_NAMES, SPLIT_NAMES
from longcomp_bench.evaluation.evaluator import EvalConfig

_DEFAULTS = EvalConfig()


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help="score predictions: stratified metrics, Seen vs Unseen, bootstrap CIs"
    )
    p.add_argument(
        "predictions",
        nargs="+",
        type=Path,
        help="submission file(s) or folder(s) (.npz / .parquet); one per split for Seen vs Unseen",
    )
    p.add_argument("--setting", choices=SETTING_NAMES, default=None, help="setting evaluated")
    p.add_argument(
        "--split",
        choices=SPLIT_NAMES,
        default=None,
        help="split evaluated (default: test_seen and test_unseen side by side)",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--db", type=Path, help="scenario database to take the ground truth from")
    source.add_argument(
        "--gt", type=Path, nargs="+", help="ground-truth cache(s) written by longcomp gt-cache"
    )
    p.add_argument("--manifest", type=Path, default=None, help="manifest parquet instead of the frozen split")
    p.add_argument("--out", type=Path, required=True, help="results JSON file to write")
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="a reference method's results.json: relative changes and gap against its Seen values",
    )
    p.add_argument("--method", default=None, help="method name (default: the submission meta's)")
    p.add_argument(
        "--bootstrap",
        type=int,
        default=_DEFAULTS.n_bootstrap,
        help=f"bootstrap replicates, 0 to skip (default {_DEFAULTS.n_bootstrap})",
    )
    p.add_argument("--seed", type=int, default=_DEFAULTS.seed, help="bootstrap seed")
    p.add_argument(
        "--threads",
        type=int,
        default=_DEFAULTS.threads,
        help="threads of the metric kernel and the bootstrap (results do not depend on it)",
    )
    p.add_argument("--allow-missing", action="store_true", help="score a submission lacking some agents")
    p.add_argument("--dataset", default="longcomp-synth", help="dataset of the frozen split")
    p.add_argument("--version", default=None, help="split version (default: latest)")
    p.add_argument("--splits-dir", type=Path, default=None, help="splits folder instead of the search path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = EvalConfig(
        n_bootstrap=args.bootstrap, seed=args.seed, threads=args.threads, allow_missing=args.allow_missing
    )
    result = evaluate(
        list(args.predictions),
        setting=args.setting,
        split=args.split,
        db=args.db,
        gt=list(args.gt) if args.gt else None,
        manifest=args.manifest,
        dataset=args.dataset,
        version=args.version,
        splits_dir=args.splits_dir,
        reference=args.reference,
        method=args.method,
        config=config,
        progress=True,
    )
    result.save(args.out)
    print(result.table())
    agents = sum(r.n_agents for r in result.splits.values())
    print(
        f"wrote results of {result.method or '?'} on {result.setting or '?'}/{'+'.join(result.splits)} "
        f"({agents} agents) to {args.out}"
    )
    return 0
