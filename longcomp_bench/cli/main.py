"""``longcomp <verb>``: a thin layer over the library.

Each verb lives in its own module under ``longcomp_bench.cli.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed arguments and returning an exit code. Modules are discovered, so adding a verb never
touches this file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from longcomp_bench import __version__
from longcomp_bench.cli import commands
from longcomp_bench.errors import LongCompError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="longcomp",
        description="Long-tail compositional zero-shot benchmark for trajectory prediction.",
    )
    parser.add_argument("--version", action="version", version=f"longcomp_bench {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="<verb>")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except LongCompError as exc:
        print(f"longcomp {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
