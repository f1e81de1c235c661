"""The history window of every agent of a scenario, gap-filled, with finite-difference kinematics.

This is the only view of the tracks that ego and social features see: it is cut at the current
step, so the future cannot leak into them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.features.config import AGENT_CATEGORIES, FeatureConfig
from longcomp_bench.features.geometry import fill_gaps, finite_difference, norm2
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.typing import BoolArray, Float64Array, Int64Array

_OTHER: Final = AGENT_CATEGORIES.index("OTHER")


@dataclass(frozen=True, eq=False)
class AgentHistory:
    """History window ``start..current`` of all ``A`` agents (``T`` steps, the last is the current one).

    Attributes:
        position: (A, T, 2) positions, gap-filled inside each agent's valid span, m.
        heading: (A, T) yaw, gap-filled, radians.
        valid: (A, T) steps inside the agent's valid span.
        raw_valid: (A, T) steps valid in the data (before gap filling).
        velocity: (A, T, 2) finite-difference velocity, m/s.
        velocity_valid: (A, T) where ``velocity`` is defined (span of at least two steps).
        speed: (A, T) norm of ``velocity``, m/s.
        category: (A,) index into ``AGENT_CATEGORIES``.
        size: (A, 2) box length and width at the current step, m (0 when invalid).
        start: first scenario step of the window.
    """

    position: Float64Array
    heading: Float64Array
    valid: BoolArray
    raw_valid: BoolArray
    velocity: Float64Array
    velocity_valid: BoolArray
    speed: Float64Array
    category: Int64Array
    size: Float64Array
    start: int

    @property
    def num_steps(self) -> int:
        """Steps in the history window."""
        return int(self.valid.shape[1])

    @classmethod
    def from_scenario(cls, scenario: Scenario, config: FeatureConfig) -> AgentHistory:
        """The history window of every track of ``scenario``, gaps filled, with derived velocities."""
        tracks = scenario.tracks
        current = scenario.current_time_index
        start = 0 if config.history_steps == 0 else max(0, current + 1 - config.history_steps)
        window = slice(start, current + 1)
        raw_valid = np.asarray(tracks.valid[:, window], dtype=bool)
        position = np.asarray(tracks.position[:, window, :2], dtype=np.float64)
        heading = np.asarray(tracks.heading[:, window], dtype=np.float64)
        # Values at invalid steps are meaningless (possibly NaN): neutralise them first.
        position = np.where(raw_valid[..., None], position, 0.0)
        heading = np.where(raw_valid, heading, 0.0)
        filled_position, filled_heading, valid = fill_gaps(position, heading, raw_valid)
        # float64 in, float64 out (asarray does not copy): the dtype the fields promise.
        position = np.asarray(filled_position, dtype=np.float64)
        heading = np.asarray(filled_heading, dtype=np.float64)
        velocity_any, velocity_valid = finite_difference(position, valid, config.step_seconds)
        velocity = np.asarray(velocity_any, dtype=np.float64)
        speed = np.asarray(norm2(velocity), dtype=np.float64)
        types = np.asarray(tracks.object_types).astype(str)
        category = np.full(types.shape[0], _OTHER, dtype=np.int64)
        for code, name in enumerate(AGENT_CATEGORIES):  # a loop over 4 type names, not over agents
            category[types == name] = code
        size = np.where(raw_valid[:, -1:], np.asarray(tracks.size[:, current, :2], dtype=np.float64), 0.0)
        return cls(
            position, heading, valid, raw_valid, velocity, velocity_valid, speed, category, size, start
        )
