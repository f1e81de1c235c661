"""Training and inference of the MTR baselines on agent-centric caches.

* AdamW, lr 1e-3, batch 192, MTR's fixed step decay (x0.5 at epochs 22, 24, 26, 28 of 30; the
  milestones scale with the number of epochs), gradient clipping at 1000 (MTR).
* After every epoch: validation Brier-minFDE (mean over val agents with a valid future step);
  ``best.pt`` keeps the best epoch, ``last.pt`` every finished epoch, so a killed run resumes
  where it stopped (``train_model`` picks ``last.pt`` up by itself).
* ``--device auto`` runs on CUDA when available, with bfloat16 autocast around the network
  (losses and NMS stay float32); on the CPU everything is float32 and deterministic: the same
  seed gives the same loss curve.
* Data parallel: started under ``torchrun`` (``WORLD_SIZE`` set), every process trains on its
  slice of each global batch in a ``DistributedDataParallel`` model (gloo on CPU, nccl on CUDA);
  rank 0 writes the checkpoints.

Run directly for a distributed launch: ``torchrun --nproc_per_node 2 -m longcomp_bench.baselines.mtr.train
--train-cache C --val-cache V --out RUN``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from longcomp_bench.baselines.common import NUM_MODES, Predictions, to_global
from longcomp_bench.baselines.mtr.data import AgentCentricDataset, IndexBatches
from longcomp_bench.baselines.mtr.model import MTR, MTRConfig, fit_intention_points, mtr_loss
from longcomp_bench.baselines.mtr.runtime import configure_cpu_allocator
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError
from longcomp_bench.io.atomic import atomic_path, atomic_write_text
from longcomp_bench.typing import BoolArray, FloatArray

MTR_DECAY_FRACTIONS: Final = (22 / 30, 24 / 30, 26 / 30, 28 / 30)  # MTR's milestones over 30 epochs
CHECKPOINT_FORMAT: Final = "longcomp-mtr-checkpoint/1"
CPU_PREDICT_SAMPLES: Final = 32  # samples per forward pass of CPU inference


@dataclass(frozen=True)
class TrainConfig(ConfigBase):
    """Optimisation settings (defaults: the paper's 30 epochs, batch 192, lr 1e-3, fixed step decay).

    Attributes:
        epochs: passes over the train cache.
        batch_size: global batch (split over data-parallel processes).
        lr: initial learning rate.
        weight_decay: AdamW weight decay.
        lr_decay_fractions: fractions of ``epochs`` after which the lr is multiplied by
            ``lr_decay_factor``.
        lr_decay_factor: the step-decay factor.
        grad_clip_norm: gradient-norm clip.
        seed: seeds initialisation, shuffling and dropout.
        num_workers: DataLoader worker processes (0 = in the training process).
        eval_batch_size: batch size of validation and inference.
        max_steps: stop after this many optimisation steps in total (quick checks), None = no limit.
        device: ``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``.
        amp: bfloat16 autocast on CUDA.
        intention_seed: k-means seed of the intention points.
    """

    epochs: int = 30
    batch_size: int = 192
    lr: float = 1e-3
    weight_decay: float = 0.01
    lr_decay_fractions: tuple[float, ...] = MTR_DECAY_FRACTIONS
    lr_decay_factor: float = 0.5
    grad_clip_norm: float = 1000.0
    seed: int = 0
    num_workers: int = 0
    eval_batch_size: int = 256
    max_steps: int | None = None
    device: str = "auto"
    amp: bool = True
    intention_seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.eval_batch_size < 1:
            raise ConfigError(f"invalid TrainConfig {self}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be positive, got {self.max_steps}")

    def milestones(self) -> tuple[int, ...]:
        """Epochs (0-based, counted from the start) from which each decay applies."""
        return tuple(sorted({max(1, round(f * self.epochs)) for f in self.lr_decay_fractions}))

    def lr_at(self, epoch: int) -> float:
        """The learning rate of 0-based ``epoch``."""
        return self.lr * self.lr_decay_factor ** sum(epoch >= m for m in self.milestones())


# --------------------------------------------------------------------------------------------
# Devices and processes
# --------------------------------------------------------------------------------------------


def resolve_device(name: str = "auto") -> torch.device:
    """``auto`` -> CUDA when available, else CPU; other names are checked."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} requested but CUDA is not available")
    return device


