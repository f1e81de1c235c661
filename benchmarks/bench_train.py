"""Benchmark of the learned baselines: training samples per second and inference agents per second.

Builds an agent-centric cache from synthetic scenarios (``longcomp_bench.synth``), then times, for
each sample budget (``paper``: 512 map pieces and 64 neighbours; ``cpu``: 128 and 32) with the
default ~2.5M-parameter ``mtr_both`` model:

* train: optimisation steps exactly as ``train_model`` runs them (``train_step``: forward, loss,
  backward, gradient clipping, fused AdamW; deterministic algorithms and the allocator settings
  of ``configure_cpu_allocator`` on the CPU) on batches read from the cache;
* infer: ``predict_cache`` (forward, NMS to 6 modes, back to the global frame) over the cache;
* load: reading and featurising batches from the memory-mapped cache alone.

Runs on the CPU, and on the GPU too when CUDA is available (bfloat16 autocast there). Each number is
the best of ``--repeat`` timings (the machine may be shared); two steps warm up first.

Usage: ``python benchmarks/bench_train.py [--scenarios 48] [--steps 3] [--batch-size 32] [--threads 1]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from longcomp_bench.baselines.mtr.data import AgentCentricConfig, AgentCentricDataset, build_cache
from longcomp_bench.baselines.mtr.model import MTR, MTRConfig, fit_intention_points
from longcomp_bench.baselines.mtr.runtime import configure_cpu_allocator
from longcomp_bench.baselines.mtr.train import (
    TrainConfig,
    make_optimizer,
    predict_cache,
    to_device,
    train_step,
)
from longcomp_bench.parallel import SequentialExecutor
from longcomp_bench.synth import generate

BUDGETS = {"paper": AgentCentricConfig(), "cpu": AgentCentricConfig(max_polylines=128, max_neighbors=32)}


def _keys(scenarios):
    sid, tid = [], []
    for s in scenarios:
        ids = s.tracks.int_ids()[s.tracks_to_predict]
        sid += [s.scenario_id] * len(ids)
        tid += ids.tolist()
    return np.array(sid), np.array(tid, dtype=np.int64)


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return min(times)


def bench(
    dataset: AgentCentricDataset,
    device: torch.device,
    steps: int,
    batch_size: int,
    repeat: int,
    infer_batch: int,
) -> dict:
    endpoints, types = dataset.endpoints()
    config = MTRConfig(variant="mtr_both")
    train_config = TrainConfig(batch_size=batch_size, device=device.type)
    torch.manual_seed(0)
    model = MTR(config, fit_intention_points(endpoints, types, config.num_intention_points)).to(device)
    optimizer = make_optimizer(model, train_config)
    rng = np.random.default_rng(0)
    batches = [
        rng.choice(len(dataset), batch_size, replace=len(dataset) < batch_size) for _ in range(steps + 2)
    ]

    def train_steps(subset):
        model.train()
        for idx in subset:
            train_step(model, optimizer, to_device(dataset[idx], device), config, train_config)

    deterministic_before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(device.type == "cpu", warn_only=True)
    try:
        train_steps(batches[:2])  # warm-up
        train_s = _best(lambda: train_steps(batches[2:]), repeat)
    finally:
        torch.use_deterministic_algorithms(deterministic_before)
    load_s = _best(lambda: [dataset[idx] for idx in batches[2:]], repeat)
    predict_cache(model, dataset, batch_size=infer_batch, device=device)  # warm-up
    infer_s = _best(lambda: predict_cache(model, dataset, batch_size=infer_batch, device=device), repeat)
    return {
        "train_samples_per_s": steps * batch_size / train_s,
        "load_samples_per_s": steps * batch_size / load_s,
        "infer_agents_per_s": len(dataset) / infer_s,
        "parameters": model.num_parameters(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=48, help="synthetic scenarios in the cache")
    parser.add_argument("--steps", type=int, default=3, help="timed training steps")
    parser.add_argument("--batch-size", type=int, default=32, help="training batch (the cpu preset's: 32)")
    parser.add_argument("--infer-batch", type=int, default=64, help="inference batch")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (one is fastest on a shared machine)"
    )
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--budgets", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    configure_cpu_allocator()
    scenarios = list(generate(args.scenarios, seed=0))
    sid, tid = _keys(scenarios)
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print(
        f"{len(tid)} focal agents from {args.scenarios} synthetic scenarios; torch {torch.__version__}, "
        f"{args.threads} CPU threads; batch {args.batch_size}, {args.steps} timed steps, best of {args.repeat}"
    )
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        for name in args.budgets:
            start = time.perf_counter()
            root = build_cache(
                scenarios,
                sid,
                tid,
                Path(tmp) / name,
                config=BUDGETS[name],
                executor=SequentialExecutor(progress=False),
            )
            build_s = time.perf_counter() - start
            dataset = AgentCentricDataset(root)
            print(
                f"[{name}] cache: {len(tid) / build_s:,.0f} agents/s to build "
                f"({BUDGETS[name].max_polylines} map pieces, {BUDGETS[name].max_neighbors} neighbours)"
            )
            for device in devices:
                r = bench(dataset, device, args.steps, args.batch_size, args.repeat, args.infer_batch)
                print(
                    f"[{name}] {device.type}: train {r['train_samples_per_s']:.1f} samples/s, "
                    f"inference {r['infer_agents_per_s']:.1f} agents/s, cache reads "
                    f"{r['load_samples_per_s']:.0f} samples/s ({r['parameters']:,} parameters)"
                )


if __name__ == "__main__":
    main()
