"""Transformer building blocks of the MTR baselines, written for CPU speed with unchanged maths.

* ``dropout``: inverted dropout whose CPU mask costs one 64-bit random word per four elements
  (``torch.nn.functional.dropout`` draws one Bernoulli variate per element, about 12 ns each on a
  CPU core: more than a tenth of a training step of the default model). On other devices it is
  ``torch.nn.functional.dropout``.
* ``attention``: softmax attention over ``(B, H, L, dh)`` heads with an additive mask, through
  ``scaled_dot_product_attention`` on accelerators and two batched products on the CPU (faster
  there at these sizes, and with ``dropout`` on the weights).
* ``MultiheadAttention``: ``torch.nn.MultiheadAttention`` (batch first) with the same parameters,
  parameter names, initialisation and maths, but built on ``attention``; the query/key projection
  runs as one product when queries and keys are the same tensor.
"""

from __future__ import annotations

import math
from typing import Final

import torch
from torch import nn
from torch.nn import functional as F

# A CPU dropout mask compares 16-bit random integers with a threshold, so the drop probability is
# rounded to a multiple of 1/65536 (0.1 -> 0.100006).
_MASK_LEVELS: Final = 1 << 16
_INT16_MIN: Final = -(1 << 15)
ATTENTION_BLOCK_ELEMENTS: Final = 1 << 22  # attention weights per CPU block (16 MB in float32)


def dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout: zero each element with probability ``p`` and scale the rest by ``1 / (1 - p)``.

    On the CPU ``p`` is rounded to a multiple of 1/65536 (at most 65535/65536), and the scale uses
    the rounded value, so the expectation of every element is kept exactly.

    The random stream is torch's default generator of ``x``'s device, so ``torch.manual_seed``
    fixes the masks, as with ``torch.nn.functional.dropout`` (whose draws are different).

    Args:
        x: a tensor of any shape.
        p: drop probability in [0, 1).
        training: apply dropout (identity otherwise).

    Returns:
        A tensor of ``x``'s shape and dtype.
    """
    if not training or p <= 0.0:
        return x
    if x.device.type != "cpu":
        return F.dropout(x, p, True)
    n = x.numel()
    # Four 16-bit lanes per 64-bit word; randint over the full int64 range draws every bit uniformly.
    words = torch.randint(-(1 << 63), (1 << 63) - 1, ((n + 3) // 4,), dtype=torch.int64)
    lanes = words.view(torch.int16)[:n].view(x.shape)
    dropped = min(round(p * _MASK_LEVELS), _MASK_LEVELS - 1)  # lanes under the threshold are dropped
    scale = (lanes >= _INT16_MIN + dropped).to(x.dtype).mul_(_MASK_LEVELS / (_MASK_LEVELS - dropped))
    return x * scale


class Dropout(nn.Module):
    """``nn.Dropout`` through ``dropout`` (no parameters; a drop-in replacement in state dicts)."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` with dropout applied in training mode, unchanged in eval mode."""
        return dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        """The dropout probability, for ``print(module)``."""
        return f"p={self.p}"


def attention(
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    bias: torch.Tensor | None,
    dropout_p: float,
    training: bool,
) -> torch.Tensor:
    """Scaled dot-product attention with an additive mask and dropout on the attention weights.

    Args:
        query: (B, H, Lq, dh).
        key: (B, H, Lk, dh).
        value: (B, H, Lk, dh).
        bias: additive mask broadcastable to (B, H, Lq, Lk): 0 where a query may attend, -inf
            elsewhere (see ``mask_bias``); every query row needs one 0. None attends everywhere.
        dropout_p: dropout probability of the attention weights.
        training: apply the dropout.

    Returns:
        (B, H, Lq, dh) attended values.
    """
    p = dropout_p if training else 0.0
    if query.device.type != "cpu":
        mask = bias.to(query.dtype) if bias is not None else None
        return F.scaled_dot_product_attention(query, key, value, attn_mask=mask, dropout_p=p)
    # On the CPU two plain batched products beat the fused kernels at these sizes (L of 10 to 600),
    # and they let the weights' dropout use ``dropout``. Samples go in groups whose weights stay
    # under ATTENTION_BLOCK_ELEMENTS, so that no (B, H, L, L) block outgrows the reused heap.
    b, h, lq, _ = query.shape
    group = max(1, ATTENTION_BLOCK_ELEMENTS // (h * lq * key.shape[2]))
    if b <= group:
        return _cpu_attention(query, key, value, bias, p)
    parts = []
    for i in range(0, b, group):
        part_bias = bias[i : i + group] if bias is not None and bias.shape[0] > 1 else bias
        parts.append(
            _cpu_attention(query[i : i + group], key[i : i + group], value[i : i + group], part_bias, p)
        )
    return torch.cat(parts)


def _cpu_attention(
    query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, bias: torch.Tensor | None, p: float
) -> torch.Tensor:
    scores = torch.matmul(query * (1.0 / math.sqrt(query.shape[-1])), key.transpose(-1, -2))
    if bias is not None:
        scores = scores.add_(bias)
    weights = dropout(torch.softmax(scores, dim=-1), p, True)
    return torch.matmul(weights, value)


def mask_bias(allowed: torch.Tensor) -> torch.Tensor:
    """Additive attention mask: 0 where ``allowed`` (bool, any shape), -inf elsewhere (float32)."""
    return torch.zeros(allowed.shape, device=allowed.device).masked_fill_(~allowed, float("-inf"))


def split_heads(x: torch.Tensor, num_heads: int) -> torch.Tensor:
    """(B, L, D) -> (B, H, L, D / H)."""
    b, n, d = x.shape
    return x.view(b, n, num_heads, d // num_heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(B, H, L, dh) -> (B, L, H * dh)."""
    b, h, n, dh = x.shape
    return x.transpose(1, 2).reshape(b, n, h * dh)


class MultiheadAttention(nn.Module):
    """Batch-first multi-head attention with the parameters and initialisation of ``nn.MultiheadAttention``.

    ``in_proj_weight`` (3D, D) stacks the query, key and value projections; ``out_proj`` is the
    output projection. Parameters are created and initialised in ``nn.MultiheadAttention``'s order,
    so a seeded model starts from the same weights and old state dicts load unchanged.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.dropout = float(dropout)
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.in_proj_bias)
        nn.init.zeros_(self.out_proj.bias)

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        key_valid: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Attend from (B, Lq, D) queries to (B, Lk, D) keys and values.

        Args:
            query: (B, Lq, D).
            key: (B, Lk, D); passing the very tensor ``query`` projects both in one product.
            value: (B, Lk, D).
            key_valid: (B, Lk) bool, False for padding keys (each row needs one True), or None.

        Returns:
            (B, Lq, D).
        """
        d = query.shape[-1]
        w, b = self.in_proj_weight, self.in_proj_bias
        if key is query:
            q, k = F.linear(query, w[: 2 * d], b[: 2 * d]).chunk(2, dim=-1)
        else:
            q = F.linear(query, w[:d], b[:d])
            k = F.linear(key, w[d : 2 * d], b[d : 2 * d])
        v = F.linear(value, w[2 * d :], b[2 * d :])
        bias = mask_bias(key_valid[:, None, None, :]) if key_valid is not None else None
        out = attention(
            split_heads(q, self.num_heads),
            split_heads(k, self.num_heads),
            split_heads(v, self.num_heads),
            bias,
            self.dropout,
            self.training,
        )
        return self.out_proj(merge_heads(out))
