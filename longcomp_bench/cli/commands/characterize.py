"""``longcomp characterize DB --out FEATURES``: ego/social vectors and Kalman difficulty of every focal agent."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.features.config import AGENT_SELECTIONS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp characterize`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("characterize", help=VERBS["characterize"])
    parser.add_argument("db", type=Path, nargs="?", help="ScenarioNet database folder")
    parser.add_argument(
        "--out", type=Path, default=None, help="output features folder (part-*.parquet, _schema.json)"
    )
    parser.add_argument(
        "--agents",
        choices=AGENT_SELECTIONS,
        default="tracks_to_predict",
        help="focal agents: the dataset's tracks_to_predict (default) or all agents valid now "
        "with a valid future step",
    )
    parser.add_argument("--shard-size", type=int, default=None, help="scenarios per part file (default 64)")
    parser.add_argument(
        "--schema", action="store_true", help="print the ego and social vector schemas and exit"
    )
    parser.add_argument(
        "--format",
        choices=("text", "markdown", "json"),
        default="text",
        help="schema output format (with --schema; default text)",
    )
    add_executor_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp characterize`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.features import (
        FeatureConfig,
        characterize_database,
        ego_schema,
        read_features,
        social_schema,
    )
    from longcomp_bench.features.pipeline import SCENARIOS_PER_SHARD, characterize_report
    from longcomp_bench.features.schema import VectorSchema
    from longcomp_bench.features.vectors import schema_markdown

    if args.schema:
        ego, social = ego_schema(), social_schema()
        if args.format == "json":
            print(json.dumps({"ego": ego.to_dict(), "social": social.to_dict()}, indent=1))
            return 0
        render = schema_markdown if args.format == "markdown" else VectorSchema.describe
        print(render(ego))
        print()
        print(render(social))
        print()
        print(f"ego vector: {ego.dim} columns; social vector: {social.dim} columns")
        return 0
    if args.db is None or args.out is None:
        print("longcomp characterize: DB and --out are required (or use --schema)", file=sys.stderr)
        return 2
    out = characterize_database(
        args.db,
        args.out,
        FeatureConfig(),
        args.agents,
        executor_from_args(args),
        scenarios_per_shard=args.shard_size or SCENARIOS_PER_SHARD,
    )
    table = read_features(out)
    skipped = characterize_report(out)["skipped_unobserved"]
    note = (
        ""
        if not skipped
        else (
            f"; {skipped} focal agent{'s' if skipped > 1 else ''} never valid in "
            f"{'their' if skipped > 1 else 'its'} history window skipped"
        )
    )
    print(
        f"characterized {len(table)} focal agents ({args.agents}) of {len(set(table.scenario_id))} scenarios "
        f"into {out} (v_e {table.ego_schema.dim}, v_s {table.social_schema.dim} columns){note}"
    )
    return 0
