"""``longcomp convert womd``: raw WOMD TFRecord shards -> a ScenarioNet database."""

from __future__ import annotations

import argparse
import glob
import os
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.errors import ConfigError
from longcomp_bench.io.database import read_database
from longcomp_bench.io.womd import DEFAULT_VERSION, convert_womd


def _expand(patterns: list[str]) -> list[Path]:
    files: list[Path] = []
    for pattern in patterns:
        matches = sorted(glob.glob(os.path.expanduser(pattern)))
        if not matches:
            raise ConfigError(f"--input {pattern!r} matches no file")
        files.extend(Path(m) for m in matches)
    return files


def _run_womd(args: argparse.Namespace) -> int:
    files = _expand(args.input)
    out = convert_womd(
        files,
        args.output,
        executor_from_args(args),
        version=args.dataset_version,
        validate=not args.no_validate,
    )
    count = len(read_database(out, validate=False, check_files=False))
    print(f"wrote {count} scenarios from {len(files)} WOMD file(s) to {out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp convert`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("convert", help=VERBS["convert"])
    formats = parser.add_subparsers(dest="format", metavar="<format>")
    womd = formats.add_parser(
        "womd",
        help="raw WOMD TFRecord shards of Scenario protos (no TensorFlow needed)",
        description="One sub-database per input file (resumable: finished shards are skipped), "
        "then a merged root summary and mapping.",
    )
    womd.add_argument(
        "--input",
        action="append",
        required=True,
        metavar="GLOB",
        help="input file or quoted glob, e.g. 'DIR/training.tfrecord-*' (repeatable)",
    )
    womd.add_argument("--output", required=True, type=Path, help="database folder to write")
    womd.add_argument(
        "--dataset-version",
        default=DEFAULT_VERSION,
        help=f"version string stored in the scenarios (default {DEFAULT_VERSION})",
    )
    womd.add_argument("--no-validate", action="store_true", help="skip validate_scenario on each scenario")
    add_executor_args(womd)
    womd.set_defaults(func=_run_womd)
    parser.set_defaults(func=lambda args: parser.print_help() or 2)
