"""How many optimisation steps the default ``cpu``-preset MTR needs to beat constant velocity on val.

Builds (or reuses) the ``cpu``-budget agent-centric caches of a frozen setting's train and val
splits, scores constant velocity on val, then trains the default ~2.5M-parameter model exactly as
``train_model`` does (``train_step``, batch 32, lr 1e-3, seeded epoch permutations) and scores val
every ``--eval-every`` steps, printing minADE / minFDE / Brier-minFDE against constant velocity, the
minADE of the best of all 64 queries (what perfect scores would give) and the elapsed training time. Stops at the first evaluation that beats constant velocity's minADE
(``--keep-going`` trains on to ``--max-steps``).

Usage: ``python benchmarks/bench_mtr_convergence.py --db DB --cache-dir CACHES [--setting closed_world]
[--max-steps 1500] [--eval-every 100] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from longcomp_bench.baselines.common import to_local
from longcomp_bench.baselines.cv import ConstantVelocity
from longcomp_bench.baselines.mtr.data import AgentCentricDataset, IndexBatches
from longcomp_bench.baselines.mtr.model import MTR, fit_intention_points, nms_select
from longcomp_bench.baselines.mtr.runtime import configure_cpu_allocator
from longcomp_bench.baselines.mtr.train import (
    CPU_PREDICT_SAMPLES,
    displacement_metrics,
    make_optimizer,
    to_device,
    train_step,
)
from longcomp_bench.baselines.runner import manifest_arrays, preset, split_cache
from longcomp_bench.io.database import read_database
from longcomp_bench.parallel import SequentialExecutor
from longcomp_bench.splits import load_splits


def constant_velocity_val(db, split, val: AgentCentricDataset) -> float:
    """Mean minADE of constant velocity over the val agents with a valid future step, metres."""
    sid, tid, _ = manifest_arrays(split)
    preds = ConstantVelocity().predict(db, sid, tid)
    order = {(s, int(t)): i for i, (s, t) in enumerate(zip(preds.scenario_id, preds.track_id))}
    rows = np.array([order[(s, int(t))] for s, t in zip(val.scenario_id, val.track_id)])
    pose = val.column("pose")
    local = to_local(preds.trajectories[rows].reshape(len(rows), -1, 2), pose[:, :2], pose[:, 2])
    metrics = displacement_metrics(
        local.reshape(len(rows), -1, 80, 2),
        preds.probabilities[rows],
        val.column("future_xy"),
        val.column("future_valid"),
    )
    return float(np.nanmean(metrics["min_ade"]))


@torch.no_grad()
def score_val(model: MTR, val: AgentCentricDataset) -> dict[str, float]:
    """Mean val minADE / minFDE / Brier-minFDE of the six NMS modes, and the minADE of the best of all
    64 queries of the last layer (what perfect scores would reach), over agents with a future."""
    model.eval()
    sums, n = np.zeros(4), 0
    for start in range(0, len(val), CPU_PREDICT_SAMPLES):
        batch = val[np.arange(start, min(start + CPU_PREDICT_SAMPLES, len(val)))]
        out = model(batch, with_positive=False)
        every = model.trajectories(out)[..., 0:2]  # (B, Q, T, 2)
        chosen, probs = nms_select(
            out.endpoints[-1], torch.softmax(out.scores[-1], -1), model.config.nms_dist_m
        )
        modes = every[torch.arange(len(chosen))[:, None], chosen]
        m = displacement_metrics(
            modes.numpy(), probs.numpy(), batch["future_xy"].numpy(), batch["future_valid"].numpy()
        )
        valid = batch["future_valid"].float()
        error = (every - batch["future_xy"][:, None]).norm(dim=-1) * valid[:, None]  # (B, Q, T)
        ade = error.sum(-1) / valid.sum(-1, keepdim=True).clamp_min(1)  # (B, Q)
        use = m["has_future"]
        sums += [
            m["min_ade"][use].sum(),
            m["min_fde"][use].sum(),
            m["brier_min_fde"][use].sum(),
            ade.min(dim=1).values.numpy()[use].sum(),
        ]
        n += int(use.sum())
    model.train()
    mean = sums / max(n, 1)
    return {"min_ade": mean[0], "min_fde": mean[1], "brier_min_fde": mean[2], "oracle_min_ade": mean[3]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", required=True, help="scenario database of the setting")
    parser.add_argument("--cache-dir", required=True, help="where the agent-centric caches go (reused)")
    parser.add_argument("--setting", default="closed_world")
    parser.add_argument("--method", default="mtr")
    parser.add_argument("--max-steps", type=int, default=1500)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--keep-going", action="store_true", help="train to --max-steps even after beating CV"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    configure_cpu_allocator()
    config = preset("cpu", args.method, args.setting)
    cfg = config.train
    splits = load_splits(args.setting, ("train", "val"))
    db = read_database(args.db)
    start = time.perf_counter()
    caches = {
        name: split_cache(
            splits[name], db, Path(args.cache_dir), config, None, SequentialExecutor(progress=False)
        )
        for name in ("train", "val")
    }
    train, val = AgentCentricDataset(caches["train"]), AgentCentricDataset(caches["val"])
    print(f"caches: {len(train)} train / {len(val)} val agents in {time.perf_counter() - start:.0f} s")
    cv = constant_velocity_val(db, splits["val"], val)
    print(f"constant velocity val minADE {cv:.3f} m")

    endpoints, types = train.endpoints()
    torch.manual_seed(args.seed)
    model = MTR(
        config.model,
        fit_intention_points(endpoints, types, config.model.num_intention_points, cfg.intention_seed),
    )
    optimizer = make_optimizer(model, cfg)
    torch.use_deterministic_algorithms(True, warn_only=True)
    print(
        f"{config.method}: {model.num_parameters():,} parameters, batch {cfg.batch_size}, lr {cfg.lr}, "
        f"{args.threads} threads"
    )
    steps, train_s, losses = 0, 0.0, []
    for epoch in range(math.ceil(args.max_steps * cfg.batch_size / len(train)) + 1):
        torch.manual_seed(int(np.random.SeedSequence([args.seed, 0, epoch]).generate_state(1)[0]))
        for idx in IndexBatches(len(train), cfg.batch_size, seed=args.seed, epoch=epoch).batches():
            model.train()
            tick = time.perf_counter()
            losses.append(
                train_step(model, optimizer, to_device(train[idx], torch.device("cpu")), config.model, cfg)
            )
            train_s += time.perf_counter() - tick
            steps += 1
            if steps % args.eval_every and steps < args.max_steps:
                continue
            score = score_val(
                model, val
            )  # draws no random numbers: the curve does not depend on --eval-every
            beaten = score["min_ade"] < cv
            print(
                f"step {steps:5d} (epoch {steps * cfg.batch_size / len(train):.2f}, {train_s:6.0f} s training): "
                f"loss {np.mean(losses[-args.eval_every :]):8.2f}  val minADE {score['min_ade']:.3f} "
                f"minFDE {score['min_fde']:.3f} Brier-minFDE {score['brier_min_fde']:.3f} "
                f"(best of all queries: minADE {score['oracle_min_ade']:.3f})"
                f"{'  < constant velocity' if beaten else ''}",
                flush=True,
            )
            if steps >= args.max_steps or (beaten and not args.keep_going):
                print(
                    f"{steps} steps, {train_s / steps:.2f} s per step ({cfg.batch_size * steps / train_s:.1f} "
                    f"samples/s); constant velocity {'beaten' if beaten else 'not beaten'}"
                )
                return


if __name__ == "__main__":
    main()