@dataclass(frozen=True)
class ProcessGroup:
    """This process' place in a data-parallel job (world of 1 when not launched by torchrun)."""

    rank: int = 0
    world_size: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        """Whether this process writes checkpoints, logs and outputs (rank 0)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """Whether more than one process takes part."""
        return self.world_size > 1

    def barrier(self) -> None:
        """Wait for every process of the group (a no-op alone)."""
        if self.distributed:
            dist.barrier()

    def all_sum(self, values: Sequence[float]) -> list[float]:
        """Sum float values over processes (identity without distribution)."""
        if not self.distributed:
            return list(values)
        tensor = torch.tensor(
            list(values), dtype=torch.float64, device=self.device if self.device.type == "cuda" else "cpu"
        )
        dist.all_reduce(tensor)
        return tensor.tolist()


def init_process_group(device_name: str = "auto") -> ProcessGroup:
    """Join the torchrun job described by the environment, or run alone.

    Uses gloo on CPU and nccl on CUDA; under CUDA each process takes GPU ``LOCAL_RANK``.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    device = resolve_device(device_name)
    if world <= 1:
        return ProcessGroup(0, 1, device)
    rank = int(os.environ["RANK"])
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return ProcessGroup(rank, world, device)


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """The tensors of ``batch`` on ``device`` (copied asynchronously to a GPU)."""
    non_blocking = device.type == "cuda"
    return {k: v.to(device, non_blocking=non_blocking) for k, v in batch.items()}


def _autocast(device: torch.device, enabled: bool) -> contextlib.AbstractContextManager:
    if enabled and device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def _loader(
    dataset: AgentCentricDataset, batches: list[np.ndarray], num_workers: int, device: torch.device
) -> Iterator[dict[str, torch.Tensor]]:
    loader = DataLoader(
        dataset,
        sampler=batches,
        batch_size=None,
        num_workers=num_workers,
        pin_memory=device.type == "cuda",
        persistent_workers=False,
    )
    return iter(loader)


# --------------------------------------------------------------------------------------------
# Metrics used for checkpoint selection
# --------------------------------------------------------------------------------------------


