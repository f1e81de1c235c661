"""``longcomp <verb>``: a thin layer over the library.

Each verb lives in its own module under ``longcomp_bench.cli.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed arguments and returning an exit code. ``commands.VERBS`` lists the verbs with their
one-line help, so ``longcomp --help`` imports no verb module and ``longcomp VERB ...`` imports
only that verb's: start-up does not pay for torch or scikit-learn unless the verb needs them
(``benchmarks/bench_cli_startup.py`` measures it).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Collection, Sequence

from longcomp_bench import __version__
from longcomp_bench.cli import commands
from longcomp_bench.cli.commands import VERBS, module_name
from longcomp_bench.errors import LongCompError


def build_parser(verbs: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The ``longcomp`` parser.

    Args:
        verbs: the verbs whose modules are imported and registered in full; default all of them.
            The others are listed in the help with their one-line description only.
    """
    parser = argparse.ArgumentParser(
        prog="longcomp",
        description="Long-tail compositional zero-shot benchmark for trajectory prediction.",
    )
    parser.add_argument("--version", action="version", version=f"longcomp_bench {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="<verb>")
    for verb, help_text in VERBS.items():
        if verbs is None or verb in verbs:
            importlib.import_module(f"{commands.__name__}.{module_name(verb)}").register(subparsers)
        else:
            subparsers.add_parser(verb, help=help_text)
    return parser


def requested_verb(argv: Sequence[str]) -> str | None:
    """The verb of a command line, or None.

    Its first word that is not an option (``longcomp`` itself takes no option with a value).
    """
    for word in argv:
        if not word.startswith("-"):
            return word
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``longcomp``; returns the exit status.

    Parses ``argv`` and runs the verb; errors of the project's types are printed as one line.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    verb = requested_verb(argv)
    parser = build_parser({verb} if verb in VERBS else ())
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
