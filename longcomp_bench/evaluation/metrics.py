"""Per-agent displacement metrics in float64: minADE6, minFDE6, Brier-minFDE6 and MR@2m.

Definitions (algorithms.md section 8; Argoverse 2 and WOMD conventions):

* ADE of a mode: mean L2 distance over the valid future steps; minADE = min over the K modes.
* FDE of a mode: L2 distance at the last valid future step; minFDE = min over the modes.
* Brier-minFDE = minFDE + (1 - p)^2, with p the probability of the min-FDE mode (the first such
  mode when several tie).
* Miss: minFDE > 2 m.

An agent with no valid future step gets NaN in every metric; the evaluator excludes and counts it.
Each agent's values depend on that agent's arrays only, never on the others in its batch, so any
batching gives the same values.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.evaluation.constants import FUTURE_STEPS, MISS_THRESHOLD_M, NUM_MODES
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray

BLOCK_AGENTS: Final = 128  # agents per kernel block: ~1 MB of float64 work arrays, cache resident
METRIC_COLUMNS: Final = 4  # min_ade, min_fde, brier_min_fde, miss (0/1)


@dataclass(frozen=True)
class AgentMetrics:
    """Metric values of ``B`` agents.

    Attributes:
        values: (B, 4) float64 columns min_ade, min_fde, brier_min_fde (metres) and miss (0 or 1);
            NaN rows for agents without a valid future step.
        finite: (B,) whether all of an agent's predicted coordinates were finite.
    """

    values: Float64Array
    finite: BoolArray


def _block(
    pred: FloatArray,
    prob: FloatArray,
    future: Float64Array,
    weight: Float64Array,
    last: np.ndarray,
    count: Float64Array,
    miss_threshold_m: float,
    out: Float64Array,
    finite: BoolArray,
    diff: Float64Array,
    dist: Float64Array,
) -> None:
    b = len(pred)
    d, r = diff[:b], dist[:b]
    np.subtract(pred, future[:, None], out=d)
    np.multiply(d, d, out=d)
    np.add(d[..., 0], d[..., 1], out=r)
    np.sqrt(r, out=r)
    fde = r[np.arange(b), :, last]  # (b, K) distance at the last valid step
    np.multiply(r, weight[:, None, :], out=r)
    # A NaN or inf anywhere in a mode reaches that mode's sum (inf * 0 = NaN), so the sums also
    # tell which agents submitted non-finite values, without a separate pass over the data.
    ade_sum = r.sum(axis=2)
    finite[:] = np.isfinite(ade_sum).all(axis=1)
    ade = ade_sum / count[:, None]
    best = np.argmin(fde, axis=1)
    min_fde = fde[np.arange(b), best]
    p_best = prob[np.arange(b), best].astype(np.float64)
    out[:, 0] = ade.min(axis=1)
    out[:, 1] = min_fde
    out[:, 2] = min_fde + (1.0 - p_best) ** 2
    out[:, 3] = min_fde > miss_threshold_m
    out[count == 0] = np.nan


def agent_metrics(
    trajectories: FloatArray,
    probabilities: FloatArray,
    future: Float64Array,
    future_valid: BoolArray,
    *,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    block_agents: int = BLOCK_AGENTS,
    threads: int = 1,
) -> AgentMetrics:
    """Metrics of every agent, computed block by block in float64.

    Args:
        trajectories: (B, K, 80, 2) predicted x/y in metres (float32 or float64), global frame.
        probabilities: (B, K) mode probabilities.
        future: (B, 80, 2) ground-truth x/y in metres; finite (0 at invalid steps).
        future_valid: (B, 80) validity of each ground-truth step.
        miss_threshold_m: miss when minFDE exceeds this, metres.
        block_agents: agents per block; bounds the float64 work arrays to block_agents x K x 80 x 2.
        threads: worker threads over contiguous runs of blocks (numpy releases the GIL); the values
            do not depend on it.

    Returns:
        The (B, 4) metric values and the (B,) finiteness of each agent's predictions.
    """
    n, k = trajectories.shape[:2]
    steps = trajectories.shape[2]
    weight = future_valid.astype(np.float64)
    count = weight.sum(axis=1)
    # Index of the last valid step (0 for agents without one; their rows become NaN).
    last = steps - 1 - np.argmax(future_valid[:, ::-1], axis=1)
    values = np.empty((n, 4), dtype=np.float64)
    finite = np.empty(n, dtype=bool)

    def run(lo: int, hi: int) -> None:
        diff = np.empty((block_agents, k, steps, 2), dtype=np.float64)
        dist = np.empty((block_agents, k, steps), dtype=np.float64)
        # Non-finite submissions are reported through ``finite``, not through floating-point warnings.
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            _run_blocks(lo, hi, diff, dist)

    def _run_blocks(lo: int, hi: int, diff: Float64Array, dist: Float64Array) -> None:
        for s in range(lo, hi, block_agents):
            e = min(hi, s + block_agents)
            _block(
                trajectories[s:e],
                probabilities[s:e],
                future[s:e],
                weight[s:e],
                last[s:e],
                count[s:e],
                miss_threshold_m,
                values[s:e],
                finite[s:e],
                diff,
                dist,
            )

    threads = max(1, min(threads, -(-n // block_agents)))
    if threads == 1:
        run(0, n)
    else:
        per = -(-n // (threads * block_agents)) * block_agents
        with ThreadPoolExecutor(max_workers=threads) as pool:
            for job in [pool.submit(run, lo, min(n, lo + per)) for lo in range(0, n, per)]:
                job.result()
    return AgentMetrics(values=values, finite=finite)


def expected_shapes(n: int) -> dict[str, tuple[int, ...]]:
    """The array shapes ``agent_metrics`` takes for ``n`` agents (used in self-describing formats)."""
    return {
        "trajectories": (n, NUM_MODES, FUTURE_STEPS, 2),
        "probabilities": (n, NUM_MODES),
        "future": (n, FUTURE_STEPS, 2),
        "future_valid": (n, FUTURE_STEPS),
    }
