"""``longcomp train --model M --setting S --db DB --out RUN``: train a baseline, predict and score both test splits."""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args
from longcomp_bench.core.constants import DEFAULT_DATASET, SETTING_NAMES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp train`` sub-command and its options to ``subparsers``."""
    from longcomp_bench.baselines.names import METHODS, PRESETS

    parser = subparsers.add_parser("train", help=VERBS["train"])
    parser.add_argument("--model", choices=METHODS, required=True, help="baseline to run")
    parser.add_argument("--setting", choices=SETTING_NAMES, required=True)
    parser.add_argument("--dataset", default=DEFAULT_DATASET, help="dataset of the frozen split")
    parser.add_argument("--version", default=None, help="split version (default: latest)")
    parser.add_argument("--db", type=Path, required=True, help="scenario database (ScenarioNet folder)")
    parser.add_argument(
        "--features",
        type=Path,
        default=None,
        help="feature store (longcomp characterize); needed by mtr_tmn and mtr_both",
    )
    parser.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder instead of the shipped ones"
    )
    parser.add_argument("--out", type=Path, required=True, help="run folder (resumes a run already there)")
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="agent-centric caches (default RUN/cache)"
    )
    parser.add_argument(
        "--preset",
        choices=PRESETS,
        default="paper",
        help="paper: 512 map pieces, 64 neighbours, batch 192; cpu: 128/32, batch 32",
    )
    parser.add_argument("--epochs", type=int, default=None, help="epochs (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--batch-size", type=int, default=None, help="global batch (default: the preset's)")
    parser.add_argument("--lr", type=float, default=None, help="initial learning rate (default 1e-3)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many optimisation steps")
    parser.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda, cuda:N")
    parser.add_argument("--num-workers", type=int, default=0, help="DataLoader workers (default 0)")
    add_executor_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp train`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.baselines.runner import preset, run_baseline

    config = preset(args.preset, args.model, args.setting, dataset=args.dataset, version=args.version)
    changes = {
        "seed": args.seed,
        "device": args.device,
        "num_workers": args.num_workers,
        "max_steps": args.max_steps,
    }
    for name, value in (("epochs", args.epochs), ("batch_size", args.batch_size), ("lr", args.lr)):
        if value is not None:
            changes[name] = value
    config = replace(config, train=replace(config.train, **changes))
    run_json = run_baseline(
        config,
        args.out,
        args.db,
        features=args.features,
        splits_dir=args.splits_dir,
        cache_dir=args.cache_dir,
        executor=executor_from_args(args),
    )
    if os.environ.get("RANK", "0") != "0":
        return 0  # under torchrun, rank 0 reports
    record = json.loads(run_json.read_text())
    scores = "; ".join(
        f"{split}: " + ", ".join(f"{m} {v:.3f}" for m, v in values.items() if v is not None)
        for split, values in record["headline"].items()
    )
    gap = record.get("generalization_gap")
    gap_text = f"; gap {100 * gap:+.1f}%" if gap is not None else ""
    print(
        f"{args.model} on {args.setting}: submissions in {args.out / 'predictions'}, scores in "
        f"{args.out / 'evaluation.json'} ({scores}{gap_text})"
    )
    return 0
