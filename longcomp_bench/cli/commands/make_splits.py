"""``longcomp make-splits``: closed-world / open-world manifests from features and context labels."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.build import build_settings
from longcomp_bench.splits.config import CLOSED_WORLD_RULES, FINAL_STEP_RULES, SETTINGS, SplitConfig

_DEFAULTS = SplitConfig()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp make-splits`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser(
        "make-splits",
        help=VERBS["make-splits"],
    )
    p.add_argument(
        "--features", type=Path, required=True, help="feature store folder (longcomp characterize)"
    )
    p.add_argument(
        "--contexts", type=Path, required=True, help="contexts.parquet or its folder (longcomp label)"
    )
    p.add_argument("--setting", choices=(*SETTINGS, "both"), default="both", help="setting(s) to build")
    p.add_argument("--out", type=Path, required=True, help="splits folder (registry.json at its root)")
    p.add_argument("--seed", type=int, default=_DEFAULTS.seed, help="seed of the uniform seen split")
    p.add_argument("--dataset", default=None, help="dataset name (default: that of the scenarios in --db)")
    p.add_argument(
        "--version", default=None, help="manifest version (default: reuse if identical, else next)"
    )
    p.add_argument(
        "--db", type=Path, default=None, help="source scenario database, fingerprinted in the card"
    )
    p.add_argument(
        "--test-unseen",
        type=float,
        default=_DEFAULTS.test_unseen_fraction,
        help=f"target share of held-out agents (default {_DEFAULTS.test_unseen_fraction})",
    )
    p.add_argument(
        "--val",
        type=float,
        default=_DEFAULTS.val_fraction,
        help=f"share of agents in val (default {_DEFAULTS.val_fraction})",
    )
    p.add_argument(
        "--test-seen",
        type=float,
        default=_DEFAULTS.test_seen_fraction,
        help=f"share of agents in test_seen (default {_DEFAULTS.test_seen_fraction})",
    )
    p.add_argument(
        "--closed-world-rule",
        choices=CLOSED_WORLD_RULES,
        default=_DEFAULTS.closed_world_rule,
        help="closed world: put back the easier half of a held-out context's partners "
        "(harder_half, default) or every second one (alternate, as v1); see docs/splits.md",
    )
    p.add_argument(
        "--final-step",
        choices=FINAL_STEP_RULES,
        default=_DEFAULTS.final_step,
        help="greedy holdout's last step: the remaining step landing closest to the target "
        "(closest, default) or the first one reaching it (first_reaching, as v1)",
    )
    p.add_argument(
        "--no-context-model",
        action="store_true",
        help="do not ship the context model saved beside the labels (<contexts>/model)",
    )
    p.add_argument(
        "--allow-shadowing",
        action="store_true",
        help="write a shipped dataset/version (e.g. longcomp-synth v1) with other content anyway; "
        "every later use of it warns and is recorded as not the frozen benchmark",
    )
    p.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    parts = [
        "longcomp",
        "make-splits",
        "--features",
        str(args.features),
        "--contexts",
        str(args.contexts),
        "--setting",
        args.setting,
        "--out",
        str(args.out),
        "--seed",
        str(args.seed),
        "--test-unseen",
        str(args.test_unseen),
        "--val",
        str(args.val),
        "--test-seen",
        str(args.test_seen),
        "--closed-world-rule",
        args.closed_world_rule,
        "--final-step",
        args.final_step,
    ]
    if args.no_context_model:
        parts.append("--no-context-model")
    for flag, value in (("--dataset", args.dataset), ("--version", args.version), ("--db", args.db)):
        if value is not None:
            parts += [flag, str(value)]
    if args.allow_shadowing:
        parts.append("--allow-shadowing")
    return shlex.join(parts)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp make-splits`` with the parsed ``args``; returns the exit status."""
    config = SplitConfig(
        test_unseen_fraction=args.test_unseen,
        val_fraction=args.val,
        test_seen_fraction=args.test_seen,
        seed=args.seed,
        closed_world_rule=args.closed_world_rule,
        final_step=args.final_step,
    )
    dataset = args.dataset
    if dataset is None and args.db is not None:
        from longcomp_bench.io.database import read_database

        db = read_database(args.db)
        dataset = db[0].dataset if len(db) else None
    if dataset is None:
        raise ConfigError("make-splits needs --dataset NAME, or --db DB to take the name from its scenarios")
    settings = SETTINGS if args.setting == "both" else (args.setting,)
    paths = build_settings(
        args.features,
        args.contexts,
        args.out,
        settings,
        config,
        None,
        _command(args),
        dataset=dataset,
        version=args.version,
        db=args.db,
        ship_model=not args.no_context_model,
        allow_shadowing=args.allow_shadowing,
    )
    version = paths[settings[0]].parent.name
    print(f"wrote {', '.join(settings)} manifests of {dataset} {version} to {args.out}")
    return 0