def displacement_metrics(
    trajectories: FloatArray, probabilities: FloatArray, future: FloatArray, future_valid: BoolArray
) -> dict[str, np.ndarray]:
    """Per-agent minADE, minFDE and Brier-minFDE with the evaluator's own kernel (float64).

    The metrics are invariant to rotations and translations, so any common frame works (the
    focal frame of the cache, here).

    Args:
        trajectories: (N, K, T, 2) predictions in metres.
        probabilities: (N, K) mode probabilities.
        future: (N, T, 2) ground truth in metres, same frame; finite everywhere (0 where invalid).
        future_valid: (N, T) validity.

    Returns:
        ``min_ade``, ``min_fde``, ``brier_min_fde`` as (N,) arrays (NaN for agents without a valid
        future step) and ``has_future`` (N,).
    """
    from longcomp_bench.evaluation.metrics import agent_metrics

    valid = np.asarray(future_valid, bool)
    values = agent_metrics(
        np.asarray(trajectories), np.asarray(probabilities), np.asarray(future, np.float64), valid
    ).values
    return {
        "min_ade": values[:, 0],
        "min_fde": values[:, 1],
        "brier_min_fde": values[:, 2],
        "has_future": np.asarray(valid.any(axis=1)),
    }


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def save_checkpoint(path: Path, model: MTR, **extra: Any) -> None:
    """Write a checkpoint atomically: the model's config and weights (intention points included)."""
    state = {
        "format": CHECKPOINT_FORMAT,
        "model_config": model.config.to_dict(),
        "state_dict": model.state_dict(),
        **extra,
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> MTR:
    """Rebuild a trained model from a checkpoint (``best.pt`` or ``last.pt``)."""
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path} is not a longcomp MTR checkpoint (format {state.get('format')!r})")
    model = MTR(MTRConfig.from_dict(state["model_config"]))
    model.load_state_dict(state["state_dict"])
    return model.to(device).eval()


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What a training run produced.

    Attributes:
        model: the trained model (weights of the last step, unwrapped from DDP, on its device).
        history: one dict per finished epoch (``epoch``, ``lr``, ``loss``, ``val_*``, ``steps`` in
            total so far, ``train_s`` and ``val_s``: wall seconds of its steps and of its validation,
            ``train_cpu_s``: CPU seconds of the process over its steps).
        losses: the loss of every optimisation step of this process, in order (this run only).
        best_path: the checkpoint with the best validation Brier-minFDE (None without validation).
        out_dir: the run folder.
    """

    model: MTR
    history: list[dict[str, float]]
    losses: list[float]
    best_path: Path | None
    out_dir: Path


def _intention_points(
    out_dir: Path, train: AgentCentricDataset, model_config: MTRConfig, seed: int, group: ProcessGroup
) -> np.ndarray:
    path = out_dir / "intention_points.npy"
    if path.is_file():
        points = np.load(path)
        if points.shape[1] == model_config.num_intention_points:
            return points
    endpoints, types = train.endpoints()
    points = fit_intention_points(endpoints, types, model_config.num_intention_points, seed)
    if group.is_main:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, points)
    return points


def predict_batch(
    model: MTR, batch: dict[str, torch.Tensor], amp: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """``model.predict`` on a batch already on the model's device (bfloat16 autocast on CUDA when ``amp``).

    On the CPU the batch goes through the network ``CPU_PREDICT_SAMPLES`` samples at a time:
    samples are independent, and larger passes make activations that outgrow the caches and the
    reused heap (batches of 128 ran about 15 % slower than batches of 32 on two cores).

    Returns:
        trajectories (B, 6, T, 2) and probabilities (B, 6), focal frames.
    """
    device = batch["focal_type"].device
    n = batch["focal_type"].shape[0]
    if device.type != "cpu" or n <= CPU_PREDICT_SAMPLES:
        with _autocast(device, amp):
            return model.predict(batch)
    parts = [
        model.predict({k: v[i : i + CPU_PREDICT_SAMPLES] for k, v in batch.items()})
        for i in range(0, n, CPU_PREDICT_SAMPLES)
    ]
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


def evaluate_cache(
    model: MTR,
    dataset: AgentCentricDataset,
    *,
    batch_size: int = 256,
    device: torch.device | None = None,
    amp: bool = True,
    group: ProcessGroup = ProcessGroup(),
) -> dict[str, float]:
    """Mean minADE, minFDE and Brier-minFDE of ``model`` over a cache (sharded over processes).

    Returns:
        ``val_min_ade``, ``val_min_fde``, ``val_brier_min_fde`` (NaN when no agent has a future)
        and ``val_agents``.
    """
    device = device or next(model.parameters()).device
    was_training = model.training
    model.eval()
    sums = np.zeros(4)
    mine = np.arange(group.rank, len(dataset), group.world_size)  # each process scores its own slice
    batches = [mine[i : i + batch_size] for i in range(0, len(mine), batch_size)]
    with torch.no_grad():
        for batch in _loader(dataset, batches, 0, device):
            trajectories, probabilities = predict_batch(model, to_device(batch, device), amp)
            m = displacement_metrics(
                trajectories.float().cpu().numpy(),
                probabilities.float().cpu().numpy(),
                batch["future_xy"].numpy(),
                batch["future_valid"].numpy(),
            )
            use = m["has_future"]
            sums += [
                np.sum(m["min_ade"][use]),
                np.sum(m["min_fde"][use]),
                np.sum(m["brier_min_fde"][use]),
                use.sum(),
            ]
    model.train(was_training)
    total = group.all_sum(sums.tolist())
    n = total[3]
    mean = [v / n if n else math.nan for v in total[:3]]
    return {"val_min_ade": mean[0], "val_min_fde": mean[1], "val_brier_min_fde": mean[2], "val_agents": n}


def train_model(
    model_config: MTRConfig,
    train_config: TrainConfig,
    train_cache: str | os.PathLike[str],
    val_cache: str | os.PathLike[str] | None,
    out_dir: str | os.PathLike[str],
    *,
    progress: bool = True,
    resume: bool = True,
) -> TrainResult:
    """Train an MTR variant, resuming from ``out_dir/checkpoints/last.pt`` when present.

    Writes ``out_dir/intention_points.npy``, ``checkpoints/{last,best}.pt``, ``history.json`` and
    ``train_config.json`` (rank 0 only under DDP).

    Args:
        model_config: architecture and loss.
        train_config: optimisation.
        train_cache: agent-centric cache of the train split.
        val_cache: cache of the validation split (checkpoint selection); None trains without.
        out_dir: the run folder.
        progress: show a tqdm bar with the running loss (rank 0).
        resume: continue from ``last.pt`` if it exists.

    Returns:
        The trained model, the epoch history and the per-step losses.
    """
    out = Path(out_dir)
    group = init_process_group(train_config.device)
    device = group.device
    train_ds = AgentCentricDataset(train_cache)
    val_ds = AgentCentricDataset(val_cache) if val_cache is not None else None
    if model_config.uses_tmn and not train_ds.has_latent:
        raise ConfigError(
            f"variant {model_config.variant} needs context latents, but the cache "
            f"{train_cache} was built without them"
        )
    if len(train_ds) == 0:
        raise ConfigError(f"the train cache {train_cache} is empty")
    out.mkdir(parents=True, exist_ok=True)
    deterministic_before = torch.are_deterministic_algorithms_enabled()
    if device.type == "cpu":
        configure_cpu_allocator()
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        return _train(model_config, train_config, train_ds, val_ds, out, group, progress, resume)
    finally:
        torch.use_deterministic_algorithms(deterministic_before)


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with the run's lr and weight decay.

    The fused kernel updates all parameters in one pass (the per-tensor loop cost ~1 % of a CPU step).
    """
    return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)


