"""Seeded bootstrap confidence intervals by agent resampling.

The headline numbers are difficulty-balanced means, so each replicate resamples agents with
replacement within each difficulty class (a stratified bootstrap: class sizes stay fixed, as the
balanced mean's definition needs every non-empty class). A replicate's balanced mean is the mean of
its class means. Resampling n agents with replacement is drawn as the multiplicity of each agent
(``bincount`` of n uniform draws), then a (agents,) @ (agents, metrics) product.
"""

from __future__ import annotations

import math
import zlib
from typing import Final

import numpy as np

from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES
from longcomp_bench.typing import Float64Array, StrArray

N_REPLICATES: Final = 1000
CONFIDENCE: Final = 0.95


def bootstrap_rng(seed: int, stream: str) -> np.random.Generator:
    """Generator for one named stream (e.g. a split), so splits never share draws."""
    return np.random.default_rng([seed, zlib.crc32(stream.encode("utf-8"))])


def resampled_means(values: Float64Array, n_replicates: int, rng: np.random.Generator) -> Float64Array:
    """Means of ``n_replicates`` resamples (with replacement, same size) of the rows of ``values``.

    Args:
        values: (n, M) per-agent values.
        n_replicates: B.
        rng: the generator drawn from.

    Returns:
        (B, M) resampled means; NaN when ``n`` is 0.
    """
    n, m = values.shape
    out = np.full((n_replicates, m), np.nan)
    if n == 0:
        return out
    # One replicate at a time keeps the n-sized work arrays in cache; batching replicates into one
    # large bincount is memory bound and measured 2-4x slower.
    for b in range(n_replicates):
        counts = np.bincount(rng.integers(0, n, size=n), minlength=n)
        out[b] = (counts @ values) / n
    return out


def bootstrap_balanced(
    values: Float64Array,
    difficulty_class: StrArray,
    *,
    n_replicates: int = N_REPLICATES,
    seed: int = 0,
    stream: str = "",
) -> Float64Array:
    """Replicates of the difficulty-balanced means.

    Args:
        values: (n, M) per-agent metric values of the scored agents, in ground-truth row order.
        difficulty_class: (n,) class of each agent; agents of no class do not enter balanced means.
        n_replicates: B.
        seed: base seed.
        stream: stream name (the split), mixed into the seed.

    Returns:
        (B, M) balanced means per replicate; NaN when every class is empty.
    """
    rng = bootstrap_rng(seed, stream)
    per_class = [
        resampled_means(values[difficulty_class == c], n_replicates, rng)
        for c in DIFFICULTY_CLASSES
        if (difficulty_class == c).any()
    ]
    if not per_class:
        return np.full((n_replicates, values.shape[1]), np.nan)
    return np.mean(np.stack(per_class), axis=0)


def percentile_interval(replicates: Float64Array, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Percentile interval of bootstrap replicates; (NaN, NaN) when undefined.

    Args:
        replicates: (B,) replicate values.
        confidence: coverage, e.g. 0.95 for the 2.5 and 97.5 percentiles.
    """
    finite = replicates[np.isfinite(replicates)]
    if len(finite) == 0:
        return math.nan, math.nan
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(finite, [alpha, 1.0 - alpha])
    return float(lo), float(hi)
