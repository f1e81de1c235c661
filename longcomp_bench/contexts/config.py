"""Configuration of the context discretization stage (``docs/contexts.md``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError

AXES: Final = ("ego", "social")
SizePreset = Literal["auto", "full", "small"]
SIZE_PRESETS: Final = ("auto", "full", "small")
DecInit = Literal["kmeans", "anchor"]
DEC_INITS: Final = ("kmeans", "anchor")

# Parameter budgets (encoder + decoder) of the paper's autoencoders on full WOMD data.
FULL_EGO_PARAMETERS: Final = 500_000
FULL_SOCIAL_PARAMETERS: Final = 800_000
# Small-data budgets, 5x smaller, so that a few thousand agents per type do not overfit.
SMALL_EGO_PARAMETERS: Final = 100_000
SMALL_SOCIAL_PARAMETERS: Final = 160_000
HIDDEN_STEP: Final = 16  # hidden widths are multiples of this
HIDDEN_RATIO: Final = 4  # the second hidden layer is this many times narrower than the first


def autoencoder_parameters(input_dim: int, hidden: tuple[int, ...], latent_dim: int) -> int:
    """Trainable parameters of ``MLPAutoencoder(input_dim, hidden, latent_dim)``.

    Linear weights and biases of encoder and decoder, plus the LayerNorm gain and bias of every
    hidden layer.
    """

    def mlp(widths: list[int]) -> int:
        linear = sum(a * b + b for a, b in zip(widths[:-1], widths[1:]))
        return linear + 2 * sum(widths[1:-1])

    return mlp([input_dim, *hidden, latent_dim]) + mlp([latent_dim, *reversed(hidden), input_dim])


def widths_for_parameters(input_dim: int, latent_dim: int, budget: int) -> tuple[int, int]:
    """Hidden widths ``(h, h / 4)`` whose autoencoder has the parameter count closest to ``budget``.

    ``h`` is a multiple of 16, at least 32; the second width is at least the latent size.
    """

    def widths(h: int) -> tuple[int, int]:
        return h, max(latent_dim, h // HIDDEN_RATIO)

    best, best_gap = widths(2 * HIDDEN_STEP), None
    h = 2 * HIDDEN_STEP
    while True:
        count = autoencoder_parameters(input_dim, widths(h), latent_dim)
        gap = abs(count - budget)
        if best_gap is None or gap < best_gap:
            best, best_gap = widths(h), gap
        if count > budget:
            return best
        h += HIDDEN_STEP


@dataclass(frozen=True)
class ContextConfig(ConfigBase):
    """Everything that determines the fitted context model.

    Attributes:
        latent_dim: size of the autoencoder latent z (paper: 16).
        n_clusters: k for the DEC centres and the final k-means (paper: 11).
        dec_weight: gamma, weight of KL(P || Q) next to the MSE reconstruction loss.
        dec_alpha: degrees of freedom of the Student's t soft assignment.
        seed: seeds weight init, dropout, shuffling, held-out split and every k-means.
        size: ``full`` sizes each autoencoder to the paper's parameter budget, ``small`` to the
            small-data budget, ``auto`` picks ``small`` for an (axis, type) fitted on fewer than
            ``small_data_agents`` agents.
        ego_parameters / social_parameters: parameter budgets with ``size="full"`` (paper: about
            500k ego and 800k social); the encoder's hidden widths ``(h, h / 4)`` are chosen for
            the schema's input width so that encoder + decoder come closest to the budget.
        small_ego_parameters / small_social_parameters: budgets with ``size="small"``.
        ego_hidden / social_hidden: explicit encoder hidden widths (the decoder mirrors them);
            when non-empty they replace the budget for every size.
        small_data_agents: the ``auto`` threshold on fitting agents per (axis, type).
        dropout: dropout probability after every hidden layer.
        learning_rate: Adam learning rate.
        weight_decay: Adam weight decay.
        batch_size: agents per optimisation step.
        pretrain_epochs: maximum epochs of MSE-only pretraining.
        dec_epochs: maximum epochs of MSE + gamma KL training.
        patience: pretraining epochs without held-out improvement before early stopping.
        min_delta: relative improvement of the held-out MSE that counts as progress.
        dec_tol: the DEC phase stops once fewer than this share of held-out agents change
            their most likely cluster over an epoch (IDEC's tolerance).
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
        n_fits: independent seeded fits per space; the one whose labels agree most with the
            others (highest mean adjusted Rand index on the fitting rows) is kept, and the
            agreement between the fits is reported as the space's stability. 1 = one fit (the
            paper's procedure, and longcomp-synth v1's). See ``docs/contexts.md`` (Stability).
        stability_bootstraps: further fits on bootstrap resamples of the fitting rows, for the
            report only: their labels' agreement with the kept fit's.
        max_fit_agents: fit each space on a seeded uniform sample of at most this many of the
            type's fitting agents (0 = all); every agent is still labelled. The paper fits on
            about 20% of WOMD.
        dec_init: how the DEC centres and the final k-means start: ``kmeans`` (restarts on the
            pretrained latent, the paper's procedure and v1's) or ``anchor`` (the default; from the clusters of a
            deterministic k-means on the first principal components of the fitting rows, mapped
            into the latent; less dependent on the training seed).
    """

    latent_dim: int = 16
    n_clusters: int = 11
    dec_weight: float = 0.1
    dec_alpha: float = 1.0
    seed: int = 0
    size: SizePreset = "auto"
    ego_parameters: int = FULL_EGO_PARAMETERS
    social_parameters: int = FULL_SOCIAL_PARAMETERS
    small_ego_parameters: int = SMALL_EGO_PARAMETERS
    small_social_parameters: int = SMALL_SOCIAL_PARAMETERS
    ego_hidden: tuple[int, ...] = ()
    social_hidden: tuple[int, ...] = ()
    small_data_agents: int = 20_000
    dropout: float = 0.1
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 256
    pretrain_epochs: int = 100
    dec_epochs: int = 50
    patience: int = 8
    min_delta: float = 1e-4
    dec_tol: float = 0.001
    target_update_steps: int = 200
    val_fraction: float = 0.1
    min_agents_per_cluster: int = 10
    kmeans_n_init: int = 10
    std_floor: float = 1e-6
    silhouette_max_samples: int = 10_000
    num_threads: int = 1
    block_size: int = 65_536
    n_fits: int = 3
    stability_bootstraps: int = 0
    max_fit_agents: int = 0
    dec_init: DecInit = "anchor"

    def __post_init__(self) -> None:
        positive = (
            "latent_dim",
            "n_clusters",
            "batch_size",
            "target_update_steps",
            "min_agents_per_cluster",
            "silhouette_max_samples",
            "num_threads",
            "block_size",
            "small_data_agents",
            "patience",
            "ego_parameters",
            "social_parameters",
            "small_ego_parameters",
            "small_social_parameters",
            "n_fits",
        )
        for name in ("stability_bootstraps", "max_fit_agents"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ContextConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.dec_init not in DEC_INITS:
            raise ConfigError(f"ContextConfig.dec_init must be one of {DEC_INITS}, got {self.dec_init!r}")
        if 0 < self.max_fit_agents < self.fallback_threshold:
            raise ConfigError(
                f"ContextConfig.max_fit_agents must be 0 or >= {self.fallback_threshold} "
                f"(k x min_agents_per_cluster), got {self.max_fit_agents}"
            )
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
        if not 0.0 <= self.dec_tol < 1.0:
            raise ConfigError(f"ContextConfig.dec_tol must be in [0, 1), got {self.dec_tol}")
        if self.dec_weight < 0 or self.dec_alpha <= 0 or self.learning_rate <= 0 or self.std_floor <= 0:
            raise ConfigError(
                "ContextConfig.dec_weight must be >= 0 and dec_alpha, learning_rate, std_floor > 0"
            )
        if self.size not in SIZE_PRESETS:
            raise ConfigError(f"ContextConfig.size must be one of {SIZE_PRESETS}, got {self.size!r}")
        for name in ("ego_hidden", "social_hidden"):
            widths = getattr(self, name)
            if not isinstance(widths, tuple) or not all(isinstance(w, int) and w >= 1 for w in widths):
                raise ConfigError(f"ContextConfig.{name} must be a tuple of positive ints, got {widths!r}")

    @property
    def fallback_threshold(self) -> int:
        """Fewest fitting agents of a type that still get an autoencoder."""
        return self.n_clusters * self.min_agents_per_cluster

    def hidden_for(self, axis: str, n_fit: int, input_dim: int) -> tuple[int, ...]:
        """Encoder hidden widths of the ``axis`` autoencoder with ``input_dim`` inputs, fitted on ``n_fit`` agents."""
        explicit = self.ego_hidden if axis == "ego" else self.social_hidden
        if explicit:
            return explicit
        small = self.size == "small" or (self.size == "auto" and n_fit < self.small_data_agents)
        if axis == "ego":
            budget = self.small_ego_parameters if small else self.ego_parameters
        else:
            budget = self.small_social_parameters if small else self.social_parameters
        return widths_for_parameters(input_dim, self.latent_dim, budget)
