"""``longcomp export av2``: a submission in another benchmark's layout (Argoverse 2 challenge parquet)."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.evaluation.export import AV2_LAYOUTS, AV2_PRED_TIMESTEPS, DEFAULT_AV2_LAYOUT, export_av2


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp export`` sub-command and its options to ``subparsers``."""
    p = subparsers.add_parser("export", help=VERBS["export"])
    formats = p.add_subparsers(dest="format", metavar="<format>", required=True)
    av2 = formats.add_parser(
        "av2",
        help="Argoverse 2 motion-forecasting challenge parquet",
        description="Writes the file av2's ChallengeSubmission.from_parquet reads back exactly, or refuses the "
        "scenarios the chosen layout cannot hold.",
    )
    av2.add_argument("predictions", type=Path, help="submission file or folder (.npz / .parquet)")
    av2.add_argument("--out", type=Path, required=True, help="parquet file to write")
    av2.add_argument(
        "--layout",
        choices=tuple(AV2_LAYOUTS),
        default=DEFAULT_AV2_LAYOUT,
        help="; ".join(f"{name}: {text}" for name, text in AV2_LAYOUTS.items())
        + f" (default {DEFAULT_AV2_LAYOUT})",
    )
    av2.add_argument(
        "--horizon",
        type=int,
        default=AV2_PRED_TIMESTEPS,
        help=f"future steps kept per mode; av2 reads exactly {AV2_PRED_TIMESTEPS} (6 s), any other value is refused",
    )
    av2.set_defaults(func=run_av2)


def run_av2(args: argparse.Namespace) -> int:
    """Run ``longcomp export av2`` with the parsed ``args``; returns the exit status."""
    out = export_av2(args.predictions, args.out, layout=args.layout, horizon=args.horizon)
    print(
        f"wrote the Argoverse 2 {args.layout} layout of {args.predictions} ({args.horizon} steps per mode) to {out}"
    )
    return 0