def train_step(
    net: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    model_config: MTRConfig,
    cfg: TrainConfig,
) -> float:
    """One optimisation step: forward (autocast on CUDA), loss, backward, gradient clipping, AdamW.

    Args:
        net: the model, possibly wrapped in ``DistributedDataParallel``.
        optimizer: its optimizer.
        batch: a batch on the model's device.
        model_config: loss settings.
        cfg: ``amp`` and ``grad_clip_norm``.

    Returns:
        The batch's total loss.
    """
    device = batch["future_xy"].device
    with _autocast(device, cfg.amp):
        output = net(batch)
    loss = mtr_loss(output, batch, model_config)
    optimizer.zero_grad(set_to_none=True)
    loss.total.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip_norm)
    optimizer.step()
    return loss.parts["total"]


def _train(
    model_config: MTRConfig,
    cfg: TrainConfig,
    train_ds: AgentCentricDataset,
    val_ds: AgentCentricDataset | None,
    out: Path,
    group: ProcessGroup,
    progress: bool,
    resume: bool,
) -> TrainResult:
    device = group.device
    points = _intention_points(out, train_ds, model_config, cfg.intention_seed, group)
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank
    model = MTR(model_config, points).to(device)
    optimizer = make_optimizer(model, cfg)
    ckpt_dir = out / "checkpoints"
    last_path, best_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt"
    history: list[dict[str, float]] = []
    start_epoch, steps, best = 0, 0, math.inf
    if resume and last_path.is_file():
        state = torch.load(last_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["state_dict"])
        optimizer.load_state_dict(state["optimizer"])
        history = list(state["history"])
        start_epoch, steps, best = int(state["epoch"]) + 1, int(state["steps"]), float(state["best"])
    net: torch.nn.Module = model
    if group.distributed:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    if group.is_main:
        atomic_write_text(
            out / "train_config.json",
            json.dumps(
                {
                    "train": cfg.to_dict(),
                    "model": model_config.to_dict(),
                    "num_parameters": model.num_parameters(),
                    "world_size": group.world_size,
                    "train_samples": len(train_ds),
                },
                indent=1,
            ),
        )
    losses: list[float] = []
    stop = cfg.max_steps is not None and steps >= cfg.max_steps
    for epoch in range(start_epoch, cfg.epochs):
        if stop:
            break
        lr = cfg.lr_at(epoch)
        # Dropout draws from a stream fixed by (seed, rank, epoch), so a resumed run continues exactly.
        torch.manual_seed(int(np.random.SeedSequence([cfg.seed, group.rank, epoch]).generate_state(1)[0]))
        for param_group in optimizer.param_groups:
            param_group["lr"] = lr
        net.train()
        batches = IndexBatches(
            len(train_ds),
            cfg.batch_size,
            seed=cfg.seed,
            epoch=epoch,
            rank=group.rank,
            world_size=group.world_size,
        ).batches()
        bar = tqdm(
            total=len(batches),
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            leave=False,
            disable=not (progress and group.is_main),
            file=sys.stderr,
        )
        running, epoch_sum, epoch_n = math.nan, 0.0, 0
        epoch_start, epoch_cpu = time.perf_counter(), time.process_time()
        for batch in _loader(train_ds, batches, cfg.num_workers, device):
            value = train_step(net, optimizer, to_device(batch, device), model_config, cfg)
            losses.append(value)
            epoch_sum, epoch_n = epoch_sum + value, epoch_n + 1
            running = value if math.isnan(running) else 0.95 * running + 0.05 * value
            steps += 1
            bar.update(1)
            bar.set_postfix(loss=f"{running:.3f}", lr=f"{lr:.1e}")
            if cfg.max_steps is not None and steps >= cfg.max_steps:
                stop = True
                break
        bar.close()
        train_s, train_cpu_s = time.perf_counter() - epoch_start, time.process_time() - epoch_cpu
        total, count = group.all_sum([epoch_sum, epoch_n])
        record: dict[str, float] = {"epoch": epoch, "lr": lr, "loss": total / max(count, 1), "steps": steps}
        if val_ds is not None and len(val_ds):
            val_start = time.perf_counter()
            record.update(
                evaluate_cache(
                    model, val_ds, batch_size=cfg.eval_batch_size, device=device, amp=cfg.amp, group=group
                )
            )
            record["val_s"] = time.perf_counter() - val_start
        # Wall seconds of the epoch's optimisation steps (batch loading included) and of its
        # validation: throughput is steps * batch_size / train_s. CPU seconds of this process
        # (all its threads) over the steps: a measure that other jobs on the machine disturb less.
        record["train_s"] = train_s
        record["train_cpu_s"] = train_cpu_s
        history.append(record)
        metric = record.get("val_brier_min_fde", math.nan)
        improved = not math.isnan(metric) and metric < best
        if improved:
            best = metric
        if group.is_main:
            extra = {"epoch": epoch, "steps": steps, "best": best, "history": history}
            save_checkpoint(last_path, model, optimizer=optimizer.state_dict(), **extra)
            if improved:
                save_checkpoint(best_path, model, **extra)
            atomic_write_text(out / "history.json", json.dumps(history, indent=1))
        group.barrier()
    return TrainResult(
        model=model,
        history=history,
        losses=losses,
        best_path=best_path if best_path.is_file() else None,
        out_dir=out,
    )


