"""Kalman difficulty (UniTraj-compatible): the error of a simple Kalman forecast at 2, 4 and 6 s.

This is the only part of the characterization stage that reads the future: the difficulty is a
label, like the ground truth, never a model input.
"""

from __future__ import annotations

from typing import Final

import numpy as np

# The class names (easy, medium, hard, plus none for agents without a 6 s value) are the kernel's.
from longcomp_bench.core.constants import DIFFICULTY_CLASSES as DIFFICULTY_CLASSES
from longcomp_bench.core.constants import DIFFICULTY_LABELS as DIFFICULTY_LABELS
from longcomp_bench.core.geometry import last_valid_index
from longcomp_bench.features.geometry import norm2
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray, StrArray

HORIZONS_STEPS: Final = (20, 40, 60)  # 2, 4, 6 s at 10 Hz
PROCESS_NOISE: Final = 1e-5  # Q, m^2
MEASUREMENT_NOISE: Final = 1e-4  # R, m^2
CLASS_THRESHOLDS: Final = (30.0, 60.0)  # m: easy < 30 <= medium < 60 <= hard (6 s value)
UNDEFINED: Final = -1.0


def kalman_difficulty(
    history: FloatArray,
    history_valid: BoolArray,
    future: FloatArray,
    future_valid: BoolArray,
    *,
    horizons: tuple[int, ...] = HORIZONS_STEPS,
    process_noise: float = PROCESS_NOISE,
    measurement_noise: float = MEASUREMENT_NOISE,
) -> Float64Array:
    """Kalman-filter final displacement error at 2, 4 and 6 s, for every agent at once.

    Per agent: the trailing run of consecutive valid history steps (ending at the current step)
    is filtered per axis with a fixed velocity (the run's mean displacement per step); the state is
    then extrapolated ``h`` steps and compared with the ground truth at future index ``h - 1``.

    Args:
        history: (N, T_hist, 2) positions in metres, any fixed frame; the last step is the current one.
        history_valid: (N, T_hist) validity of each history step.
        future: (N, T_fut, 2) ground-truth future positions in metres.
        future_valid: (N, T_fut) validity of each future step.
        horizons: forecast horizons in steps after the current step.
        process_noise: Q of the filter.
        measurement_noise: R of the filter.

    Returns:
        (N, len(horizons)) errors in metres; -1 where a horizon is undefined: a run shorter than
        2 steps, a last valid future index below ``h - 1``, an invalid ground truth at ``h - 1``,
        or an undefined shorter horizon (the values are nested).
    """
    history = np.asarray(history, dtype=np.float64)[..., :2]
    future = np.asarray(future, dtype=np.float64)[..., :2]
    history_valid = np.asarray(history_valid, dtype=bool)
    future_valid = np.asarray(future_valid, dtype=bool)
    n, num_hist = history_valid.shape
    if num_hist == 0:
        return np.full((n, len(horizons)), UNDEFINED)
    # Length of the trailing valid run: steps after the last invalid one.
    steps = np.arange(num_hist)
    last_invalid = np.where(~history_valid, steps, -1).max(axis=1, initial=-1)
    run_start = last_invalid + 1
    run_length = num_hist - run_start
    has_run = run_length >= 2
    rows = np.arange(n)
    first = history[rows, np.minimum(run_start, num_hist - 1)]
    last = history[:, -1]
    velocity = np.where(has_run[:, None], (last - first) / np.maximum(run_length - 1, 1)[:, None], 0.0)

    # The filter, one history step at a time over all agents; P and Pv are the same on both axes.
    x = first.copy()
    p = np.ones(n)
    pv = np.ones(n)
    for t in range(num_hist):
        active = has_run & (t > run_start)
        z = history[:, t]
        x_pred = x + velocity
        p_pred = p + pv + process_noise
        pv_pred = pv + process_noise
        gain = p_pred / (p_pred + measurement_noise)
        x_new = x_pred + gain[:, None] * (z - x_pred)
        p_new = p_pred - gain * p_pred
        gain_v = pv_pred / (pv_pred + measurement_noise)
        pv_new = pv_pred - gain_v * pv_pred
        x = np.where(active[:, None], x_new, x)
        p = np.where(active, p_new, p)
        pv = np.where(active, pv_new, pv)

    last_future = last_valid_index(future_valid)
    out = np.full((n, len(horizons)), UNDEFINED)
    defined = has_run.copy()
    num_fut = future_valid.shape[1]
    for j, h in enumerate(horizons):
        idx = h - 1
        if idx >= num_fut:
            defined = np.zeros(n, dtype=bool)
            continue
        defined = defined & (last_future >= idx) & future_valid[:, idx]
        forecast = x + velocity * h
        error = norm2(forecast - future[:, idx])
        out[:, j] = np.where(defined, error, UNDEFINED)
    return out


def kalman_mean(kalman: FloatArray) -> Float64Array:
    """(N,) mean of the defined horizons of an (N, H) difficulty array; -1 when none is defined."""
    kalman = np.asarray(kalman, dtype=np.float64)
    ok = kalman >= 0
    count = ok.sum(axis=1)
    total = np.where(ok, kalman, 0.0).sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), UNDEFINED)


def difficulty_class(kalman: FloatArray, thresholds: tuple[float, float] = CLASS_THRESHOLDS) -> StrArray:
    """UniTraj difficulty class of each agent from its 6 s (last column) Kalman value.

    Args:
        kalman: (N, 3) Kalman difficulty in metres (-1 = undefined).
        thresholds: easy/medium and medium/hard bounds, metres.

    Returns:
        (N,) ``easy`` [0, 30), ``medium`` [30, 60), ``hard`` [60, inf) or ``none`` (undefined).
    """
    value = np.asarray(kalman, dtype=np.float64)[:, -1]
    code = np.where(value < 0, 3, np.where(value < thresholds[0], 0, np.where(value < thresholds[1], 1, 2)))
    return np.asarray(DIFFICULTY_LABELS, dtype=str)[code]
