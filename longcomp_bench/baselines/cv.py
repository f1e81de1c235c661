"""Constant-velocity baseline: extrapolate the last observed velocity for 8 s.

The velocity is the dataset's own velocity at the last valid history step; where that is not
finite it falls back to the finite difference of the last two valid positions. All six modes are
the same trajectory; the first one carries probability 1, so the evaluator's minimum over modes
picks a mode with p = 1 and Brier-minFDE equals minFDE.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from longcomp_bench.baselines.common import (
    DT,
    NUM_MODES,
    T_FUT,
    FocalAgents,
    Predictions,
    ScenarioSource,
    last_valid_index,
    predict_split,
)
from longcomp_bench.typing import BoolArray, Float32Array, FloatArray, Int64Array, StrArray


def last_state(
    history_xy: FloatArray, history_velocity: FloatArray, history_valid: BoolArray
) -> tuple[FloatArray, FloatArray, Int64Array]:
    """Position and velocity at the last valid history step of each agent.

    Args:
        history_xy: (N, T, 2) positions in metres.
        history_velocity: (N, T, 2) velocities in m/s.
        history_valid: (N, T) validity.

    Returns:
        position (N, 2) in metres, velocity (N, 2) in m/s, and the steps (N,) elapsed from that step to
        the current (last) step. Agents with no valid step get zeros.
    """
    n, t = history_valid.shape
    last = last_valid_index(history_valid)
    rows = np.arange(n)
    safe = np.maximum(last, 0)
    position = np.where((last >= 0)[:, None], history_xy[rows, safe], 0.0)
    velocity = history_velocity[rows, safe].astype(np.float64)
    # Fallback velocity: difference of the last two valid positions over their time gap.
    before = last_valid_index(history_valid & (np.arange(t)[None, :] < last[:, None]))
    gap = np.maximum(last - before, 1) * DT
    diff = (history_xy[rows, safe] - history_xy[rows, np.maximum(before, 0)]) / gap[:, None]
    diff = np.where((before >= 0)[:, None], diff, 0.0)
    velocity = np.where(np.isfinite(velocity).all(axis=1, keepdims=True), velocity, diff)
    velocity = np.where((last >= 0)[:, None], velocity, 0.0)
    elapsed = np.where(last >= 0, t - 1 - last, 0)
    return position.astype(np.float64), velocity, elapsed.astype(np.int64)


def constant_velocity(
    history_xy: FloatArray, history_velocity: FloatArray, history_valid: BoolArray, *, n_future: int = T_FUT
) -> tuple[Float32Array, Float32Array]:
    """Constant-velocity forecasts of N agents at once.

    Args:
        history_xy: (N, T_HIST, 2) positions in metres (the last index is the current step).
        history_velocity: (N, T_HIST, 2) velocities in m/s.
        history_valid: (N, T_HIST) validity.
        n_future: number of 0.1 s future steps.

    Returns:
        trajectories (N, 6, n_future, 2) float32 in the input frame (metres) and probabilities
        (N, 6) float32, ``[1, 0, 0, 0, 0, 0]``.
    """
    position, velocity, elapsed = last_state(history_xy, history_velocity, history_valid)
    steps = elapsed[:, None] + np.arange(1, n_future + 1)[None, :]
    track = position[:, None, :] + velocity[:, None, :] * (steps[..., None] * DT)
    trajectories = np.repeat(track[:, None], NUM_MODES, axis=1).astype(np.float32)
    probabilities = np.zeros((len(position), NUM_MODES), dtype=np.float32)
    probabilities[:, 0] = 1.0
    return trajectories, probabilities


@dataclass(frozen=True)
class ConstantVelocity:
    """The constant-velocity baseline as a forecaster (no parameters, no training)."""

    name: str = "constant_velocity"

    def __call__(self, agents: FocalAgents) -> tuple[Float32Array, Float32Array]:
        """(N, 6, 80, 2) constant-velocity trajectories and (N, 6) probabilities of ``agents``."""
        return constant_velocity(agents.history_xy, agents.history_velocity, agents.history_valid)

    def predict(self, source: ScenarioSource, scenario_ids: StrArray, track_ids: Int64Array) -> Predictions:
        """Forecast every agent of a split (``(N,)`` keys), streaming over its scenarios."""
        return predict_split(self, source, scenario_ids, track_ids)
