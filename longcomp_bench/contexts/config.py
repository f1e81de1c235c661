"""Configuration of the context discretization stage (algorithms.md section 4)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any, Final, Literal

from longcomp_bench.errors import ConfigError

AXES: Final = ("ego", "social")
SizePreset = Literal["auto", "full", "small"]
SIZE_PRESETS: Final = ("auto", "full", "small")

# Hidden widths near the paper's model sizes on full WOMD data: with its 346 ego and 1443 social
# input dimensions, (512, 128) gives about 0.49M ego parameters and (256, 128) about 0.81M social
# parameters (encoder + decoder).
FULL_EGO_HIDDEN: Final = (512, 128)
FULL_SOCIAL_HIDDEN: Final = (256, 128)
# Small-data widths: about 5x fewer parameters (about 0.1M ego, 0.19M social at the paper's input
# dimensions), so that a few thousand agents per type do not overfit.
SMALL_EGO_HIDDEN: Final = (128, 32)
SMALL_SOCIAL_HIDDEN: Final = (64, 32)


@dataclass(frozen=True)
class ContextConfig:
    """Everything that determines the fitted context model.

    Attributes:
        latent_dim: size of the autoencoder latent z (paper: 16).
        n_clusters: k for the DEC centres and the final k-means (paper: 11).
        dec_weight: gamma, weight of KL(P || Q) next to the MSE reconstruction loss.
        dec_alpha: degrees of freedom of the Student's t soft assignment.
        seed: seeds weight init, dropout, shuffling, held-out split and every k-means.
        size: ``full`` uses the paper-sized widths, ``small`` the small-data widths, ``auto``
            picks ``small`` for a (axis, type) fitted on fewer than ``small_data_agents`` agents.
        ego_hidden / social_hidden: hidden widths of the encoder (the decoder mirrors them)
            with ``size="full"``.
        small_ego_hidden / small_social_hidden: hidden widths with ``size="small"``.
        small_data_agents: the ``auto`` threshold on fitting agents per (axis, type).
        dropout: dropout probability after every hidden layer.
        learning_rate: Adam learning rate.
        weight_decay: Adam weight decay.
        batch_size: agents per optimisation step.
        pretrain_epochs: maximum epochs of MSE-only pretraining.
        dec_epochs: maximum epochs of MSE + gamma KL training.
        patience: epochs without held-out improvement before early stopping.
        min_delta: relative improvement of the held-out loss that counts as progress.
        target_update_steps: the DEC target P is recomputed at every epoch start and every this
            many steps within an epoch.
        val_fraction: share of the fitting set held out for early stopping and silhouettes.
        min_agents_per_cluster: a type with fewer than ``n_clusters * min_agents_per_cluster``
            fitting agents gets the PCA + k-means fallback instead of an autoencoder.
        kmeans_n_init: k-means restarts (sklearn ``n_init``), at least 10.
        std_floor: smallest standard deviation used when standardizing a column.
        silhouette_max_samples: held-out silhouettes are computed on at most this many agents.
        num_threads: torch intra-op threads while fitting; fixed so results repeat exactly.
        block_size: agents per block when encoding, bounding memory.
    """

    latent_dim: int = 16
    n_clusters: int = 11
    dec_weight: float = 0.1
    dec_alpha: float = 1.0
    seed: int = 0
    size: SizePreset = "auto"
    ego_hidden: tuple[int, ...] = FULL_EGO_HIDDEN
    social_hidden: tuple[int, ...] = FULL_SOCIAL_HIDDEN
    small_ego_hidden: tuple[int, ...] = SMALL_EGO_HIDDEN
    small_social_hidden: tuple[int, ...] = SMALL_SOCIAL_HIDDEN
    small_data_agents: int = 20_000
    dropout: float = 0.1
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 256
    pretrain_epochs: int = 100
    dec_epochs: int = 50
    patience: int = 8
    min_delta: float = 1e-4
    target_update_steps: int = 200
    val_fraction: float = 0.1
    min_agents_per_cluster: int = 10
    kmeans_n_init: int = 10
    std_floor: float = 1e-6
    silhouette_max_samples: int = 10_000
    num_threads: int = 1
    block_size: int = 65_536

    def __post_init__(self) -> None:
        positive = ("latent_dim", "n_clusters", "batch_size", "target_update_steps", "min_agents_per_cluster",
                    "silhouette_max_samples", "num_threads", "block_size", "small_data_agents", "patience")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"ContextConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("pretrain_epochs", "dec_epochs"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ContextConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.kmeans_n_init < 10:
            raise ConfigError(f"ContextConfig.kmeans_n_init must be >= 10, got {self.kmeans_n_init}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"ContextConfig.val_fraction must be in (0, 1), got {self.val_fraction}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"ContextConfig.dropout must be in [0, 1), got {self.dropout}")
        if self.dec_weight < 0 or self.dec_alpha <= 0 or self.learning_rate <= 0 or self.std_floor <= 0:
            raise ConfigError("ContextConfig.dec_weight must be >= 0 and dec_alpha, learning_rate, "
                              "std_floor > 0")
        if self.size not in SIZE_PRESETS:
            raise ConfigError(f"ContextConfig.size must be one of {SIZE_PRESETS}, got {self.size!r}")
        for name in ("ego_hidden", "social_hidden", "small_ego_hidden", "small_social_hidden"):
            widths = getattr(self, name)
            if not isinstance(widths, tuple) or not all(isinstance(w, int) and w >= 1 for w in widths):
                raise ConfigError(f"ContextConfig.{name} must be a tuple of positive ints, got {widths!r}")

    @property
    def fallback_threshold(self) -> int:
        """Fewest fitting agents of a type that still get an autoencoder."""
        return self.n_clusters * self.min_agents_per_cluster

    def hidden_for(self, axis: str, n_fit: int) -> tuple[int, ...]:
        """Hidden widths of the autoencoder of ``axis`` fitted on ``n_fit`` agents."""
        small = self.size == "small" or (self.size == "auto" and n_fit < self.small_data_agents)
        if axis == "ego":
            return self.small_ego_hidden if small else self.ego_hidden
        return self.small_social_hidden if small else self.social_hidden

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ContextConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown ContextConfig fields: {unknown}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)
