"""MTR (Motion Transformer) scaled to about 2.5M parameters, with the paper's generalization modules.

Architecture (after Shi et al., MTR, and its public code; ``docs/baselines.md``, "MTR"):

* PointNet polyline encoders: agents' 11-step histories (width 256, 3 layers, as MTR) and map pieces
  (width 64, 5 layers, 3 of them before the pooled-context concatenation) -> tokens of width 96.
* Transformer encoder over all tokens with local attention: each token attends to its 16 nearest
  valid tokens (agent: last valid position; map piece: centre), with sine position embeddings
  added to queries and keys; 4 post-norm layers, width 96, 2 heads, feed-forward 384.
* The focal agent's token is the bottleneck ``h``; ``mtr_tmn``/``mtr_both`` refine it to ``h'``
  (``TMNRefiner``), ``mtr_aux``/``mtr_both`` regress its Kalman difficulty (``AuxDifficultyHead``).
* Motion decoder: 64 queries per object type, placed at the type's intention points (k-means of
  train-split endpoints, a buffer saved with the weights). Each of 4 layers runs an agent decoder
  layer (query self-attention, cross-attention to agent tokens, feed-forward) and a map decoder
  layer (the same over map tokens, its query position being the previous layer's predicted
  endpoint), fuses ``[h', agent result, map result]`` with an MLP and predicts, per query, a
  Gaussian-mixture component per step ``(mu_x, mu_y, log sigma_x, log sigma_y, rho)``, a velocity
  per step and a score.
* Inference: scores -> softmax, endpoint NMS (2.5 m) to 6 modes, probabilities renormalised.

Our departures, recorded in the docs: LayerNorm instead of BatchNorm in the PointNets (keeps a
sample's output independent of its batch), full map cross-attention in the decoder instead of
MTR's dynamic collection of nearby polylines, no dense future prediction of other agents (the
cache holds the focal agent's future only), query contents that start from (and heads that read)
the intention embeddings, and heads that predict residuals over a straight path to the intention
point.

The same maths is computed in cheaper forms (docs, "How it is computed"; each tested against the
plain form): the local attention as per-sample masked dense attention, the concatenations after
pooling and in the fusion MLP as split products, and the regression heads only where their output
is used (every query's endpoint, the positive query's trajectory, the six modes NMS keeps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Final, cast

import numpy as np
import torch
from torch import nn

from longcomp_bench.baselines.aux_head import AuxConfig, AuxDifficultyHead, masked_mse
from longcomp_bench.baselines.common import DT, NUM_MODES, T_FUT
from longcomp_bench.baselines.mtr.data import (
    AGENT_ACCELERATION,
    AGENT_FEATURE_DIM,
    AGENT_POSITION,
    AGENT_SIZE,
    AGENT_VELOCITY,
    LATENT_DIM,
    MAP_FEATURE_DIM,
    MAP_POSITION,
    map_point_features,
)
from longcomp_bench.baselines.mtr.layers import (
    Dropout,
    MultiheadAttention,
    attention,
    mask_bias,
    merge_heads,
    split_heads,
)
from longcomp_bench.baselines.names import VARIANTS
from longcomp_bench.baselines.tmn import TMNConfig, TMNRefiner, count_parameters
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError
from longcomp_bench.io.scenario import FOCAL_TYPES
from longcomp_bench.typing import Float32Array, FloatArray, IntArray

TARGET_PARAMETERS: Final = 2_500_000  # the paper's model size, within 10 %
_GMM_DIM: Final = 7  # mu_x, mu_y, log sigma_x, log sigma_y, rho, v_x, v_y per step
POINTNET_BLOCK_ELEMENTS: Final = 1 << 19  # per-point activation elements per PointNet block (2 MB in float32)
# Fixed per-channel input scales (our choice). MTR's encoders normalise every channel over the
# batch (BatchNorm); ours normalise each point over its channels (LayerNorm), where raw metres
# (positions up to ~150 m) would swamp velocities, sizes and one-hots. Dividing positions by 10 m,
# velocities and accelerations by 5 and sizes by 2 puts every channel near unit range.
POSITION_SCALE_M: Final = 10.0
KINEMATIC_SCALE: Final = 5.0
SIZE_SCALE_M: Final = 2.0


def agent_input_scale() -> torch.Tensor:
    """(AGENT_FEATURE_DIM,) multipliers of the agent features (see ``agent_features``)."""
    scale = torch.ones(AGENT_FEATURE_DIM)
    scale[AGENT_POSITION] = 1 / POSITION_SCALE_M
    scale[AGENT_VELOCITY] = scale[AGENT_ACCELERATION] = 1 / KINEMATIC_SCALE
    scale[AGENT_SIZE] = 1 / SIZE_SCALE_M
    return scale


def map_input_scale() -> torch.Tensor:
    """(MAP_FEATURE_DIM,) multipliers of the map point features (see ``map_point_features``)."""
    scale = torch.ones(MAP_FEATURE_DIM)
    scale[MAP_POSITION] = 1 / POSITION_SCALE_M
    return scale


@dataclass(frozen=True)
class MTRConfig(ConfigBase):
    """Hyper-parameters of the model and its loss (defaults: the ~2.5M configuration).

    Attributes:
        variant: ``mtr``, ``mtr_tmn``, ``mtr_aux`` or ``mtr_both``.
        d_model: encoder and decoder width.
        num_heads: attention heads.
        num_encoder_layers / num_decoder_layers: transformer depths.
        encoder_ffn_dim / decoder_ffn_dim: feed-forward widths (4 x d_model, as MTR).
        num_attention_neighbors: k of the encoder's local attention (MTR: 16).
        agent_hidden / agent_layers / agent_pre_layers: agent PointNet (MTR: 256, 3, 1).
        map_hidden / map_layers / map_pre_layers: map PointNet (MTR: 64, 5, 3).
        head_hidden: width of the per-layer regression and score heads.
        num_intention_points: queries per object type.
        future_steps: predicted steps (80 = 8 s).
        dropout: transformer dropout.
        nms_dist_m: endpoint distance under which NMS suppresses a mode, metres.
        score_prior_scale_m: initial length scale of the kinematic score prior (see
            ``MTR.score_prior``), metres; None switches the prior off (MTR's scores).
        log_std_range: clamp of the predicted log sigma (MTR: log 0.2 .. 5).
        rho_limit: clamp of the predicted correlation.
        loss_weight_reg / loss_weight_vel / loss_weight_cls: MTR's loss weights (1, 0.5, 1).
        tmn: the refinement's shape (used by ``mtr_tmn`` and ``mtr_both``).
        aux: the auxiliary head's settings (used by ``mtr_aux`` and ``mtr_both``).
    """

    variant: str = "mtr"
    d_model: int = 96
    num_heads: int = 2
    num_encoder_layers: int = 4
    num_decoder_layers: int = 4
    encoder_ffn_dim: int = 384
    decoder_ffn_dim: int = 384
    num_attention_neighbors: int = 16
    agent_hidden: int = 256
    agent_layers: int = 3
    agent_pre_layers: int = 1
    map_hidden: int = 64
    map_layers: int = 5
    map_pre_layers: int = 3
    head_hidden: int = 96
    num_intention_points: int = 64
    future_steps: int = T_FUT
    dropout: float = 0.1
    nms_dist_m: float = 2.5
    score_prior_scale_m: float | None = 10.0
    log_std_range: tuple[float, float] = (-1.609, 5.0)
    rho_limit: float = 0.5
    loss_weight_reg: float = 1.0
    loss_weight_vel: float = 0.5
    loss_weight_cls: float = 1.0
    tmn: TMNConfig = field(default_factory=TMNConfig)
    aux: AuxConfig = field(default_factory=AuxConfig)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(
                f"unknown model variant {self.variant!r}; expected one of {', '.join(VARIANTS)}"
            )
        if self.d_model % self.num_heads:
            raise ConfigError(f"d_model {self.d_model} is not divisible by {self.num_heads} heads")
        if self.num_intention_points < NUM_MODES:
            raise ConfigError(f"need at least {NUM_MODES} intention points, got {self.num_intention_points}")
        if self.tmn.latent_dim != LATENT_DIM:
            raise ConfigError(
                f"TMN latent_dim must be {LATENT_DIM} ([z_e', z_s']), got {self.tmn.latent_dim}"
            )

    @property
    def uses_tmn(self) -> bool:
        """Whether the variant refines h with the TMN-inspired gating."""
        return self.variant in ("mtr_tmn", "mtr_both")

    @property
    def uses_aux(self) -> bool:
        """Whether the variant trains the auxiliary difficulty head."""
        return self.variant in ("mtr_aux", "mtr_both")

    def with_variant(self, variant: str) -> MTRConfig:
        """A copy of this configuration for another variant (``mtr``, ``mtr_tmn``, ``mtr_aux``, ``mtr_both``)."""
        return replace(self, variant=variant)

    @classmethod
    def tiny(cls, variant: str = "mtr", **overrides: Any) -> MTRConfig:
        """A small configuration for tests and quick CPU checks (same architecture, narrow and shallow)."""
        base: dict[str, Any] = dict(
            variant=variant,
            d_model=32,
            num_heads=2,
            num_encoder_layers=1,
            num_decoder_layers=2,
            encoder_ffn_dim=64,
            decoder_ffn_dim=64,
            num_attention_neighbors=8,
            agent_hidden=32,
            map_hidden=16,
            head_hidden=32,
            num_intention_points=16,
            dropout=0.0,
            tmn=TMNConfig(module_dim=8, gate_hidden=16),
        )
        base.update(overrides)
        return cls(**base)


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


def mlp(dims: list[int], *, norm: bool = True, last_activation: bool = True) -> nn.Sequential:
    """Linear layers of widths ``dims`` with LayerNorm + ReLU between (and after the last if asked)."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_activation:
            if norm:
                layers.append(nn.LayerNorm(dims[i + 1]))
            # In place: neither LayerNorm nor Linear keeps its output for the backward pass.
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def sine_embedding(position: torch.Tensor, dim: int) -> torch.Tensor:
    """MTR's sine embedding of 2-D positions.

    Args:
        position: (..., 2) positions in metres.
        dim: embedding width (even; half per axis).

    Returns:
        (..., dim) embedding (y half first, as MTR's ``gen_sineembed_for_position``).
    """
    half = dim // 2
    scale = 2 * math.pi
    dim_t = torch.arange(half, dtype=torch.float32, device=position.device)
    dim_t = 10000 ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / half)
    x = position[..., 0:1].float() * scale / dim_t
    y = position[..., 1:2].float() * scale / dim_t
    x = torch.stack([x[..., 0::2].sin(), x[..., 1::2].cos()], dim=-1).flatten(-2)
    y = torch.stack([y[..., 0::2].sin(), y[..., 1::2].cos()], dim=-1).flatten(-2)
    return torch.cat([y, x], dim=-1).to(position.dtype)


