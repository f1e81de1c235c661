"""The configuration of the characterization stage, with every constant of the reference sheet."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError

GEOMETRY_TYPES: Final = (
    "leading",
    "trailing",
    "head_on",
    "parallel_left",
    "parallel_right",
    "opposite_left",
    "opposite_right",
    "crossing_left",
    "crossing_right",
)
DEVICE_TYPES: Final = ("stop_sign", "crosswalk", "traffic_light", "speed_bump")
LANE_CATEGORIES: Final = ("FREEWAY", "SURFACE_STREET", "BIKE_LANE", "UNDEFINED")
LIGHT_CATEGORIES: Final = ("UNKNOWN", "RED", "YELLOW", "GREEN")
AGENT_CATEGORIES: Final = ("VEHICLE", "PEDESTRIAN", "CYCLIST", "OTHER")
AGENT_SELECTIONS: Final = ("tracks_to_predict", "all")


@dataclass(frozen=True)
class FeatureConfig(ConfigBase):
    """Constants of ego/social characterization and Kalman difficulty (defaults: ``docs/features.md``).

    Attributes:
        history_steps: number of history steps used, ending at the current step (WOMD: 11);
            ``0`` uses the whole history. Longer histories are cut so that every dataset is
            summarised over the same duration.
        step_seconds: sampling period used for finite differences, s.
        curvature_min_speed: below this speed curvature is set to 0 (yaw rate / speed is noise), m/s.
        lane_max_heading_deg: largest heading difference to a lane for an assignment, degrees.
        lane_max_lateral: largest distance to a lane centre line for an assignment, m.
        lane_candidates: lane points examined per query (nearest neighbours in the KD-tree).
        lane_max_spacing: lane centre lines are resampled so that points are at most this far apart, m.
        frenet_predecessors / frenet_successors: lanes chained before / after the assigned lane
            for the Frenet coordinates of the history.
        frenet_margin: arc length kept beyond the history's extent along the lane, m.
        frenet_max_reach: longest stretch of lane behind the final position that the history is
            projected on, m (bounds the work when a track's history holds a jump).
        social_radius: radius of the density counts and of the interacting agents, m.
        stationary_speed: agents with mean history speed at or below this are stationary, m/s.
        geometry_heading_deg: heading tolerance of the collinear/parallel/opposite classes, degrees.
        geometry_lateral: lateral half-width of the collinear classes, m.
        conflict_horizon: constant-velocity extrapolation horizon of the conflict point, s.
        conflict_step: time resolution of that extrapolation, s.
        ttcp_min_speed: speed floor in the time-to-conflict-point, m/s.
        kalman_horizons: Kalman forecast horizons in steps after the current step (2, 4, 6 s).
        kalman_process_noise / kalman_measurement_noise: the filter's Q and R.
        difficulty_thresholds: 6 s Kalman error bounds of the easy / medium classes, m.
    """

    history_steps: int = 11
    step_seconds: float = 0.1
    curvature_min_speed: float = 0.5
    lane_max_heading_deg: float = 30.0
    lane_max_lateral: float = 6.5
    lane_candidates: int = 64
    lane_max_spacing: float = 1.0
    frenet_predecessors: int = 3
    frenet_successors: int = 3
    frenet_margin: float = 5.0
    frenet_max_reach: float = 150.0
    social_radius: float = 50.0
    stationary_speed: float = 0.25
    geometry_heading_deg: float = 30.0
    geometry_lateral: float = 3.25
    conflict_horizon: float = 10.0
    conflict_step: float = 0.1
    ttcp_min_speed: float = 0.1
    kalman_horizons: tuple[int, int, int] = (20, 40, 60)
    kalman_process_noise: float = 1e-5
    kalman_measurement_noise: float = 1e-4
    difficulty_thresholds: tuple[float, float] = (30.0, 60.0)

    def __post_init__(self) -> None:
        positive = (
            "step_seconds",
            "lane_max_heading_deg",
            "lane_max_lateral",
            "lane_max_spacing",
            "frenet_max_reach",
            "social_radius",
            "geometry_heading_deg",
            "geometry_lateral",
            "conflict_horizon",
            "conflict_step",
            "ttcp_min_speed",
            "kalman_measurement_noise",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"FeatureConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.history_steps < 0:
            raise ConfigError(f"FeatureConfig.history_steps must be >= 0, got {self.history_steps}")
        if self.lane_candidates < 1:
            raise ConfigError(f"FeatureConfig.lane_candidates must be >= 1, got {self.lane_candidates}")
        if self.frenet_predecessors < 0 or self.frenet_successors < 0:
            raise ConfigError("FeatureConfig.frenet_predecessors/successors must be >= 0")
        if (
            len(self.kalman_horizons) != 3
            or list(self.kalman_horizons) != sorted(self.kalman_horizons)
            or self.kalman_horizons[0] < 1
        ):
            raise ConfigError(
                f"FeatureConfig.kalman_horizons must be 3 increasing positive step counts, "
                f"got {self.kalman_horizons}"
            )
        lo, hi = self.difficulty_thresholds
        if not 0 < lo < hi:
            raise ConfigError(
                f"FeatureConfig.difficulty_thresholds must satisfy 0 < easy < medium, "
                f"got {self.difficulty_thresholds}"
            )
