"""MLP autoencoder and its two-phase DEC training (pretrain MSE, then MSE + gamma KL(P || Q)).

Training is seeded and deterministic on CPU: weights, dropout and shuffling draw from seeded
generators, torch runs with deterministic algorithms and a fixed number of threads, and the
caller's torch random state is restored afterwards.
"""

from __future__ import annotations

import contextlib
import copy
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import torch
from sklearn.cluster import KMeans
from torch import Tensor, nn

from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.contexts.dec import ClusteringLayer, kl_divergence, target_distribution
from longcomp_bench.typing import Float32Array, Float64Array, FloatArray, Int64Array, IntArray

ENCODE_BLOCK_ROWS: Final = 8192  # rows per float64 encoder call, bounding memory


def derive_seed(seed: int, key: str) -> int:
    """A 32-bit seed for one (axis, type) model, stable across runs and Python versions."""
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(zlib.crc32(key.encode("utf-8")),))
    return int(sequence.generate_state(1, dtype=np.uint32)[0])


@contextlib.contextmanager
def fixed_threads(num_threads: int) -> Iterator[None]:
    """Run torch with ``num_threads`` intra-op threads inside the block, then restore the count.

    The thread count matters: a float reduction split over a different number of threads can
    round differently, so latents are computed with a fixed count.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def deterministic_torch(seed: int, num_threads: int) -> Iterator[None]:
    """Seed torch, fix its thread count and force deterministic kernels inside the block.

    The caller's torch random state and settings are restored on exit.
    """
    previous_deterministic = torch.are_deterministic_algorithms_enabled()
    with torch.random.fork_rng(devices=[]), fixed_threads(num_threads):
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True)
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(previous_deterministic)


def _mlp(widths: Sequence[int], dropout: float) -> nn.Sequential:
    """Linear layers through ``widths``; LayerNorm, ReLU and dropout after every hidden layer."""
    layers: list[nn.Module] = []
    for i, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(w_in, w_out))
        if i < len(widths) - 2:
            layers.extend([nn.LayerNorm(w_out), nn.ReLU(), nn.Dropout(dropout)])
    return nn.Sequential(*layers)


class MLPAutoencoder(nn.Module):
    """Encoder ``input_dim -> hidden... -> latent_dim`` and the mirrored decoder.

    Args:
        input_dim: D, width of the standardized feature vector.
        hidden: encoder hidden widths, e.g. ``(512, 128)``; the decoder uses them reversed.
        latent_dim: L, width of z.
        dropout: dropout probability on hidden layers.
    """

    def __init__(self, input_dim: int, hidden: Sequence[int], latent_dim: int, dropout: float) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.hidden = tuple(hidden)
        self.latent_dim = latent_dim
        self.encoder = _mlp([input_dim, *hidden, latent_dim], dropout)
        self.decoder: nn.Sequential | None = _mlp([latent_dim, *reversed(hidden), input_dim], dropout)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(B, D) standardized features -> ((B, L) latent z, (B, D) reconstruction)."""
        if self.decoder is None:
            raise RuntimeError(
                "this autoencoder was loaded without its decoder (a labelling-only model); "
                "it can encode but not reconstruct"
            )
        z = self.encoder(x)
        return z, self.decoder(z)

    def drop_decoder(self) -> None:
        """Discard the decoder: a labelling-only model, as shipped with a frozen benchmark."""
        self.decoder = None

    @property
    def has_decoder(self) -> bool:
        """Whether the decoder is kept (a labelling-only model ships without it)."""
        return self.decoder is not None

    def num_parameters(self) -> int:
        """Trainable parameters of the encoder and, when present, the decoder."""
        return sum(p.numel() for p in self.parameters())

    @torch.no_grad()
    def encode_array(self, x: FloatArray, block_rows: int = ENCODE_BLOCK_ROWS) -> Float64Array:
        """(N, D) standardized features -> (N, L) float64 latents, in eval mode.

        The encoder is evaluated in float64 on a float64 copy of its weights, ``block_rows``
        rows at a time. Training runs in float32, but the latents that k-means clusters and that
        labels are read from are computed in double precision: matrix kernels round differently
        on other CPUs (vector width, blocking by row count), and in float64 those differences are
        about 1e-16 relative, far below any agent's distance to a cluster border, so a fitted
        model labels the same features the same way on any machine and in any batch.
        See ``docs/contexts.md`` (Determinism and portability).
        """
        was_training = self.training
        encoder = copy.deepcopy(self.encoder).double().eval()
        n = x.shape[0]
        out = np.empty((n, self.latent_dim), dtype=np.float64)
        for start in range(0, n, block_rows):
            block = torch.from_numpy(np.ascontiguousarray(x[start : start + block_rows], dtype=np.float64))
            out[start : start + block_rows] = encoder(block).numpy()
        self.train(was_training)
        return out


