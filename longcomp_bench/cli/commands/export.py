"""``longcomp export av2``: a submission in another benchmark's layout (Argoverse 2 challenge parquet)."""

from __future__ import annotations

import argparse
from pathlib import Path

from longcomp_bench.evaluation.export import AV2_PRED_TIMESTEPS, export_av2


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("export", help="convert a submission to another benchmark's format")
    formats = p.add_subparsers(dest="format", metavar="<format>", required=True)
    av2 = formats.add_parser("av2", help="Argoverse 2 motion-forecasting challenge parquet")
    av2.add_argument("predictions", type=Path, help="submission file or folder (.npz / .parquet)")
    av2.add_argument("--out", type=Path, required=True, help="parquet file to write")
    av2.add_argument(
        "--horizon",
        type=int,
        default=AV2_PRED_TIMESTEPS,
        help=f"future steps kept per mode (default {AV2_PRED_TIMESTEPS}, AV2's 6 s)",
    )
    av2.set_defaults(func=run_av2)


def run_av2(args: argparse.Namespace) -> int:
    out = export_av2(args.predictions, args.out, horizon=args.horizon)
    print(f"wrote the Argoverse 2 layout of {args.predictions} ({args.horizon} steps per mode) to {out}")
    return 0
