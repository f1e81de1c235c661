"""Six-mode Kalman baseline: a constant-velocity Kalman filter, then six kinematic roll-outs.

The filter (``filterpy.kalman.KalmanFilter``, state ``[x, y, vx, vy]``, measurements of position
and velocity) smooths the history. Agents that share a history validity pattern share the filter's
covariance and gain, so each pattern runs one filter whose state is a ``(4, n)`` matrix holding all
of its agents: the filter is vectorized over agents, and the loop runs over the (few) patterns.

From the filtered state at the current step, each mode integrates a unicycle with constant
longitudinal acceleration ``a`` and yaw rate ``w`` (speed clipped at 0, no reversing). Mode
probabilities decrease with the deviation from constant velocity,
``p_k ∝ exp(-d_k / temperature)`` with ``d_k = sqrt((a_k / a_scale)^2 + (w_k / w_scale)^2)``.
The default modes (our choice; the paper does not define this baseline) are constant velocity,
mild braking, mild acceleration, braking left and right turns, and a hard stop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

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
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError
from longcomp_bench.typing import BoolArray, Float32Array, Float64Array, FloatArray, Int64Array, StrArray

# (longitudinal acceleration m/s^2, yaw rate rad/s) of each mode; the first is constant velocity.
DEFAULT_MODES: Final = ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (-1.0, 0.2), (-1.0, -0.2), (-3.0, 0.0))


@dataclass(frozen=True)
class KalmanConfig(ConfigBase):
    """Settings of the Kalman baseline.

    Attributes:
        position_std_m: measurement noise of positions, metres.
        velocity_std_mps: measurement noise of velocities, m/s.
        accel_noise_mps2: white-noise acceleration of the process model, m/s^2.
        modes: six (acceleration m/s^2, yaw rate rad/s) pairs.
        accel_scale_mps2: acceleration that counts as one unit of deviation, m/s^2.
        yaw_rate_scale_radps: yaw rate that counts as one unit of deviation, rad/s.
        temperature: softness of the probabilities over deviations.
        min_speed_for_heading_mps: below this speed the roll-out heading is the recorded yaw
            instead of the direction of the filtered velocity.
    """

    position_std_m: float = 0.5
    velocity_std_mps: float = 0.5
    accel_noise_mps2: float = 2.0
    modes: tuple[tuple[float, float], ...] = DEFAULT_MODES
    accel_scale_mps2: float = 2.0
    yaw_rate_scale_radps: float = 0.2
    temperature: float = 1.0
    min_speed_for_heading_mps: float = 0.5

    def __post_init__(self) -> None:
        if len(self.modes) != NUM_MODES:
            raise ConfigError(f"KalmanConfig.modes has {len(self.modes)} modes, expected {NUM_MODES}")
        if min(self.position_std_m, self.velocity_std_mps, self.accel_noise_mps2) <= 0:
            raise ConfigError("KalmanConfig noise levels must be positive")
        if min(self.accel_scale_mps2, self.yaw_rate_scale_radps, self.temperature) <= 0:
            raise ConfigError("KalmanConfig scales and temperature must be positive")

    def mode_probabilities(self) -> Float64Array:
        """(6,) probabilities of the modes, decreasing with their deviation from constant velocity."""
        modes = np.asarray(self.modes, dtype=np.float64)
        deviation = np.hypot(modes[:, 0] / self.accel_scale_mps2, modes[:, 1] / self.yaw_rate_scale_radps)
        weights = np.exp(-(deviation - deviation.min()) / self.temperature)
        return weights / weights.sum()


def _measured_velocity(
    history_xy: FloatArray, history_velocity: FloatArray, history_valid: BoolArray
) -> Float64Array:
    """(N, T, 2) recorded velocities, with non-finite ones replaced by backward differences of positions."""
    velocity = np.asarray(history_velocity, dtype=np.float64).copy()
    diff = np.zeros_like(velocity)
    pair = history_valid[:, 1:] & history_valid[:, :-1]
    diff[:, 1:] = np.where(pair[..., None], (history_xy[:, 1:] - history_xy[:, :-1]) / DT, 0.0)
    diff[:, 0] = diff[:, 1] if velocity.shape[1] > 1 else 0.0
    return np.where(np.isfinite(velocity), velocity, diff)


def _make_filter(config: KalmanConfig, n: int) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=4)
    kf.F = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)
    kf.H = np.eye(4)
    r = (
        np.array(
            [config.position_std_m, config.position_std_m, config.velocity_std_mps, config.velocity_std_mps]
        )
        ** 2
    )
    kf.R = np.diag(r)
    kf.P = np.diag(r)
    # State order is [x, y, vx, vy]; block_size=2 with order_by_dim=False interleaves to match it.
    kf.Q = Q_discrete_white_noise(
        dim=2, dt=DT, var=config.accel_noise_mps2**2, block_size=2, order_by_dim=False
    )
    kf.x = np.zeros((4, n))
    return kf


def filter_states(
    history_xy: FloatArray,
    history_velocity: FloatArray,
    history_valid: BoolArray,
    config: KalmanConfig = KalmanConfig(),
) -> tuple[Float64Array, Float64Array]:
    """Filtered position and velocity at the current (last) history step of every agent.

    Args:
        history_xy: (N, T, 2) positions in metres.
        history_velocity: (N, T, 2) velocities in m/s.
        history_valid: (N, T) validity.
        config: filter settings.

    Returns:
        position (N, 2) in metres and velocity (N, 2) in m/s at the current step. Agents without any
        valid step get zeros.
    """
    history_xy = np.asarray(history_xy, dtype=np.float64)
    history_valid = np.asarray(history_valid, dtype=bool)
    n, t = history_valid.shape
    velocity = _measured_velocity(history_xy, history_velocity, history_valid)
    # The filter runs around each agent's last valid position, keeping global coordinates out of it.
    last = last_valid_index(history_valid)
    anchor = np.where((last >= 0)[:, None], history_xy[np.arange(n), np.maximum(last, 0)], 0.0)
    z_all = np.concatenate([history_xy - anchor[:, None, :], velocity], axis=-1)  # (N, T, 4)
    z_all = np.where(history_valid[..., None], z_all, 0.0)
    out = np.zeros((n, 4))
    patterns, inverse = np.unique(history_valid, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for p, pattern in enumerate(patterns):
        if not pattern.any():
            continue
        members = np.flatnonzero(inverse == p)
        first = int(np.argmax(pattern))
        kf = _make_filter(config, len(members))
        kf.x = z_all[members, first].T.copy()
        for step in range(first + 1, t):
            kf.predict()
            if pattern[step]:
                kf.update(z_all[members, step].T, H=kf.H)
        out[members] = kf.x.T
    position = np.where((last >= 0)[:, None], out[:, :2] + anchor, 0.0)
    return position, out[:, 2:]


def rollout(
    position: FloatArray,
    velocity: FloatArray,
    heading: FloatArray,
    modes: FloatArray,
    *,
    n_future: int = T_FUT,
) -> Float64Array:
    """Unicycle roll-outs with constant acceleration and yaw rate, for every agent and mode at once.

    Args:
        position: (N, 2) start positions in metres.
        velocity: (N, 2) start velocities in m/s (only the speed is used).
        heading: (N,) start headings in radians.
        modes: (K, 2) (acceleration m/s^2, yaw rate rad/s) pairs.
        n_future: number of 0.1 s steps.

    Returns:
        (N, K, n_future, 2) positions in metres, the frame of ``position``.
    """
    speed0 = np.hypot(velocity[:, 0], velocity[:, 1])[:, None, None]
    accel = modes[None, :, 0, None]
    yaw_rate = modes[None, :, 1, None]
    mid_time = (np.arange(n_future) + 0.5)[None, None, :] * DT  # midpoint rule per step
    speed = np.maximum(speed0 + accel * mid_time, 0.0)
    yaw = heading[:, None, None] + yaw_rate * mid_time
    step = np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=-1) * DT
    return position[:, None, None, :] + np.cumsum(step, axis=2)


def kalman_forecast(
    history_xy: FloatArray,
    history_velocity: FloatArray,
    history_heading: FloatArray,
    history_valid: BoolArray,
    config: KalmanConfig = KalmanConfig(),
    *,
    n_future: int = T_FUT,
) -> tuple[Float32Array, Float32Array]:
    """Six-mode Kalman forecasts of N agents.

    Args:
        history_xy: (N, T_HIST, 2) positions in metres (last index = current step).
        history_velocity: (N, T_HIST, 2) velocities in m/s.
        history_heading: (N, T_HIST) yaw in radians.
        history_valid: (N, T_HIST) validity.
        config: filter and mode settings.
        n_future: number of 0.1 s future steps.

    Returns:
        trajectories (N, 6, n_future, 2) float32 in the input frame (metres) and probabilities
        (N, 6) float32 summing to 1.
    """
    position, velocity = filter_states(history_xy, history_velocity, history_valid, config)
    n = len(position)
    last = np.maximum(last_valid_index(history_valid), 0)
    recorded = np.nan_to_num(np.asarray(history_heading, np.float64)[np.arange(n), last])
    moving = np.hypot(velocity[:, 0], velocity[:, 1]) >= config.min_speed_for_heading_mps
    heading = np.where(moving, np.arctan2(velocity[:, 1], velocity[:, 0]), recorded)
    trajectories = rollout(
        position, velocity, heading, np.asarray(config.modes, np.float64), n_future=n_future
    )
    probabilities = np.broadcast_to(config.mode_probabilities(), (n, NUM_MODES))
    return trajectories.astype(np.float32), probabilities.astype(np.float32)


@dataclass(frozen=True)
class KalmanBaseline:
    """The six-mode Kalman baseline as a forecaster (no training)."""

    config: KalmanConfig = KalmanConfig()
    name: str = "kalman"

    def __call__(self, agents: FocalAgents) -> tuple[Float32Array, Float32Array]:
        """(N, 6, 80, 2) Kalman roll-outs and (N, 6) probabilities of ``agents``."""
        return kalman_forecast(
            agents.history_xy,
            agents.history_velocity,
            agents.history_heading,
            agents.history_valid,
            self.config,
        )

    def predict(self, source: ScenarioSource, scenario_ids: StrArray, track_ids: Int64Array) -> Predictions:
        """Forecast every agent of a split (``(N,)`` keys), streaming over its scenarios."""
        return predict_split(self, source, scenario_ids, track_ids)
