"""``longcomp evaluate``: score a submission, print the table, write results.json (and a leaderboard entry)."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.core.constants import DEFAULT_DATASET
from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.constants import SETTING_NAMES, SPLIT_NAMES
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.stratify import BALANCE_RULES

_DEFAULTS = EvalConfig()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp evaluate`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("evaluate", help=VERBS["evaluate"])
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
        "--report",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write DIR/report.html, a self-contained page of where the submission fails "
        "(with --db: the worst compositions' agents drawn)",
    )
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
        "--min-class-agents",
        type=int,
        default=_DEFAULTS.min_class_agents,
        help="scored agents a difficulty class needs in every split compared to enter the balanced headline "
        f"(default {_DEFAULTS.min_class_agents})",
    )
    p.add_argument(
        "--balanced-classes",
        choices=BALANCE_RULES,
        default=_DEFAULTS.balanced_classes,
        help="common: every split's headline averages the classes that qualify in all of them (default); "
        "paper: each split averages its own non-empty classes, as in the paper",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=_DEFAULTS.threads,
        help="threads of the metric kernel and the bootstrap (results do not depend on it)",
    )
    p.add_argument("--allow-missing", action="store_true", help="score a submission lacking some agents")
    p.add_argument("--dataset", default=DEFAULT_DATASET, help="dataset of the frozen split")
    p.add_argument("--version", default=None, help="split version (default: latest)")
    p.add_argument("--splits-dir", type=Path, default=None, help="splits folder instead of the search path")
    p.add_argument(
        "--allow-shadowing",
        action="store_true",
        help="accept a split that claims a shipped frozen dataset/version with another manifest "
        "(warns; the result records it)",
    )
    lb = p.add_argument_group("leaderboard entry", "write a leaderboard entry too (docs/leaderboard.md)")
    lb.add_argument(
        "--leaderboard-entry",
        type=Path,
        default=None,
        metavar="PATH",
        help="entry to write: a .json file, or a leaderboard folder (PATH/<dataset>/v<version>/<setting>/<method>.json)",
    )
    lb.add_argument(
        "--other-seeds",
        type=Path,
        nargs="+",
        default=(),
        metavar="RESULTS",
        help="results JSON of the same method trained with other seeds: the entry reports the mean and std",
    )
    lb.add_argument(
        "--train-seeds",
        type=int,
        nargs="+",
        default=None,
        help="training seed of each result, this one first",
    )
    lb.add_argument("--num-parameters", type=int, default=None, help="trainable parameters of the model")
    lb.add_argument(
        "--validation-score",
        type=float,
        default=None,
        help="validation Brier-minFDE6 of the selected checkpoint",
    )
    lb.add_argument("--display-name", default=None, help="name shown in the leaderboard tables")
    lb.add_argument("--code-url", default=None, help="link to the code")
    lb.add_argument("--paper-url", default=None, help="link to the paper")
    lb.add_argument(
        "--external-data", action="store_true", help="the method used data beyond the setting's train split"
    )
    lb.add_argument(
        "--command",
        dest="entry_command",
        default=None,
        help="the exact command(s) that produced the predictions (default: this evaluate command)",
    )
    lb.add_argument("--notes", default=None, help="budget, preset, anything needed to read the numbers")
    p.set_defaults(func=run)


# argparse destination -> flag, of the options that only describe a leaderboard entry.
_ENTRY_OPTIONS = {
    "other_seeds": "--other-seeds",
    "train_seeds": "--train-seeds",
    "num_parameters": "--num-parameters",
    "validation_score": "--validation-score",
    "display_name": "--display-name",
    "code_url": "--code-url",
    "paper_url": "--paper-url",
    "external_data": "--external-data",
    "entry_command": "--command",
    "notes": "--notes",
}


def evaluate_command(args: argparse.Namespace) -> str:
    """This evaluation as one canonical ``longcomp evaluate`` command line (every scoring option explicit)."""
    parts = ["longcomp", "evaluate", *map(str, args.predictions)]
    for flag, value in (
        ("--setting", args.setting),
        ("--split", args.split),
        ("--db", args.db),
        ("--manifest", args.manifest),
        ("--reference", args.reference),
        ("--method", args.method),
        ("--dataset", args.dataset),
        ("--version", args.version),
        ("--splits-dir", args.splits_dir),
    ):
        if value is not None:
            parts += [flag, str(value)]
    if args.gt:
        parts += ["--gt", *map(str, args.gt)]
    parts += ["--bootstrap", str(args.bootstrap), "--seed", str(args.seed)]
    parts += ["--min-class-agents", str(args.min_class_agents), "--balanced-classes", args.balanced_classes]
    if args.allow_missing:
        parts.append("--allow-missing")
    if args.allow_shadowing:
        parts.append("--allow-shadowing")
    parts += ["--out", str(args.out)]
    return shlex.join(parts)


def make_leaderboard_entry(result: EvalResult, args: argparse.Namespace) -> dict:
    """The entry of ``--leaderboard-entry``: this result (and ``--other-seeds``) through ``make_entry``."""
    from longcomp_bench.leaderboard import make_entry

    return make_entry(
        result,
        command=args.entry_command or evaluate_command(args),
        other_seeds=list(args.other_seeds),
        seed_values=args.train_seeds,
        method=args.method,
        display_name=args.display_name,
        dataset=args.dataset,
        splits_dir=args.splits_dir,
        num_parameters=args.num_parameters,
        validation_score=args.validation_score,
        code_url=args.code_url,
        paper_url=args.paper_url,
        external_data=args.external_data,
        notes=args.notes,
    )


def write_leaderboard_entry(entry: dict, args: argparse.Namespace) -> Path:
    """Write an entry made by ``make_leaderboard_entry`` where ``--leaderboard-entry`` says."""
    from longcomp_bench.leaderboard import check_entry_schema, entry_json, write_entry
    from longcomp_bench.leaderboard.entry import write_text

    target = args.leaderboard_entry
    if target.suffix == ".json":
        check_entry_schema(entry, str(target))
        write_text(target, entry_json(entry))
        return target
    return write_entry(entry, target)


def run(args: argparse.Namespace) -> int:
    # Checked before scoring, so that a run that cannot make its entry writes nothing.
    """Run ``longcomp evaluate`` with the parsed ``args``; returns the exit status."""
    if args.leaderboard_entry is None:
        given = [
            flag for name, flag in _ENTRY_OPTIONS.items() if getattr(args, name) not in (None, (), False)
        ]
        if given:
            raise ConfigError(
                f"{', '.join(given)} describe a leaderboard entry: add --leaderboard-entry PATH"
            )
    elif args.split is not None or args.setting is None:
        raise ConfigError(
            "--leaderboard-entry needs both test splits of a setting: give --setting, not --split"
        )
    elif args.allow_missing:
        raise ConfigError(
            "--leaderboard-entry needs every agent scored: it cannot be used with --allow-missing"
        )
    elif args.method is not None:
        from longcomp_bench.leaderboard.schema import is_valid_method_name

        if not is_valid_method_name(args.method):
            raise ConfigError(
                f"--method {args.method!r} is not a valid entry name (lower case letters, digits, '_', '.', '-', "
                "no space, control character or newline; it is the entry's file name)"
            )
    config = EvalConfig(
        n_bootstrap=args.bootstrap,
        seed=args.seed,
        threads=args.threads,
        allow_missing=args.allow_missing,
        min_class_agents=args.min_class_agents,
        balanced_classes=args.balanced_classes,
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
        allow_shadowing=args.allow_shadowing,
    )
    # The entry is made (and checked) before anything is written: a refused entry leaves no results file.
    entry = None if args.leaderboard_entry is None else make_leaderboard_entry(result, args)
    result.save(args.out)
    print(result.table())
    if args.report is not None:
        page = result.report(
            args.report,
            predictions=list(args.predictions),
            db=args.db,
            manifest=args.manifest,
            splits_dir=args.splits_dir,
        )
        print(f"report card in {page}")
    entry_note = (
        "" if entry is None else f" and its leaderboard entry to {write_leaderboard_entry(entry, args)}"
    )
    agents = sum(r.n_agents for r in result.splits.values())
    print(
        f"wrote results of {result.method or '?'} on {result.setting or '?'}/{'+'.join(result.splits)} "
        f"({agents} agents) to {args.out}{entry_note}"
    )
    return 0
