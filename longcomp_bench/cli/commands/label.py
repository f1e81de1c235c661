"""``longcomp label FEATURES --out CONTEXTS``: fit the context model and label every agent."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from longcomp_bench.cli.commands import VERBS
from longcomp_bench.contexts.config import DEC_INITS, SIZE_PRESETS, ContextConfig

if TYPE_CHECKING:
    from longcomp_bench.contexts.model import ContextModel


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``longcomp label`` sub-command and its options to ``subparsers``."""
    parser = subparsers.add_parser("label", help=VERBS["label"])
    parser.add_argument("features", type=Path, help="features folder (longcomp characterize output)")
    parser.add_argument(
        "--out", type=Path, required=True, help="output folder for contexts.parquet, model, report"
    )
    parser.add_argument(
        "--k", type=int, default=ContextConfig.n_clusters, help="clusters per space (default 11)"
    )
    parser.add_argument(
        "--latent", type=int, default=ContextConfig.latent_dim, help="latent size (default 16)"
    )
    parser.add_argument("--seed", type=int, default=ContextConfig.seed, help="random seed (default 0)")
    parser.add_argument(
        "--size",
        choices=SIZE_PRESETS,
        default=ContextConfig.size,
        help="autoencoder widths: paper-sized (full), small, or by data size (auto)",
    )
    parser.add_argument(
        "--figures", type=Path, default=None, help="write the context figures into this folder"
    )
    parser.add_argument(
        "--db",
        type=Path,
        default=None,
        help="scenario database, for the cluster example grid (with --figures)",
    )
    parser.add_argument(
        "--fits",
        type=int,
        default=ContextConfig.n_fits,
        help="independent seeded fits per space; the most agreeing one is kept and the "
        f"agreement reported (default {ContextConfig.n_fits})",
    )
    parser.add_argument(
        "--bootstraps",
        type=int,
        default=ContextConfig.stability_bootstraps,
        help="further fits on bootstrap resamples, for the stability report "
        f"(default {ContextConfig.stability_bootstraps})",
    )
    parser.add_argument(
        "--max-fit-agents",
        type=int,
        default=ContextConfig.max_fit_agents,
        help="fit each space on a seeded sample of at most this many agents (0 = all)",
    )
    parser.add_argument(
        "--dec-init",
        choices=DEC_INITS,
        default=ContextConfig.dec_init,
        help="start DEC and the final k-means from k-means restarts (kmeans) or from a "
        "PCA k-means partition of the fitting rows (anchor)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="processes fitting spaces in parallel (default 1)"
    )
    parser.add_argument(
        "--model",
        default=None,
        metavar="BENCHMARK|FOLDER",
        help="label with an already fitted model instead of fitting one: a benchmark's "
        "shipped model (e.g. longcomp-synth/v2) or a saved model folder",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``longcomp label`` with the parsed ``args``; returns the exit status."""
    from longcomp_bench.contexts.model import ContextFallbackWarning
    from longcomp_bench.contexts.pipeline import REPORT_FILE, label_features

    if args.db is not None and args.figures is None:
        print("longcomp label: --db is only used with --figures", file=sys.stderr)
        return 2
    from longcomp_bench.parallel import get_executor

    config = replace(
        ContextConfig(),
        n_clusters=args.k,
        latent_dim=args.latent,
        seed=args.seed,
        size=args.size,
        n_fits=args.fits,
        stability_bootstraps=args.bootstraps,
        max_fit_agents=args.max_fit_agents,
        dec_init=args.dec_init,
    )
    model = None if args.model is None else _load_model(args.model)
    executor = get_executor("process" if args.workers > 1 else "sequential", workers=args.workers)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ContextFallbackWarning)
        contexts_path = label_features(args.features, args.out, config, model=model, executor=executor)
    for warning in caught:
        print(f"longcomp label: warning: {warning.message}", file=sys.stderr)
    report = json.loads((args.out / REPORT_FILE).read_text())
    figures = ""
    if args.figures is not None:
        from longcomp_bench.viz.contexts import write_context_figures

        written = write_context_figures(contexts_path, args.figures, args.db, seed=args.seed)
        figures = f"; {len(written)} figures in {args.figures}"
    silhouettes = ", ".join(
        f"{key} {value:.2f}" if value is not None else f"{key} n/a"
        for key, value in report["silhouettes"].items()
    )
    stable = [
        f"{key} {value['ari_between_fits']:.2f}"
        for key, value in report["stability"].items()
        if value.get("ari_between_fits") is not None
    ]
    stability = f"; ARI between {config.n_fits} fits: {', '.join(stable)}" if stable else ""
    print(
        f"labelled {report['n_agents']} agents into {contexts_path} (model in {args.out / 'model'}, "
        f"report {args.out / REPORT_FILE}; held-out silhouettes: {silhouettes}{stability}){figures}"
    )
    return 0


def _load_model(reference: str) -> ContextModel:
    """A saved model folder, or the model shipped with a benchmark (``dataset/vN``)."""
    from longcomp_bench.contexts.model import ContextModel
    from longcomp_bench.splits.context_model import load_context_model, parse_model_reference

    parsed = parse_model_reference(reference)
    if parsed is None:
        return ContextModel.load(reference)
    dataset, version = parsed
    return load_context_model(dataset, version)
