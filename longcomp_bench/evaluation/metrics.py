"""Per-agent displacement metrics in float64: minADE6, minFDE6, Brier-minFDE6 and MR@2m.

Definitions (``docs/evaluation.md``, "Metrics"; Argoverse 2 and WOMD conventions):

* ADE of a mode: mean L2 distance over the valid future steps; minADE = min over the K modes.
* FDE of a mode: L2 distance at the last valid future step; minFDE = min over the modes.
* Brier-minFDE = minFDE + (1 - p)^2, with p the probability of the min-FDE mode (the first such
  mode when several tie).
* Miss: minFDE > 2 m.

An agent with no valid future step gets NaN in every metric; the evaluator excludes and counts it.
Each agent's values depend on that agent's arrays only, never on the others in its batch, so any
batching gives the same values.

Two kernels compute the same thing (docs/evaluation.md, "Speed and memory"):

* ``compiled``: one fused pass per agent, compiled with numba (the ``fast`` extra). Each
  prediction is read once; distances and their sums are float64. The sum over the 80 steps is
  vectorized, so it is added in another order than the plain float64 pass: values agree with it
  to about 1e-15 relative (tested within 1e-9 m), and are bit-identical for any batching, order
  or thread count on one machine.
* ``numpy``: blocks of ``block_agents`` agents, several numpy passes over float64 work arrays;
  used when numba is not installed (about 5x slower).
"""

from __future__ import annotations

import functools
import importlib.util
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.core.geometry import last_valid_index
from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import MISS_THRESHOLD_M
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray, IntArray

BLOCK_AGENTS: Final = 128  # agents per numpy-kernel block: ~1 MB of float64 work arrays, cache resident
METRIC_COLUMNS: Final = 4  # min_ade, min_fde, brier_min_fde, miss (0/1)
KERNELS: Final = ("auto", "compiled", "numpy")  # "auto": compiled when numba is installed, else numpy
# Agents per call of the compiled kernel: the unit of work the threads share (a few MB of predictions).
COMPILED_RUN_AGENTS: Final = 2048

logger = logging.getLogger(__name__)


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


@functools.cache
def _compiled() -> Callable[..., None] | None:
    """The numba kernel (compiled on first use, cached on disk), or None without numba."""
    if importlib.util.find_spec("numba") is None:
        logger.warning(
            "numba is not installed: scoring with the numpy metric kernel, about 5x slower "
            "(pip install 'longcomp-bench[fast]' for the compiled one)"
        )
        return None
    from longcomp_bench.evaluation.compiled_metrics import metrics_kernel

    return metrics_kernel


def resolve_kernel(kernel: str) -> str:
    """The kernel that ``kernel`` ("auto", "compiled" or "numpy") stands for here.

    Raises:
        ConfigError: an unknown name, or "compiled" without numba installed.
    """
    if kernel not in KERNELS:
        raise ConfigError(f"metric kernel must be one of {KERNELS}, got {kernel!r}")
    if kernel == "numpy":
        return kernel
    available = _compiled() is not None
    if kernel == "compiled" and not available:
        raise ConfigError("the compiled metric kernel needs numba: pip install 'longcomp-bench[fast]'")
    return "compiled" if available else "numpy"


def _parallel(jobs: list[tuple[int, int]], run: Callable[[int, int], None], threads: int) -> None:
    """``run(lo, hi)`` for every job, on ``threads`` threads (the kernels release the GIL)."""
    if threads <= 1 or len(jobs) <= 1:
        for lo, hi in jobs:
            run(lo, hi)
        return
    with ThreadPoolExecutor(max_workers=min(threads, len(jobs))) as pool:
        for job in [pool.submit(run, lo, hi) for lo, hi in jobs]:
            job.result()