class PointNetPolylineEncoder(nn.Module):
    """MTR's polyline encoder, from points to one token per polyline.

    A per-point MLP, concatenation with the max-pooled polyline feature, a second per-point MLP,
    max-pooling, and an output MLP to the token width.
    """

    def __init__(self, in_dim: int, hidden: int, num_layers: int, num_pre_layers: int, out_dim: int) -> None:
        super().__init__()
        if not 1 <= num_pre_layers < num_layers:
            raise ConfigError(f"PointNet needs 1 <= pre layers ({num_pre_layers}) < layers ({num_layers})")
        self.pre = mlp([in_dim] + [hidden] * num_pre_layers)
        self.post = mlp([hidden * 2] + [hidden] * (num_layers - num_pre_layers))
        self.out = mlp([hidden, hidden, out_dim], norm=False, last_activation=False)

    def forward(self, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Encode polylines.

        Args:
            points: (B, S, P, C) per-point features.
            valid: (B, S, P) validity.

        Returns:
            (B, S, out_dim) polyline tokens; zero for polylines without a valid point.
        """
        # The MLPs run on polylines with at least one valid point only: padding is most of a batch of
        # map pieces.
        token_valid = valid.any(dim=-1)
        y = self.encode_polylines(points[token_valid], valid[token_valid])
        token = y.new_zeros(*token_valid.shape, y.shape[-1])
        return token.masked_scatter(token_valid[..., None], y)

    def encode_polylines(self, points: torch.Tensor, point_valid: torch.Tensor) -> torch.Tensor:
        """Encode (V, P, C) polylines with (V, P) point validity (at least one valid point each) to (V, out_dim).

        Polylines are independent, so they run in blocks whose per-point activations stay in the
        CPU cache: a whole batch of map pieces makes activations of tens of megabytes per layer,
        and layer after layer over them is bound by memory traffic (blocks of about
        ``POINTNET_BLOCK_ELEMENTS`` halve the time of the map encoder, forward and backward).
        """
        width = cast(nn.Linear, self.post[0]).out_features
        block = max(1, POINTNET_BLOCK_ELEMENTS // (points.shape[1] * width))
        if points.shape[0] <= block:
            return self._encode_block(points, point_valid)
        return torch.cat(
            [
                self._encode_block(points[i : i + block], point_valid[i : i + block])
                for i in range(0, points.shape[0], block)
            ]
        )

    def _encode_block(self, points: torch.Tensor, point_valid: torch.Tensor) -> torch.Tensor:
        """``encode_polylines`` on one block.

        Invalid points inside a polyline are computed but never pooled. The first post-pooling
        layer reads ``[point feature, pooled feature]``; it runs as two products, the pooled half
        once per polyline instead of once per point (the same linear map, half the work).
        """
        x = self.pre(points)  # (V, P, H)
        keep = point_valid[..., None].to(x.dtype)
        pooled = point_max(x * keep)  # (V, H)
        first = cast(nn.Linear, self.post[0])
        h = x.shape[-1]
        x = (
            nn.functional.linear(x, first.weight[:, :h], first.bias)
            + nn.functional.linear(pooled, first.weight[:, h:])[:, None, :]
        )
        x = self.post[1:](x)
        return self.out(point_max(x * keep))


class _PointMax(torch.autograd.Function):
    """Max over the points of (V, P, H) non-negative features, with a cheaper backward than ``max``.

    ``amax`` over a middle axis is an order of magnitude faster on the CPU than ``max(dim)``
    (which also finds indices); the backward sends each gradient to the points that hold the
    maximum. Ties at 0 get no gradient further down (the features come out of a ReLU); a tie at a
    positive value needs two identical points and then gives both the gradient.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        out = x.amax(dim=1)
        ctx.save_for_backward(x, out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        x, out = ctx.saved_tensors
        return torch.where(x == out[:, None, :], grad[:, None, :], 0.0)


def point_max(x: torch.Tensor) -> torch.Tensor:
    """(V, P, H) non-negative point features -> (V, H) maxima over the points.

    Padding points must be zero: with non-negative features (ReLU outputs) and at least one valid
    point per polyline, zeros never change the maximum of the valid points.
    """
    return _PointMax.apply(x)


class LocalAttentionLayer(nn.Module):
    """A post-norm transformer encoder layer in which each token attends to its k nearest tokens only."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.attention_dropout = float(dropout)
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, ffn_dim), nn.ReLU(inplace=True), Dropout(dropout), nn.Linear(ffn_dim, d_model)
        )
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = Dropout(dropout)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, neighbors: LocalNeighbors) -> torch.Tensor:
        """Attend locally, over the valid tokens of a whole batch stacked together (as MTR).

        Projections and the feed-forward run on the N stacked valid tokens only; the attention
        runs per sample over its L token slots with the k-nearest-neighbour mask, as batched
        products (the dense masked form moves far less memory than gathering k keys and values
        per token, and the masked weights are exactly zero).

        Args:
            x: (N, D) tokens.
            pos: (N, D) position embeddings.
            neighbors: where the N tokens sit among the (B, L) slots, and the neighbour mask.

        Returns:
            (N, D) updated tokens.
        """
        d = x.shape[-1]
        qk = nn.functional.linear(
            x + pos,
            torch.cat([self.q_proj.weight, self.k_proj.weight]),
            torch.cat([self.q_proj.bias, self.k_proj.bias]),
        )
        qkv = torch.cat([qk, self.v_proj(x)], dim=-1)  # (N, 3D)
        b, n_slots = neighbors.shape
        slots = qkv.new_zeros(b * n_slots, 3 * d).index_copy(0, neighbors.rows, qkv).view(b, n_slots, 3 * d)
        q, k, v = (split_heads(t, self.num_heads) for t in slots.chunk(3, dim=-1))
        out = attention(q, k, v, neighbors.bias[:, None], self.attention_dropout, self.training)
        out = merge_heads(out).reshape(b * n_slots, d).index_select(0, neighbors.rows)
        x = self.norm1(x + self.dropout(self.out_proj(out)))
        return self.norm2(x + self.dropout(self.ffn(x)))


@dataclass(frozen=True)
class LocalNeighbors:
    """The encoder's local-attention pattern for one batch.

    Attributes:
        rows: (N,) int64 flat slot (``b * L + l``) of each stacked valid token, row-major order.
        mask: (B, L, L) bool; ``mask[b, i, j]``: token slot i attends to slot j. A valid token's row
            marks its k nearest valid tokens (itself included); a padding slot's row marks itself
            only (its output is discarded).
        bias: (B, L, L) float32 additive form of ``mask`` (0 or -inf).
        shape: (B, L).
    """

    rows: torch.Tensor
    mask: torch.Tensor
    bias: torch.Tensor
    shape: tuple[int, int]


def knn_neighbors(position: torch.Tensor, valid: torch.Tensor, k: int) -> LocalNeighbors:
    """The k nearest valid tokens of every valid token (itself included), as an attention mask.

    Args:
        position: (B, L, 2) token positions in metres.
        valid: (B, L) token validity.
        k: neighbours per token (all valid tokens of a sample when it has fewer).

    Returns:
        The attention pattern (see ``LocalNeighbors``).
    """
    b, n_slots = valid.shape
    k = min(k, n_slots)
    dist = torch.cdist(position.float(), position.float())
    dist = dist.masked_fill(~valid[:, None, :], float("inf"))
    values, index = torch.topk(dist, k, dim=-1, largest=False, sorted=True)
    mask = torch.zeros(b, n_slots, n_slots, dtype=torch.bool, device=valid.device)
    mask.scatter_(2, index, torch.isfinite(values) & valid[..., None])
    eye = torch.eye(n_slots, dtype=torch.bool, device=valid.device)
    mask |= eye & ~valid[:, :, None]
    rows = valid.reshape(-1).nonzero().squeeze(1)
    return LocalNeighbors(rows=rows, mask=mask, bias=mask_bias(mask), shape=(b, n_slots))


class DecoderLayer(nn.Module):
    """Query self-attention, cross-attention to a token set, feed-forward (post-norm, as MTR)."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = MultiheadAttention(d_model, num_heads, dropout)
        self.cross_attn = MultiheadAttention(d_model, num_heads, dropout)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, ffn_dim), nn.ReLU(inplace=True), Dropout(dropout), nn.Linear(ffn_dim, d_model)
        )
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)
        self.dropout = Dropout(dropout)

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        memory_key: torch.Tensor,
        memory: torch.Tensor,
        memory_valid: torch.Tensor,
    ) -> torch.Tensor:
        """(B, Q, D) queries attend to (B, L, D) memory with validity (B, L); returns (B, Q, D).

        ``memory_key`` is the memory plus its position embedding (computed once for all layers).
        """
        q = query + query_pos
        x = self.norm1(query + self.dropout(self.self_attn(q, q, query)))
        attended = self.cross_attn(x + query_pos, memory_key, memory, memory_valid)
        x = self.norm2(x + self.dropout(attended))
        return self.norm3(x + self.dropout(self.ffn(x)))


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


