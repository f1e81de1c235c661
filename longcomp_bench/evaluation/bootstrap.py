"""Seeded bootstrap confidence intervals by agent resampling.

The headline numbers are difficulty-balanced means, so each replicate resamples agents with
replacement within each difficulty class (a stratified bootstrap: class sizes stay fixed, as the
balanced mean's definition needs every class it averages). A replicate's balanced mean is the mean
of its class means over the headline's classes, chosen once on the full sample
(``stratify.choose_headline_classes``): every replicate averages the same classes. Resampling n agents with replacement is drawn as the multiplicity of each agent
(``bincount`` of n uniform draws), then a (agents,) @ (agents, metrics) product.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Final

import numpy as np

from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES
from longcomp_bench.typing import Float64Array, StrArray

N_REPLICATES: Final = 1000
CONFIDENCE: Final = 0.95
REPLICATES_PER_BLOCK: Final = 50  # replicates drawn from one generator; blocks may run on threads


def bootstrap_rng(seed: int, stream: str, block: int = 0) -> np.random.Generator:
    """Generator of one block of replicates of one named stream (e.g. a split): no two share draws."""
    return np.random.default_rng([seed, zlib.crc32(stream.encode("utf-8")), block])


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
        # Float counts: an int64 @ float64 product skips BLAS and measured 20-30x slower.
        out[b] = (counts.astype(np.float64) @ values) / n
    return out


def bootstrap_balanced(
    values: Float64Array,
    difficulty_class: StrArray,
    *,
    n_replicates: int = N_REPLICATES,
    seed: int = 0,
    stream: str = "",
    threads: int = 1,
    classes: Sequence[str] | None = None,
) -> Float64Array:
    """Replicates of the difficulty-balanced means.

    Replicates come in blocks of ``REPLICATES_PER_BLOCK``, each block from its own generator
    (``bootstrap_rng(seed, stream, block)``), so the result does not depend on ``threads``.

    Args:
        values: (n, M) per-agent metric values of the scored agents, in ground-truth row order.
        difficulty_class: (n,) class of each agent; agents of no class do not enter balanced means.
        n_replicates: B.
        seed: base seed.
        stream: stream name (the split), mixed into the seed.
        threads: worker threads over blocks.
        classes: the classes every replicate averages (the headline's); None: the classes with
            an agent in ``difficulty_class`` (the paper's rule for one split).

    Returns:
        (B, M) balanced means per replicate; NaN when ``classes`` is empty or one has no agent.
    """
    if classes is None:
        classes = [c for c in DIFFICULTY_CLASSES if (difficulty_class == c).any()]
    members = [values[difficulty_class == c] for c in classes]
    out = np.full((n_replicates, values.shape[1]), np.nan)
    if not members or any(len(x) == 0 for x in members):
        return out

    def block(index: int) -> None:
        rng = bootstrap_rng(seed, stream, index)
        start = index * REPLICATES_PER_BLOCK
        count = min(REPLICATES_PER_BLOCK, n_replicates - start)
        per_class = [resampled_means(x, count, rng) for x in members]
        out[start : start + count] = np.mean(np.stack(per_class), axis=0)

    blocks = range(-(-n_replicates // REPLICATES_PER_BLOCK))
    if threads <= 1:
        for index in blocks:
            block(index)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            for job in [pool.submit(block, index) for index in blocks]:
                job.result()
    return out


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
