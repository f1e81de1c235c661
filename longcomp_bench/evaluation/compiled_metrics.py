"""The fused metric kernel, compiled with numba (imported only when numba is installed).

One pass per agent reads each predicted coordinate once: for every mode, the distances to the
ground truth and their sum over the valid steps, in float64, and the distance at the last valid
step. ``fastmath`` allows only reassociation and fused multiply-adds (no assumption that values
are finite, which the finiteness check needs), so the sum over the 80 steps runs in SIMD lanes.
Compiled code is cached on disk (numba's ``cache=True``), so only the first use on a machine
pays the compilation (a few seconds). ``error_model="numpy"``: a division by a zero count gives
NaN/inf as in numpy instead of raising (those rows become NaN).

``longcomp_bench.evaluation.metrics.agent_metrics`` is the entry point; it documents the
definitions and prepares the arrays.
"""

from __future__ import annotations

import numba
import numpy as np

_FASTMATH = {"reassoc", "contract"}


@numba.njit(nogil=True, cache=True, fastmath=_FASTMATH, error_model="numpy")
def _mode_distance_sum(
    mode: np.ndarray, future_x: np.ndarray, future_y: np.ndarray, weight: np.ndarray
) -> float:  # pragma: no cover - compiled
    """Sum over steps of weight[t] * |mode[t] - future[t]|; mode is (2 T,) interleaved x/y."""
    total = 0.0
    for t in range(future_x.shape[0]):
        dx = np.float64(mode[2 * t]) - future_x[t]
        dy = np.float64(mode[2 * t + 1]) - future_y[t]
        # A NaN or inf reaches the sum even where the weight is 0 (0 * inf = NaN).
        total += weight[t] * np.sqrt(dx * dx + dy * dy)
    return total


@numba.njit(nogil=True, cache=True, fastmath=_FASTMATH, error_model="numpy")
def metrics_kernel(
    trajectories: np.ndarray,
    probabilities: np.ndarray,
    future: np.ndarray,
    future_valid: np.ndarray,
    rows: np.ndarray,
    miss_threshold_m: float,
    values: np.ndarray,
    finite: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Metrics of B agents into ``values`` (B, 4) and ``finite`` (B,).

    Args:
        trajectories: (B, K, T, 2) predictions, C-contiguous, float32 or float64, metres.
        probabilities: (B, K) mode probabilities.
        future: (G, T, 2) float64 ground truth, metres; agent i uses row ``rows[i]``.
        future_valid: (G, T) bool validity.
        rows: (B,) int64 ground-truth row of each agent.
        miss_threshold_m: miss when minFDE exceeds this, metres.
        values: (B, 4) float64 output: min_ade, min_fde, brier_min_fde, miss; NaN rows for agents
            without a valid step.
        finite: (B,) bool output: every predicted coordinate finite.
    """
    n, modes, steps = trajectories.shape[0], trajectories.shape[1], trajectories.shape[2]
    flat = trajectories.reshape(n, modes, 2 * steps)
    future_x = np.empty(steps)
    future_y = np.empty(steps)
    weight = np.empty(steps)
    for i in range(n):
        row = rows[i]
        count = 0.0
        last = 0
        for t in range(steps):
            future_x[t] = future[row, t, 0]
            future_y[t] = future[row, t, 1]
            if future_valid[row, t]:
                weight[t] = 1.0
                count += 1.0
                last = t
            else:
                weight[t] = 0.0
        ok = True
        min_ade = np.inf
        min_fde = np.inf
        best = 0
        for k in range(modes):
            total = _mode_distance_sum(flat[i, k], future_x, future_y, weight)
            if not np.isfinite(total):
                ok = False
            ade = total / count
            dx = np.float64(trajectories[i, k, last, 0]) - future_x[last]
            dy = np.float64(trajectories[i, k, last, 1]) - future_y[last]
            fde = np.sqrt(dx * dx + dy * dy)
            if ade < min_ade:
                min_ade = ade
            if fde < min_fde:  # strict: the first of tied modes wins
                min_fde = fde
                best = k
        finite[i] = ok
        if count == 0.0:
            for c in range(4):
                values[i, c] = np.nan
            continue
        miss_p = 1.0 - np.float64(probabilities[i, best])
        values[i, 0] = min_ade
        values[i, 1] = min_fde
        values[i, 2] = min_fde + miss_p * miss_p
        values[i, 3] = 1.0 if min_fde > miss_threshold_m else 0.0
