"""``longcomp train-references --db DB --out WORK``: train every learned reference (MTR and its variants, both settings)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.cli.common import add_executor_args, executor_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp train-references`` sub-command and its options to ``subparsers``."""
    from longcomp_bench.baselines.names import PRESETS, VARIANTS

    parser = subparsers.add_parser(
        "train-references",
        help=VERBS["train-references"],
        description="Builds the shared data (feature store when needed, caches, train-split context refits), then "
        "trains mtr, mtr_tmn, mtr_aux and mtr_both on closed_world and open_world, predicts and scores "
        "both test splits, and writes one leaderboard entry per method and setting. Resumable: rerun "
        "the same command after an interruption; finished runs are skipped, the others continue from "
        "their last checkpoint, and a run started from other inputs is refused (docs/baselines.md).",
    )
    parser.add_argument("--dataset", default="longcomp-synth", help="dataset of the frozen split")
    parser.add_argument(
        "--version",
        default=None,
        help="split version (default: the newest one covering both settings, recorded in the runs)",
    )
    parser.add_argument(
        "--db",
        type=Path,
        required=True,
        help="scenario database of the benchmark (`longcomp materialize longcomp-synth/v1 --out DB`)",
    )
    parser.add_argument(
        "--features",
        type=Path,
        default=None,
        help="its feature store (longcomp characterize); default: built in OUT/features when a TMN "
        "variant is trained",
    )
    parser.add_argument(
        "--splits-dir", type=Path, default=None, help="splits folder instead of the shipped ones"
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="work folder (runs, caches, entries; resumes)"
    )
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="shared agent-centric caches (default OUT/cache)"
    )
    parser.add_argument(
        "--preset",
        choices=PRESETS,
        default="cpu",
        help="cpu (default): 128 map pieces, 32 neighbours, batch 32; paper: 512/64, batch 192",
    )
    parser.add_argument("--epochs", type=int, default=None, help="epochs per run (default: cpu 10, paper 30)")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on the optimisation steps per run")
    parser.add_argument("--batch-size", type=int, default=None, help="global batch (default: the preset's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (default 0)")
    parser.add_argument(
        "--methods", nargs="+", choices=VARIANTS, default=list(VARIANTS), help="default: all four"
    )
    parser.add_argument(
        "--settings",
        nargs="+",
        choices=("closed_world", "open_world"),
        default=["closed_world", "open_world"],
        help="default: both",
    )
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda or cuda:N")
    parser.add_argument(
        "--parallel",
        type=int,
        default=1,
        help="runs at a time, each in its own process on the device (default 1: in this process)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (default 1)")
    parser.add_argument("--num-workers", type=int, default=0, help="DataLoader workers per run (default 0)")
    parser.add_argument(
        "--model-config",
        type=Path,
        default=None,
        help="JSON file of MTRConfig fields replacing the preset's architecture (the variant is set "
        "per method)",
    )
    parser.add_argument(
        "--data-config",
        type=Path,
        default=None,
        help="JSON file of AgentCentricConfig fields replacing the preset's sample geometry",
    )
    add_executor_args(parser)  # --workers: processes building the feature store and the caches
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp train-references`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.baselines.mtr.data import AgentCentricConfig
    from longcomp_bench.baselines.mtr.model import MTRConfig
    from longcomp_bench.baselines.references import ReferencePlan, train_references
    from longcomp_bench.baselines.runner import preset

    # The files' fields replace the preset's; the others keep the preset's values.
    base = preset(args.preset, "mtr", "closed_world")
    model = (
        MTRConfig.from_dict({**base.model.to_dict(), **read_json(args.model_config)})
        if args.model_config
        else None
    )
    data = (
        AgentCentricConfig.from_dict({**base.data.to_dict(), **read_json(args.data_config)})
        if args.data_config
        else None
    )
    plan = ReferencePlan(
        dataset=args.dataset,
        version=args.version,
        methods=tuple(args.methods),
        settings=tuple(args.settings),
        preset=args.preset,
        epochs=args.epochs,
        max_steps=args.max_steps,
        seeds=tuple(args.seeds),
        device=args.device,
        threads=args.threads,
        parallel=args.parallel,
        num_workers=args.num_workers,
        batch_size=args.batch_size,
        model=model,
        data=data,
    )
    result = train_references(
        plan,
        args.out,
        args.db,
        features=args.features,
        splits_dir=args.splits_dir,
        cache_dir=args.cache_dir,
        executor=executor_from_args(args),
    )
    for stats in result.runs:
        print(stats.line())
    trained = sum(r.status == "trained" for r in result.runs)
    print(
        f"{len(result.runs)} reference runs of {args.dataset} v{result.version} ({trained} trained now, "
        f"{len(result.runs) - trained} finished before) in {args.out / 'runs'}; {len(result.entries)} entries in "
        f"{args.out / 'leaderboard'}; curves in {result.figure}"
    )
    return 0


def read_json(path: Path) -> dict:
    """The JSON object of a ``--model-config`` / ``--data-config`` file (ConfigError if it is not one)."""
    from longcomp_bench.errors import ConfigError

    try:
        return dict(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"{path}: not a readable JSON object ({exc})") from exc