@dataclass
class MTROutput:
    """Raw outputs of one forward pass.

    The regression heads run only where their output is used: every query's endpoint (the next
    layer's map query position, and NMS at inference) and the positive query's whole trajectory
    (the loss). ``MTR.trajectories`` decodes any other queries from ``features``; the values are
    the same as if every head had run on every query.

    Attributes:
        scores: per decoder layer, (B, Q) score logits.
        endpoints: per decoder layer, (B, Q, 2) predicted endpoints (mu at the last step) in the
            focal frame, metres; without gradient.
        features: per decoder layer, (B, Q, D) float32 inputs of the heads.
        intention_points: (B, Q, 2) the queries' anchor points, metres.
        difficulty: (B, 3) auxiliary head output (scaled units) or None.
        positive: (B,) the positive query (intention point nearest to the ground-truth endpoint),
            or None when the batch carries no future.
        has_future: (B,) whether a sample has a valid future step, or None likewise.
        positive_trajectories: per decoder layer, (B, T, 7) of the positive query, the last axis
            ``(mu_x, mu_y, log sigma_x, log sigma_y, rho, v_x, v_y)`` in the focal frame; empty
            when ``positive`` is None.
    """

    scores: list[torch.Tensor]
    endpoints: list[torch.Tensor]
    features: list[torch.Tensor]
    intention_points: torch.Tensor
    difficulty: torch.Tensor | None
    positive: torch.Tensor | None = None
    has_future: torch.Tensor | None = None
    positive_trajectories: list[torch.Tensor] = field(default_factory=list)