@dataclass
class TrainingHistory:
    """What happened while fitting one autoencoder (saved in the model report)."""

    pretrain_epochs: int = 0
    pretrain_best_val_mse: float = float("nan")
    dec_epochs: int = 0
    dec_converged: bool = False
    dec_val_mse: float = float("nan")
    target_refreshes: int = 0
    pretrain_val_mse: list[float] = field(default_factory=list)
    dec_val_loss: list[float] = field(default_factory=list)
    dec_label_change: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """The training report as JSON-ready values."""
        return {
            "pretrain_epochs": self.pretrain_epochs,
            "pretrain_best_val_mse": self.pretrain_best_val_mse,
            "dec_epochs": self.dec_epochs,
            "dec_converged": self.dec_converged,
            "dec_val_mse": self.dec_val_mse,
            "dec_final_label_change": self.dec_label_change[-1] if self.dec_label_change else float("nan"),
            "target_refreshes": self.target_refreshes,
        }


class _EarlyStopper:
    """Keeps the best state seen on the held-out loss and says when to stop."""

    def __init__(self, patience: int, min_delta: float) -> None:
        self.patience = patience
        self.min_delta = min_delta
        self.best = float("inf")
        self.best_state: dict[str, Any] | None = None
        self.stale = 0

    def update(self, loss: float, modules: Sequence[nn.Module]) -> bool:
        """Record ``loss``; True when training should stop."""
        threshold = self.best - self.min_delta * abs(self.best) if np.isfinite(self.best) else np.inf
        if loss < threshold:
            self.best = loss
            self.best_state = {str(i): copy.deepcopy(m.state_dict()) for i, m in enumerate(modules)}
            self.stale = 0
        else:
            self.stale += 1
        return self.stale >= self.patience

    def restore(self, modules: Sequence[nn.Module]) -> None:
        if self.best_state is not None:
            for i, m in enumerate(modules):
                m.load_state_dict(self.best_state[str(i)])


def _batches(n: int, batch_size: int, generator: torch.Generator) -> Iterator[Tensor]:
    order = torch.randperm(n, generator=generator)
    for start in range(0, n, batch_size):
        yield order[start : start + batch_size]


@torch.no_grad()
def _held_out_losses(
    model: MLPAutoencoder, clustering: ClusteringLayer | None, x: Tensor, dec_weight: float, block_size: int
) -> tuple[float, float]:
    """(mean MSE, MSE + gamma KL(P || Q) with P sharpened from the held-out Q itself)."""
    model.eval()
    sq_err = 0.0
    latents = []
    for start in range(0, x.shape[0], block_size):
        z, recon = model(x[start : start + block_size])
        sq_err += float((recon - x[start : start + block_size]).pow(2).sum())
        latents.append(z)
    mse = sq_err / x.numel()
    if clustering is None:
        return mse, mse
    q = clustering(torch.cat(latents))
    return mse, mse + dec_weight * float(kl_divergence(target_distribution(q), q))


@torch.no_grad()
def _soft_assignments(
    model: MLPAutoencoder, clustering: ClusteringLayer, x: Tensor, block_size: int
) -> Tensor:
    model.eval()
    return torch.cat(
        [clustering(model.encoder(x[s : s + block_size])) for s in range(0, x.shape[0], block_size)]
    )


def kmeans_centres(
    z: Float64Array | Float32Array, n_clusters: int, seed: int, n_init: int, anchor: IntArray | None = None
) -> Float64Array:
    """(K, L) k-means centres of latents ``z`` (N, L); sklearn Lloyd.

    Without ``anchor``: ``n_init`` restarts from a fixed seed. With ``anchor`` (N,) cluster ids in
    ``[0, K)``: one Lloyd run started from the mean latent of each anchor cluster, so the result is
    the k-means optimum nearest to that partition (see ``anchor_partition``).
    """
    z64 = np.asarray(z, dtype=np.float64)
    if anchor is None:
        km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed, algorithm="lloyd")
    else:
        counts = np.bincount(anchor, minlength=n_clusters)[:, None]
        sums = np.zeros((n_clusters, z64.shape[1]))
        np.add.at(sums, anchor, z64)
        start = sums / np.maximum(counts, 1)
        km = KMeans(n_clusters=n_clusters, init=start, n_init=1, random_state=seed, algorithm="lloyd")
    km.fit(z64)
    return km.cluster_centers_.astype(np.float64)