def agent_metrics(
    trajectories: FloatArray,
    probabilities: FloatArray,
    future: Float64Array,
    future_valid: BoolArray,
    *,
    rows: IntArray | None = None,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    block_agents: int = BLOCK_AGENTS,
    threads: int = 1,
    kernel: str = "auto",
) -> AgentMetrics:
    """Metrics of every agent, in float64.

    Args:
        trajectories: (B, K, 80, 2) predicted x/y in metres (float32 or float64), global frame.
        probabilities: (B, K) mode probabilities.
        future: (G, 80, 2) ground-truth x/y in metres; finite (0 at invalid steps). G = B unless
            ``rows`` is given.
        future_valid: (G, 80) validity of each ground-truth step.
        rows: (B,) row of ``future``/``future_valid`` of each agent (default: agent i is row i), so
            a ground truth is read in place instead of copied in submission order.
        miss_threshold_m: miss when minFDE exceeds this, metres.
        block_agents: agents per block of the numpy kernel; bounds its float64 work arrays to
            block_agents x K x 80 x 2.
        threads: worker threads over contiguous runs of agents (both kernels release the GIL);
            the values do not depend on it.
        kernel: "compiled" (numba), "numpy", or "auto" (compiled when numba is installed).

    Returns:
        The (B, 4) metric values and the (B,) finiteness of each agent's predictions.

    Raises:
        ConfigError: an unknown kernel, or "compiled" without numba.
    """
    n, k = trajectories.shape[:2]
    steps = trajectories.shape[2]
    if rows is None:
        rows = np.arange(n, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    values = np.empty((n, METRIC_COLUMNS), dtype=np.float64)
    finite = np.empty(n, dtype=bool)
    threads = max(1, threads)

    if resolve_kernel(kernel) == "compiled":
        compiled = _compiled()
        assert compiled is not None  # resolve_kernel checked it
        # The kernel walks each agent's predictions as one contiguous row of K x 80 x 2 values.
        traj = np.ascontiguousarray(trajectories)
        if traj.dtype not in (np.float32, np.float64):
            traj = traj.astype(np.float64)
        prob = (
            probabilities
            if probabilities.dtype in (np.float32, np.float64)
            else probabilities.astype(np.float64)
        )
        truth = np.ascontiguousarray(future, dtype=np.float64)
        truth_valid = np.ascontiguousarray(future_valid, dtype=bool)

        def run_compiled(lo: int, hi: int) -> None:
            compiled(
                traj[lo:hi],
                prob[lo:hi],
                truth,
                truth_valid,
                rows[lo:hi],
                float(miss_threshold_m),
                values[lo:hi],
                finite[lo:hi],
            )

        runs = [(lo, min(n, lo + COMPILED_RUN_AGENTS)) for lo in range(0, n, COMPILED_RUN_AGENTS)]
        _parallel(runs, run_compiled, threads)
        return AgentMetrics(values=values, finite=finite)

    def run_numpy(lo: int, hi: int) -> None:
        diff = np.empty((block_agents, k, steps, 2), dtype=np.float64)
        dist = np.empty((block_agents, k, steps), dtype=np.float64)
        # Non-finite submissions are reported through ``finite``, not through floating-point warnings.
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for s in range(lo, hi, block_agents):
                e = min(hi, s + block_agents)
                block_rows = rows[s:e]
                valid = future_valid[block_rows]
                weight = valid.astype(np.float64)
                # Index of the last valid step (any index for agents without one: their rows become NaN).
                last = last_valid_index(valid, missing=steps - 1)
                _block(
                    trajectories[s:e],
                    probabilities[s:e],
                    future[block_rows],
                    weight,
                    last,
                    weight.sum(axis=1),
                    miss_threshold_m,
                    values[s:e],
                    finite[s:e],
                    diff,
                    dist,
                )

    per = -(-n // (threads * block_agents)) * block_agents if n else 1
    _parallel([(lo, min(n, lo + per)) for lo in range(0, n, per)], run_numpy, threads)
    return AgentMetrics(values=values, finite=finite)
