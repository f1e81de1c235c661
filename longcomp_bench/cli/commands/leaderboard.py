"""``longcomp leaderboard validate|render|add|schema``: the leaderboard's entries and pages."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from longcomp_bench.cli.commands import VERBS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp leaderboard`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("leaderboard", help=VERBS["leaderboard"])
    verbs = parser.add_subparsers(dest="leaderboard_command", metavar="<action>", required=True)

    check = verbs.add_parser(
        "validate", help="check every entry: schema, consistency, manifest hash of its split"
    )
    check.add_argument(
        "dir", nargs="?", type=Path, default=None, help="leaderboard folder (default: the shipped one)"
    )
    check.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder instead of the search path"
    )
    check.add_argument(
        "--no-manifest", action="store_true", help="skip the comparison with the registered splits"
    )
    check.set_defaults(func=run_validate)

    render = verbs.add_parser("render", help="write README.md (paper Table I layout) and index.html")
    render.add_argument(
        "dir", nargs="?", type=Path, default=None, help="leaderboard folder (default: the shipped one)"
    )
    render.add_argument(
        "--out", type=Path, default=None, help="output folder (default: the leaderboard folder)"
    )
    render.add_argument(
        "--reference",
        default="mtr",
        help="method whose Seen values the relative changes divide by (default mtr); "
        "'none': each method's own Seen",
    )
    render.add_argument(
        "--min-class-agents",
        type=int,
        default=None,
        help="scored agents a difficulty class needs in both test splits to enter a board's values "
        "(default: the evaluation's, EvalConfig.min_class_agents)",
    )
    render.add_argument(
        "--balanced-classes",
        default=None,
        metavar="RULE",
        help="common (the same classes on both sides; default) or paper (each split's own non-empty classes)",
    )
    render.set_defaults(func=run_render)

    add = verbs.add_parser("add", help="write an entry from `longcomp train` run folders (one per seed)")
    add.add_argument("runs", nargs="+", type=Path, help="run folders of one method and setting, one per seed")
    add.add_argument("--command", required=True, help="the exact command(s) that produced the runs")
    add.add_argument("--dir", type=Path, default=None, help="leaderboard folder (default: the shipped one)")
    add.add_argument("--method", default=None, help="entry name (default: the runs' method)")
    add.add_argument("--display-name", default=None, help="name shown in the tables")
    add.add_argument("--code-url", default=None)
    add.add_argument("--paper-url", default=None)
    add.add_argument(
        "--external-data", action="store_true", help="the method used data beyond the train split"
    )
    add.add_argument("--notes", default=None, help="budget, preset, anything needed to read the numbers")
    add.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder to find the split version in"
    )
    add.set_defaults(func=run_add)

    schema = verbs.add_parser("schema", help="print the entry JSON Schema")
    schema.set_defaults(func=run_schema)


def _leaderboard_dir(path: Path | None) -> Path:
    from longcomp_bench import resources

    return path if path is not None else resources.leaderboard_dir()


def run_validate(args: argparse.Namespace) -> int:
    """Run ``longcomp leaderboard validate`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.leaderboard import validate_leaderboard

    report = validate_leaderboard(
        _leaderboard_dir(args.dir), splits_dir=args.splits_dir, check_manifest=not args.no_manifest
    )
    for problem in report.problems:
        print(problem, file=sys.stderr)
    print(report.summary())
    return 0 if report.ok else 1


def run_render(args: argparse.Namespace) -> int:
    """Run ``longcomp leaderboard render`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.leaderboard import render_leaderboard

    reference = None if args.reference.lower() == "none" else args.reference
    options = {
        k: v
        for k, v in (("min_class_agents", args.min_class_agents), ("rule", args.balanced_classes))
        if v is not None
    }
    out = render_leaderboard(_leaderboard_dir(args.dir), args.out, reference=reference, **options)
    print(f"rendered {out.n_entries} entries ({out.n_boards} tables) to {out.readme} and {out.html}")
    return 0


def run_add(args: argparse.Namespace) -> int:
    """Run ``longcomp leaderboard add`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.leaderboard import entry_from_runs, write_entry

    options = {
        k: v
        for k, v in (
            ("method", args.method),
            ("display_name", args.display_name),
            ("code_url", args.code_url),
            ("paper_url", args.paper_url),
            ("notes", args.notes),
        )
        if v is not None
    }
    entry = entry_from_runs(
        args.runs,
        command=args.command,
        external_data=args.external_data,
        splits_dir=args.splits_dir,
        **options,
    )
    path = write_entry(entry, _leaderboard_dir(args.dir))
    n = entry["seeds"]["n"]
    print(
        f"wrote the leaderboard entry of {entry['method']} on {entry['dataset']}/{entry['setting']} "
        f"({n} seed{'' if n == 1 else 's'}) to {path}"
    )
    return 0


def run_schema(args: argparse.Namespace) -> int:
    """Run ``longcomp leaderboard schema`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.leaderboard import ENTRY_SCHEMA

    print(json.dumps(ENTRY_SCHEMA, indent=2))
    return 0