# --------------------------------------------------------------------------------------------
# Inference
# --------------------------------------------------------------------------------------------


def predict_cache(
    model: MTR,
    dataset: AgentCentricDataset,
    *,
    batch_size: int = 256,
    device: str | torch.device | None = None,
    amp: bool = True,
    progress: bool = False,
) -> Predictions:
    """Six-mode forecasts of every sample of a cache, in the dataset's global frame.

    Returns:
        Predictions in cache order (``dataset.scenario_id``, ``dataset.track_id``).
    """
    device = torch.device(device) if device is not None else next(model.parameters()).device
    if device.type == "cpu":
        configure_cpu_allocator()
    model = model.to(device).eval()
    n = len(dataset)
    trajectories = np.zeros((n, NUM_MODES, model.config.future_steps, 2), dtype=np.float32)
    probabilities = np.zeros((n, NUM_MODES), dtype=np.float32)
    batches = IndexBatches(n, batch_size, shuffle=False).batches()
    with torch.no_grad():
        for batch in tqdm(
            _loader(dataset, batches, 0, device),
            total=len(batches),
            desc="predict",
            disable=not progress,
            leave=False,
            file=sys.stderr,
        ):
            idx = batch["index"].numpy()
            pose = batch["pose"].numpy()
            local_tensor, probs = predict_batch(model, to_device(batch, device), amp)
            local = local_tensor.float().cpu().numpy().astype(np.float64)
            trajectories[idx] = (
                to_global(local.reshape(len(idx), -1, 2), pose[:, :2], pose[:, 2])
                .reshape(local.shape)
                .astype(np.float32)
            )
            probabilities[idx] = probs.float().cpu().numpy()
    return Predictions(dataset.scenario_id, dataset.track_id, trajectories, probabilities)


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Train an MTR baseline on agent-centric caches (torchrun-able)."
    )
    parser.add_argument("--train-cache", required=True)
    parser.add_argument("--val-cache", default=None)
    parser.add_argument("--out", required=True)
    parser.add_argument("--model-config", default=None, help="JSON file of MTRConfig fields")
    parser.add_argument("--variant", default=None, help="overrides the config's variant")
    parser.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=TrainConfig.lr)
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m longcomp_bench.baselines.mtr.train``; returns the exit status.

    One process of a torchrun job.
    """
    args = _parse_args(argv)
    config = MTRConfig()
    if args.model_config:
        config = MTRConfig.from_dict(json.loads(Path(args.model_config).read_text()))
    if args.variant:
        config = config.with_variant(args.variant)
    train_config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        max_steps=args.max_steps,
        device=args.device,
    )
    result = train_model(
        config, train_config, args.train_cache, args.val_cache, args.out, progress=not args.no_progress
    )
    if int(os.environ.get("RANK", "0")) == 0:
        print(
            f"trained {config.variant} ({result.model.num_parameters()} parameters) for "
            f"{len(result.history)} epochs; checkpoints in {Path(args.out) / 'checkpoints'}"
        )
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":  # pragma: no cover - exercised through torchrun in the tests
    sys.exit(main())