def anchor_partition(x: FloatArray, n_clusters: int, n_components: int, seed: int, n_init: int) -> Int64Array:
    """(N,) a deterministic reference partition of standardized rows ``x`` (N, D).

    k-means with ``n_init`` restarts on their first ``n_components`` principal components (float64 SVD).

    It does not depend on any network, so fits with different seeds start their clustering
    from the same partition (``ContextConfig.dec_init = "anchor"``).
    """
    x64 = np.asarray(x, dtype=np.float64)
    centred = x64 - x64.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    scores = centred @ vt[:n_components].T
    km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed, algorithm="lloyd").fit(scores)
    return km.labels_.astype(np.int64)


def train_dec_autoencoder(
    x_train: Float32Array,
    x_val: Float32Array,
    hidden: Sequence[int],
    config: ContextConfig,
    seed: int,
    anchor: IntArray | None = None,
) -> tuple[MLPAutoencoder, TrainingHistory]:
    """Fit one autoencoder: MSE pretraining, k-means init of the DEC centres, MSE + gamma KL.

    Pretraining stops early when the held-out MSE has not improved for ``config.patience``
    epochs and keeps the best held-out state. The DEC phase (IDEC's stopping rule, measured on
    the held-out rows) stops once fewer than ``config.dec_tol`` of the held-out agents change
    their most likely cluster over an epoch, or after ``config.dec_epochs`` epochs.

    Args:
        x_train: (N, D) standardized training rows, N >= ``config.n_clusters``.
        x_val: (M, D) standardized held-out rows, M >= 1.
        hidden: encoder hidden widths.
        config: the stage configuration (latent size, k, gamma, epochs, ...).
        seed: seed of this model (``derive_seed``).
        anchor: (N,) reference cluster of every training row; when given, the DEC centres start
            from its clusters' mean latents instead of k-means restarts (``kmeans_centres``).

    Returns:
        The trained model in eval mode and its training history.
    """
    history = TrainingHistory()
    with deterministic_torch(seed, config.num_threads):
        model = MLPAutoencoder(x_train.shape[1], hidden, config.latent_dim, config.dropout)
        generator = torch.Generator().manual_seed(seed)
        xt = torch.from_numpy(np.ascontiguousarray(x_train, dtype=np.float32))
        xv = torch.from_numpy(np.ascontiguousarray(x_val, dtype=np.float32))

        optimizer = torch.optim.Adam(
            model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
        )
        stopper = _EarlyStopper(config.patience, config.min_delta)
        for _ in range(config.pretrain_epochs):
            model.train()
            for idx in _batches(xt.shape[0], config.batch_size, generator):
                _, recon = model(xt[idx])
                loss = (recon - xt[idx]).pow(2).mean()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
            val_mse, _ = _held_out_losses(model, None, xv, config.dec_weight, config.block_size)
            history.pretrain_epochs += 1
            history.pretrain_val_mse.append(val_mse)
            if stopper.update(val_mse, [model]):
                break
        stopper.restore([model])
        history.pretrain_best_val_mse = stopper.best

        clustering = ClusteringLayer(config.n_clusters, config.latent_dim, config.dec_alpha)
        centres = kmeans_centres(
            model.encode_array(x_train), config.n_clusters, seed, config.kmeans_n_init, anchor
        )
        with torch.no_grad():
            clustering.centres.copy_(torch.from_numpy(centres.astype(np.float32)))

        optimizer = torch.optim.Adam(
            [*model.parameters(), *clustering.parameters()],
            lr=config.learning_rate,
            weight_decay=config.weight_decay,
        )
        held_out_labels = _soft_assignments(model, clustering, xv, config.block_size).argmax(dim=1)
        for _ in range(config.dec_epochs):
            step = 0
            target = target_distribution(_soft_assignments(model, clustering, xt, config.block_size))
            history.target_refreshes += 1
            for idx in _batches(xt.shape[0], config.batch_size, generator):
                if step and step % config.target_update_steps == 0:
                    target = target_distribution(_soft_assignments(model, clustering, xt, config.block_size))
                    history.target_refreshes += 1
                model.train()
                z, recon = model(xt[idx])
                loss = (recon - xt[idx]).pow(2).mean() + config.dec_weight * kl_divergence(
                    target[idx], clustering(z)
                )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                step += 1
            _, val_loss = _held_out_losses(model, clustering, xv, config.dec_weight, config.block_size)
            labels = _soft_assignments(model, clustering, xv, config.block_size).argmax(dim=1)
            changed = float((labels != held_out_labels).double().mean())
            held_out_labels = labels
            history.dec_epochs += 1
            history.dec_val_loss.append(val_loss)
            history.dec_label_change.append(changed)
            if changed < config.dec_tol:
                history.dec_converged = True
                break
        history.dec_val_mse, _ = _held_out_losses(model, clustering, xv, config.dec_weight, config.block_size)
        model.eval()
    return model, history