def positive_query(
    intention: torch.Tensor, future_xy: torch.Tensor, future_valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """MTR's positive query: the one whose intention point is nearest to the ground-truth endpoint.

    Args:
        intention: (B, Q, 2) intention points, metres.
        future_xy: (B, T, 2) ground truth, metres.
        future_valid: (B, T) validity; the endpoint is the last valid step.

    Returns:
        positive (B,) int64 query indices (arbitrary for a sample without a valid step) and
        has_future (B,) bool.
    """
    t = future_valid.shape[1]
    last = (t - 1 - torch.flip(future_valid, dims=[1]).float().argmax(dim=1)).clamp(0, t - 1)
    rows = torch.arange(future_xy.shape[0], device=future_xy.device)
    goal = future_xy.float()[rows, last]
    positive = (intention.float() - goal[:, None, :]).norm(dim=-1).argmin(dim=-1)
    return positive, future_valid.any(dim=1)


def _take(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, Q, ...) rows picked by (B, K) indices -> (B, K, ...)."""
    rows = torch.arange(x.shape[0], device=x.device)[:, None]
    return x[rows, index]


def trim_padding(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Cut the agent and map axes of a batch after the last slot any sample uses.

    Padding is masked everywhere, so this changes no output; it only spares the work on slots
    that no sample of this batch fills (most of them when scenes are small).
    """
    out = dict(batch)
    for mask_name, names in (
        ("agent_mask", ("agent_features", "agent_valid", "agent_position", "agent_mask")),
        ("map_mask", ("map_points", "map_valid", "map_type", "map_mask")),
    ):
        used = batch[mask_name].any(dim=0)
        keep = int(used.nonzero().max()) + 1 if bool(used.any()) else 1
        for name in names:
            out[name] = batch[name][:, :keep]
    return out


class MTR(nn.Module):
    """The motion transformer with optional TMN-inspired refinement and auxiliary difficulty head."""

    # Buffers (registered in __init__), declared for the type checker.
    intention_points: torch.Tensor  # (3, Q, 2) per focal type, metres
    agent_scale: torch.Tensor  # (AGENT_FEATURE_DIM,) input scale of the agent features
    map_scale: torch.Tensor  # (MAP_FEATURE_DIM,) input scale of the map point features

    def __init__(self, config: MTRConfig = MTRConfig(), intention_points: FloatArray | None = None) -> None:
        super().__init__()
        self.config = c = config
        d = c.d_model
        self.agent_encoder = PointNetPolylineEncoder(
            AGENT_FEATURE_DIM, c.agent_hidden, c.agent_layers, c.agent_pre_layers, d
        )
        self.map_encoder = PointNetPolylineEncoder(
            MAP_FEATURE_DIM, c.map_hidden, c.map_layers, c.map_pre_layers, d
        )
        self.encoder = nn.ModuleList(
            LocalAttentionLayer(d, c.num_heads, c.encoder_ffn_dim, c.dropout)
            for _ in range(c.num_encoder_layers)
        )
        self.tmn = TMNRefiner(d, c.tmn) if c.uses_tmn else None
        self.aux_head = AuxDifficultyHead(d, c.aux) if c.uses_aux else None
        self.agent_proj = nn.Linear(d, d)
        self.map_proj = nn.Linear(d, d)
        self.query_pos_mlp = mlp([d, d, d], norm=False, last_activation=False)
        self.map_query_pos_mlp = mlp([d, d, d], norm=False, last_activation=False)
        self.agent_layers = nn.ModuleList(
            DecoderLayer(d, c.num_heads, c.decoder_ffn_dim, c.dropout) for _ in range(c.num_decoder_layers)
        )
        self.map_layers = nn.ModuleList(
            DecoderLayer(d, c.num_heads, c.decoder_ffn_dim, c.dropout) for _ in range(c.num_decoder_layers)
        )
        self.fusion = nn.ModuleList(mlp([3 * d, d, d]) for _ in range(c.num_decoder_layers))
        self.reg_heads = nn.ModuleList(
            mlp([d, c.head_hidden, c.head_hidden, c.future_steps * _GMM_DIM], last_activation=False)
            for _ in range(c.num_decoder_layers)
        )
        self.cls_heads = nn.ModuleList(
            mlp([d, c.head_hidden, c.head_hidden, 1], last_activation=False)
            for _ in range(c.num_decoder_layers)
        )
        points = np.zeros((len(FOCAL_TYPES), c.num_intention_points, 2), np.float32)
        if intention_points is not None:
            points = np.asarray(intention_points, dtype=np.float32)
            expected = (len(FOCAL_TYPES), c.num_intention_points, 2)
            if points.shape != expected:
                raise ConfigError(f"intention points have shape {points.shape}, expected {expected}")
        self.register_buffer("intention_points", torch.from_numpy(points.copy()))
        if c.score_prior_scale_m is not None:
            self.score_prior_log_scale = nn.Parameter(
                torch.full((len(FOCAL_TYPES),), math.log(c.score_prior_scale_m))
            )
        else:
            self.register_parameter("score_prior_log_scale", None)
        self.register_buffer("agent_scale", agent_input_scale(), persistent=False)
        self.register_buffer("map_scale", map_input_scale(), persistent=False)

    def num_parameters(self) -> int:
        """Trainable parameters (the number reported in leaderboard entries)."""
        return count_parameters(self)

    def encode(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """Encode a batch (see ``AgentCentricDataset``) into agent tokens, map tokens and h.

        Returns:
            agent tokens (B, A, D), agent positions (B, A, 2), agent validity (B, A), map tokens
            (B, S, D), map positions (B, S, 2), map validity (B, S), h (B, D).
        """
        c = self.config
        batch = trim_padding(batch)
        agent_mask = batch["agent_mask"]
        agent_tokens = self.agent_encoder(
            batch["agent_features"] * self.agent_scale.to(batch["agent_features"].dtype), batch["agent_valid"]
        )
        map_valid = batch["map_valid"]
        map_mask = batch["map_mask"]
        # Map point features are made for the used pieces only (padding is most of a batch).
        used = map_valid.any(dim=-1)
        piece_valid = map_valid[used]
        piece_features = map_point_features(
            batch["map_points"][used][None], piece_valid[None], batch["map_type"][used][None]
        )[0]
        piece_features = piece_features * self.map_scale.to(piece_features.dtype)
        pieces = self.map_encoder.encode_polylines(piece_features, piece_valid)
        map_tokens = pieces.new_zeros(*used.shape, pieces.shape[-1]).masked_scatter(used[..., None], pieces)
        map_pos = (batch["map_points"] * map_valid[..., None]).sum(-2) / map_valid.sum(
            -1, keepdim=True
        ).clamp_min(1)
        agent_pos = batch["agent_position"]
        tokens = torch.cat([agent_tokens, map_tokens], dim=1)
        position = torch.cat([agent_pos, map_pos], dim=1)
        valid = torch.cat([agent_mask, map_mask], dim=1)
        neighbors = knn_neighbors(position, valid, c.num_attention_neighbors)
        b, n_slots, d = tokens.shape
        stacked = tokens.reshape(b * n_slots, d).index_select(0, neighbors.rows)
        pos_emb = sine_embedding(
            position.reshape(b * n_slots, 2).index_select(0, neighbors.rows), c.d_model
        ).to(stacked.dtype)
        for layer in self.encoder:
            stacked = layer(stacked, pos_emb, neighbors)
        tokens = stacked.new_zeros(b * n_slots, d).index_copy(0, neighbors.rows, stacked).view(b, n_slots, d)
        n_agents = agent_tokens.shape[1]
        agent_tokens, map_tokens = tokens[:, :n_agents], tokens[:, n_agents:]
        return agent_tokens, agent_pos, agent_mask, map_tokens, map_pos, map_mask, agent_tokens[:, 0]

    def refine(self, h: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """The bottleneck refinement h -> h' (identity for variants without TMN)."""
        return self.tmn(h, latent) if self.tmn is not None else h

    def forward(self, batch: dict[str, torch.Tensor], *, with_positive: bool = True) -> MTROutput:
        """Predict the focal agents' futures.

        Args:
            batch: a batch from ``AgentCentricDataset`` (on the model's device).
            with_positive: decode the positive query's trajectories (needs ``future_xy`` and
                ``future_valid`` in the batch; skipped without them). The loss needs them,
                inference does not.

        Returns:
            Per-layer scores, endpoints and head inputs, the positive query's trajectories, the
            queries' intention points and the auxiliary output.
        """
        c = self.config
        agent_tokens, agent_pos, agent_mask, map_tokens, map_pos, map_mask, h = self.encode(batch)
        h = self.refine(h, batch["latent"].to(h.dtype))
        difficulty = self.aux_head(h) if self.aux_head is not None else None
        # A sample without any map piece still needs one key to attend to (a zero token).
        map_mask = map_mask.clone()
        map_mask[:, 0] |= ~map_mask.any(dim=1)
        agent_memory = self.agent_proj(agent_tokens)
        map_memory = self.map_proj(map_tokens)
        agent_key = agent_memory + sine_embedding(agent_pos, c.d_model).to(h.dtype)
        map_key = map_memory + sine_embedding(map_pos, c.d_model).to(h.dtype)
        focal_type = batch["focal_type"]
        intention = self.intention_points[focal_type]  # (B, Q, 2)
        prior = self.score_prior(batch, intention)
        # Query embeddings depend on the object type only: made for the types' points, then picked.
        query_pos = self.query_pos_mlp(sine_embedding(self.intention_points, c.d_model).to(h.dtype))[
            focal_type
        ]
        output = MTROutput(
            scores=[], endpoints=[], features=[], intention_points=intention, difficulty=difficulty
        )
        if with_positive and "future_xy" in batch and "future_valid" in batch:
            output.positive, output.has_future = positive_query(
                intention, batch["future_xy"], batch["future_valid"]
            )
        # Queries start from their intention embedding, not from zeros as in MTR: with the map
        # cross-attention over all pieces (no per-query polyline collection), zero-initialised
        # queries differ only through attention weights and collapse to one another.
        content = query_pos
        anchor = intention
        for i in range(c.num_decoder_layers):
            agent_part = self.agent_layers[i](content, query_pos, agent_key, agent_memory, agent_mask)
            map_query_pos = self.map_query_pos_mlp(sine_embedding(anchor, c.d_model).to(h.dtype))
            map_part = self.map_layers[i](content, map_query_pos, map_key, map_memory, map_mask)
            content = self._fuse(i, h, agent_part, map_part)
            # The heads run in float32 even under autocast: bfloat16 would round positions of
            # 50-100 m to a quarter metre or more.
            # The heads also read the query's intention embedding, so that scores can tell the
            # queries apart even where the fused content of an agent's queries becomes alike.
            with torch.autocast(device_type=content.device.type, enabled=False):
                features = (content + query_pos).float()
                output.features.append(features)
                logits = self.cls_heads[i](features).squeeze(-1)
                output.scores.append(logits if prior is None else logits + prior)
                output.endpoints.append(self._endpoints(i, features, intention))
                if output.positive is not None:
                    index = output.positive[:, None]
                    output.positive_trajectories.append(
                        self._decode(i, _take(features, index), _take(intention, index))[:, 0]
                    )
            anchor = output.endpoints[-1]
        return output

    def score_prior(self, batch: dict[str, torch.Tensor], intention: torch.Tensor) -> torch.Tensor | None:
        """(B, Q) kinematic log-prior added to every layer's score logits, or None when switched off.

        ``-|p_q - e|^2 / (2 s^2)`` with ``p_q`` the query's intention point, ``e`` the focal agent's
        constant-velocity endpoint (its current velocity times the horizon, in its own frame) and
        ``s`` a learned length scale per focal type. Our choice, the score counterpart of the
        straight-path prior of the trajectories: MTR learns the scores from scratch, which on a
        few thousand training agents takes far longer than a CPU budget allows (the scores stay
        at the endpoint frequencies, whatever the agent does). The learned head adds to the prior,
        and a growing ``s`` can switch it off.
        """
        if self.score_prior_log_scale is None:
            return None
        focal = batch["agent_features"][:, 0, -1].float()  # the focal agent at the current step
        velocity = focal[:, AGENT_VELOCITY] * batch["agent_valid"][:, 0, -1, None].float()
        endpoint = velocity * (self.config.future_steps * DT)
        scale = self.score_prior_log_scale.float().exp()[batch["focal_type"]]
        distance2 = (intention.float() - endpoint[:, None, :]).square().sum(-1)
        return -0.5 * distance2 / scale[:, None].square()

    def _fuse(
        self, layer: int, h: torch.Tensor, agent_part: torch.Tensor, map_part: torch.Tensor
    ) -> torch.Tensor:
        """The fusion MLP on ``[h', agent result, map result]`` (B, Q, 3D) -> (B, Q, D).

        Its first layer runs as three products, the h' part once per agent instead of once per
        query (the same linear map; no (B, Q, 3D) concatenation).
        """
        fusion = cast(nn.Sequential, self.fusion[layer])
        first = cast(nn.Linear, fusion[0])
        d = h.shape[-1]
        w = first.weight
        x = (
            nn.functional.linear(agent_part, w[:, d : 2 * d], first.bias)
            + nn.functional.linear(map_part, w[:, 2 * d :])
            + nn.functional.linear(h, w[:, :d])[:, None, :]
        )
        return fusion[1:](x)

    def _endpoints(self, layer: int, features: torch.Tensor, intention: torch.Tensor) -> torch.Tensor:
        """(B, Q, 2) predicted endpoints of every query, from the two endpoint outputs of the head only.

        Without gradient: the endpoints only steer the next layer (MTR detaches them too) and NMS.
        """
        head = cast(nn.Sequential, self.reg_heads[layer])
        last = cast(nn.Linear, head[-1])
        first_col = (self.config.future_steps - 1) * _GMM_DIM
        with torch.no_grad():
            hidden = head[:-1](features)
            # The straight-path prior ends at the intention point itself.
            return (
                nn.functional.linear(
                    hidden, last.weight[first_col : first_col + 2], last.bias[first_col : first_col + 2]
                )
                + intention.float()
            )

    def _decode(self, layer: int, features: torch.Tensor, intention: torch.Tensor) -> torch.Tensor:
        """(B, K, T, 7) trajectories of the queries with head inputs (B, K, D) and intention points (B, K, 2)."""
        b, k, _ = features.shape
        raw = self.reg_heads[layer](features).view(b, k, self.config.future_steps, _GMM_DIM)
        return raw + self._straight_prior(intention.float())

    def trajectories(
        self, output: MTROutput, layer: int = -1, queries: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Decode queries of one decoder layer.

        Args:
            output: this model's forward output.
            layer: decoder layer (negative counts from the last).
            queries: (B, K) query indices, or None for all Q queries.

        Returns:
            (B, K, T, 7) ``(mu_x, mu_y, log sigma_x, log sigma_y, rho, v_x, v_y)`` in the focal frame.
        """
        features, intention = output.features[layer], output.intention_points
        if queries is not None:
            features, intention = _take(features, queries), _take(intention, queries)
        with torch.autocast(device_type=features.device.type, enabled=False):
            return self._decode(layer % self.config.num_decoder_layers, features, intention)

    def _straight_prior(self, intention: torch.Tensor) -> torch.Tensor:
        """(B, Q, T, 7) offsets that make every head predict a residual over a straight path.

        The path runs at uniform speed from the origin to the query's intention point (positions and
        velocities; 0 for the Gaussian spread terms).

        Our choice: MTR regresses absolute positions, which converges far slower from scratch on small data.
        """
        c = self.config
        steps = (
            torch.arange(1, c.future_steps + 1, device=intention.device, dtype=intention.dtype)
            / c.future_steps
        )
        position = intention[:, :, None, :] * steps[None, None, :, None]
        velocity = (intention / (c.future_steps * DT))[:, :, None, :].expand_as(position)
        spread = intention.new_zeros(*position.shape[:-1], 3)
        return torch.cat([position, spread, velocity], dim=-1)

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Six modes per focal agent, in the focal frame.

        NMS runs on the last layer's endpoints; only the six kept queries are decoded.

        Returns:
            trajectories (B, 6, T, 2) in metres and probabilities (B, 6) summing to 1.
        """
        output = self.forward(batch, with_positive=False)
        chosen, probabilities = nms_select(
            output.endpoints[-1].float(),
            torch.softmax(output.scores[-1].float(), -1),
            self.config.nms_dist_m,
            NUM_MODES,
        )
        return self.trajectories(output, -1, chosen)[..., 0:2].float(), probabilities


def nms_select(
    endpoints: torch.Tensor, scores: torch.Tensor, dist_thresh_m: float, num_modes: int = NUM_MODES
) -> tuple[torch.Tensor, torch.Tensor]:
    """MTR's endpoint NMS, vectorized over agents (the loop runs over the 6 picks).

    Repeatedly takes the highest-scoring query and suppresses those whose endpoint lies within
    ``dist_thresh_m`` of it; when everything is suppressed the next-best suppressed query fills in.

    Args:
        endpoints: (B, Q, 2) endpoints in metres.
        scores: (B, Q) non-negative scores.
        dist_thresh_m: suppression radius around an endpoint, metres.
        num_modes: modes to keep.

    Returns:
        chosen (B, num_modes) query indices, best first, and their probabilities (B, num_modes)
        renormalised to sum to 1.
    """
    b, q = scores.shape
    order = scores.argsort(dim=-1, descending=True)
    sorted_scores = scores.gather(1, order)
    goals = _take(endpoints, order)
    covered = torch.cdist(goals, goals) < dist_thresh_m  # (B, Q, Q)
    value = sorted_scores.clone()
    chosen = torch.zeros(b, num_modes, dtype=torch.long, device=scores.device)
    picked = torch.zeros(b, q, dtype=torch.bool, device=scores.device)
    bidx = torch.arange(b, device=scores.device)
    for k in range(num_modes):
        # Uncovered queries keep their score, covered ones drop to 0, picked ones to -1.
        current = torch.where(picked, torch.full_like(value, -1.0), value).argmax(dim=-1)
        chosen[:, k] = current
        picked[bidx, current] = True
        value = value * (~covered[bidx, current]).to(value.dtype)
    probs = sorted_scores.gather(1, chosen)
    probs = probs / probs.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    # Degenerate all-zero scores: fall back to uniform probabilities.
    probs = torch.where(probs.sum(-1, keepdim=True) > 0, probs, torch.full_like(probs, 1.0 / num_modes))
    return order.gather(1, chosen), probs


def batch_nms(
    trajectories: torch.Tensor, scores: torch.Tensor, dist_thresh_m: float, num_modes: int = NUM_MODES
) -> tuple[torch.Tensor, torch.Tensor]:
    """``nms_select`` on the endpoints of whole trajectories.

    Args:
        trajectories: (B, Q, T, 2) positions in metres.
        scores: (B, Q) non-negative scores.
        dist_thresh_m: suppression radius around an endpoint, metres.
        num_modes: modes to keep.

    Returns:
        trajectories (B, num_modes, T, 2) and probabilities (B, num_modes) renormalised to sum to 1.
    """
    chosen, probs = nms_select(trajectories[:, :, -1, :], scores, dist_thresh_m, num_modes)
    return _take(trajectories, chosen), probs


# --------------------------------------------------------------------------------------------
# Loss
# --------------------------------------------------------------------------------------------


def gmm_nll(
    trajectory: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    log_std_range: tuple[float, float],
    rho_limit: float,
) -> torch.Tensor:
    """Bivariate Gaussian negative log-likelihood summed over valid steps (MTR's ``nll_loss_gmm_direct``).

    Args:
        trajectory: (B, T, 5) ``(mu_x, mu_y, log sigma_x, log sigma_y, rho)`` of the positive query.
        target: (B, T, 2) ground truth in metres.
        valid: (B, T) validity.
        log_std_range: clamp of the log sigmas.
        rho_limit: clamp of rho.

    Returns:
        (B,) NLL per agent (without the constant log 2 pi).
    """
    dx = target[..., 0] - trajectory[..., 0]
    dy = target[..., 1] - trajectory[..., 1]
    log_std1 = trajectory[..., 2].clamp(*log_std_range)
    log_std2 = trajectory[..., 3].clamp(*log_std_range)
    std1, std2 = log_std1.exp(), log_std2.exp()
    rho = trajectory[..., 4].clamp(-rho_limit, rho_limit)
    one_minus = 1 - rho**2
    log_coef = log_std1 + log_std2 + 0.5 * torch.log(one_minus)
    exponent = 0.5 / one_minus * ((dx / std1) ** 2 + (dy / std2) ** 2 - 2 * rho * dx * dy / (std1 * std2))
    return ((log_coef + exponent) * valid).sum(dim=-1)


@dataclass
class LossBreakdown:
    """The loss of one batch and its parts (scalars, averaged over decoder layers and agents)."""

    total: torch.Tensor
    parts: dict[str, float]


def mtr_loss(output: MTROutput, batch: dict[str, torch.Tensor], config: MTRConfig) -> LossBreakdown:
    """MTR's decoder loss plus the auxiliary term.

    The positive query is the one whose intention point is nearest to the ground-truth endpoint
    (the last valid future step). Per decoder layer: GMM NLL of the positive query's trajectory +
    0.5 x masked L1 of its velocities + score cross-entropy towards it; the layer losses are
    averaged. Agents without any valid future step contribute nothing.

    Args:
        output: the model's forward output on ``batch`` (with its positive query).
        batch: the batch (``future_xy``, ``future_velocity``, ``future_valid``, ``kalman``).
        config: loss weights and clamps.

    Returns:
        The total loss and its parts.

    Raises:
        ConfigError: the output was made without the positive query (no future in the batch, or
            ``with_positive=False``).
    """
    if output.positive is None or output.has_future is None:
        raise ConfigError(
            "the model output has no positive query: run the forward pass on a batch with "
            "future_xy and future_valid, and with_positive=True"
        )
    target = batch["future_xy"].float()
    target_vel = batch["future_velocity"].float()
    weight = batch["future_valid"].float()
    positive, has_future = output.positive, output.has_future
    count = has_future.float().sum().clamp_min(1.0)
    reg_sum = vel_sum = cls_sum = torch.zeros((), device=target.device)
    for scores, chosen in zip(output.scores, output.positive_trajectories):
        chosen = chosen.float()  # (B, T, 7)
        nll = gmm_nll(chosen[..., 0:5], target, weight, config.log_std_range, config.rho_limit)
        vel = ((chosen[..., 5:7] - target_vel).abs() * weight[..., None]).sum(dim=(-1, -2))
        cls = nn.functional.cross_entropy(scores.float(), positive, reduction="none")
        reg_sum = reg_sum + (nll * has_future).sum() / count
        vel_sum = vel_sum + (vel * has_future).sum() / count
        cls_sum = cls_sum + (cls * has_future).sum() / count
    n_layers = len(output.scores)
    reg, vel, cls = reg_sum / n_layers, vel_sum / n_layers, cls_sum / n_layers
    total = config.loss_weight_reg * reg + config.loss_weight_vel * vel + config.loss_weight_cls * cls
    parts = {"reg": float(reg.detach()), "vel": float(vel.detach()), "cls": float(cls.detach())}
    if output.difficulty is not None:
        kalman = batch["kalman"].float()
        aux = masked_mse(output.difficulty.float(), kalman / config.aux.target_scale_m, kalman >= 0)
        total = total + config.aux.weight * aux
        parts["aux"] = float(aux.detach())
    parts["total"] = float(total.detach())
    return LossBreakdown(total=total, parts=parts)


# --------------------------------------------------------------------------------------------
# Intention points
# --------------------------------------------------------------------------------------------


def fit_intention_points(
    endpoints: FloatArray, types: IntArray, num_points: int = 64, seed: int = 0
) -> Float32Array:
    """k-means intention points per focal type from ground-truth endpoints in the agent frame.

    A type with fewer distinct endpoints than ``num_points`` borrows the endpoints of all types;
    if even those are too few, the fitted centres are repeated with small deterministic offsets
    (0.5 m rings), so every type always has ``num_points`` distinct queries.

    Args:
        endpoints: (M, 2) endpoints in metres (focal frames).
        types: (M,) index into ``FOCAL_TYPES``.
        num_points: centres per type.
        seed: k-means seed.

    Returns:
        (3, num_points, 2) float32 centres, each type's sorted by angle then radius.
    """
    from sklearn.cluster import KMeans

    endpoints = np.asarray(endpoints, dtype=np.float64)
    types = np.asarray(types, dtype=np.int64)
    if len(endpoints) == 0:
        raise ConfigError("cannot fit intention points: no training sample has a valid future step")
    out = np.zeros((len(FOCAL_TYPES), num_points, 2), dtype=np.float32)
    for t in range(len(FOCAL_TYPES)):
        pts = endpoints[types == t]
        if len(np.unique(pts, axis=0)) < num_points:
            pts = endpoints
        distinct = np.unique(pts, axis=0)
        k = min(num_points, len(distinct))
        km = KMeans(n_clusters=k, n_init=4, random_state=seed).fit(pts if k == num_points else distinct)
        centers = km.cluster_centers_
        if k < num_points:
            extra = num_points - k
            ring = np.arange(extra) // k + 1
            angle = 2 * np.pi * (np.arange(extra) % k) / max(k, 1) + ring
            centers = np.concatenate(
                [
                    centers,
                    centers[np.arange(extra) % k]
                    + 0.5 * ring[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1),
                ]
            )
        key = np.lexsort((np.hypot(centers[:, 0], centers[:, 1]), np.arctan2(centers[:, 1], centers[:, 0])))
        out[t] = centers[key]
    return out
