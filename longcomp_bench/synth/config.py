"""Configuration of the synthetic WOMD-like generator: one frozen dataclass per concern.

The paper says nothing about synthetic data; every default below is our
choice, tuned so that summary statistics fall in the range of real WOMD scenarios (see
``docs/synthetic_data.md`` for the side-by-side table). Ranges are ``(low, high)`` tuples drawn
uniformly unless a docstring says otherwise.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Final

from longcomp_bench.core.config import ConfigBase, field_default
from longcomp_bench.core.constants import CURRENT_INDEX, DEFAULT_DATASET, NUM_STEPS
from longcomp_bench.errors import ConfigError

SYNTH_DATASET: Final = DEFAULT_DATASET  # the generator writes the default dataset
SYNTH_VERSION: Final = "v1.0"  # the default generator's version; bump whenever a change alters its scenarios
# Generator versions: the scenario ``version`` string of each. ``SynthConfig.preset(name)`` builds them.
GENERATOR_VERSIONS: Final = {"v1": SYNTH_VERSION, "v2": "v2.0"}
DEFAULT_GENERATOR: Final = "v1"

LAYOUTS: Final = ("intersection4", "intersection3", "corridor", "arterial", "freeway")
EVENT_TYPES: Final = (
    "hard_braking",
    "cut_in",
    "red_light_running",
    "stop_sign_running",
    "u_turn",
    "near_conflict",
    "erratic_pedestrian",
    "jaywalking",
    "speeding",
    # Manoeuvres added by generator v2 (rate 0 in v1).
    "queue_braking",
    "launch",
    "fast_turn",
    "fast_cyclist",
)
# Fields added after v1.0 carry this metadata. ``to_dict`` leaves them out while they hold their
# default, so every v1 configuration keeps the dict (and fingerprint) it had before they existed.
_SINCE_V2: Final = {"since": "v2"}


@dataclass(frozen=True)
class MapConfig:
    """Procedural road networks.

    Attributes:
        layout_weights: relative frequency of each layout in ``LAYOUTS`` order.
        signal_prob_4way / signal_prob_3way: share of signalised junctions (else stop-controlled).
        protected_left_prob: share of signalised 4-way junctions with a leading left-arrow phase.
        lane_width_m: car lane width range, m.
        bike_lane_width_m: bike lane width range, m.
        median_width_m: median width range of freeways, m.
        point_spacing_m: spacing of map polyline points, m (WOMD: 0.5).
        arm_length_m: length of the roads leaving a junction towards the map edge, m.
        corridor_spacing_m: distance between the two junctions of a corridor, m.
        road_length_m: length of the arterial and freeway layouts, m.
        lane_piece_m: length range of the pieces a road lane is split into (WOMD lanes are short), m.
        lanes_main / lanes_minor / lanes_freeway: lanes per direction ranges (inclusive).
        bend_prob: probability that a road leaving a junction bends.
        max_bend_deg: largest heading change of a bend, deg.
        min_curve_radius_m: smallest radius of a surface-street bend, m.
        min_freeway_radius_m: smallest radius of a freeway bend, m.
        bike_lane_prob: probability that a surface road carries a bike lane on each side.
        parking_prob: probability that a surface road side has a parking strip.
        parking_width_m: width of a parking strip, m.
        crosswalk_prob: probability of a crosswalk on each junction arm.
        midblock_crosswalk_prob: probability of a mid-block crosswalk on a surface road.
        speed_bump_prob: probability of a speed bump on a surface road (minor roads; main roads
            at 40% of it).
        driveways_per_100m: mean driveways per 100 m of road side (surface roads).
        main_speed_limits_mph / minor_speed_limits_mph / freeway_speed_limits_mph: choices, mph.
        corner_radius_m: curb radius at junction corners, m.
        crosswalk_depth_m: crosswalk width along the road, m.
        sidewalk_offset_m: distance of the walking line beyond the road edge, m.
        max_grade: largest ground slope (z rises linearly over the map), m/m.
        max_offset_m: the map is translated by up to this much (WOMD frames are km away), m.
    """

    layout_weights: tuple[float, ...] = (0.32, 0.24, 0.2, 0.14, 0.1)
    signal_prob_4way: float = 0.5
    signal_prob_3way: float = 0.3
    protected_left_prob: float = 0.3
    lane_width_m: tuple[float, float] = (3.3, 3.8)
    bike_lane_width_m: tuple[float, float] = (1.5, 2.0)
    median_width_m: tuple[float, float] = (2.0, 6.0)
    point_spacing_m: float = 0.5
    arm_length_m: tuple[float, float] = (90.0, 150.0)
    corridor_spacing_m: tuple[float, float] = (90.0, 150.0)
    road_length_m: tuple[float, float] = (260.0, 360.0)
    lane_piece_m: tuple[float, float] = (10.0, 35.0)
    lanes_main: tuple[int, int] = (1, 3)
    lanes_minor: tuple[int, int] = (1, 2)
    lanes_freeway: tuple[int, int] = (2, 4)
    bend_prob: float = 0.4
    max_bend_deg: float = 35.0
    min_curve_radius_m: float = 60.0
    min_freeway_radius_m: float = 350.0
    bike_lane_prob: float = 0.25
    parking_prob: float = 0.65
    parking_width_m: float = 2.4
    crosswalk_prob: float = 0.75
    midblock_crosswalk_prob: float = 0.3
    speed_bump_prob: float = 0.3
    driveways_per_100m: float = 1.2
    main_speed_limits_mph: tuple[float, ...] = (25.0, 30.0, 35.0, 40.0, 45.0)
    minor_speed_limits_mph: tuple[float, ...] = (15.0, 20.0, 25.0, 30.0)
    freeway_speed_limits_mph: tuple[float, ...] = (55.0, 60.0, 65.0)
    corner_radius_m: tuple[float, float] = (3.0, 6.0)
    crosswalk_depth_m: tuple[float, float] = (3.0, 4.5)
    sidewalk_offset_m: tuple[float, float] = (1.5, 3.0)
    max_grade: float = 0.03
    max_offset_m: float = 6000.0


@dataclass(frozen=True)
class TrafficConfig:
    """How many agents of each kind populate a map.

    Attributes:
        vehicle_gap_m: range of the scenario's mean extra gap between spawned vehicles in a
            lane (drawn once per scenario; smaller = denser traffic), m.
        min_spawn_gap_m: bumper-to-bumper gap always kept at spawn, m.
        spawn_headway_s: time headway at the speed limit added to every spawn gap, s.
        turn_weights: relative weight of straight / right / left at a junction.
        truck_prob: share of long vehicles (trucks, buses) among moving vehicles.
        parking_occupancy: range of the share of occupied parking spots (per scenario).
        driveway_parked_prob: probability that a driveway holds a parked vehicle.
        pedestrians_per_scenario: range of the mean number of pedestrians on surface layouts.
        standing_pedestrian_share: share of pedestrians that stand still.
        crossing_pedestrian_share: share of moving pedestrians that cross at a crosswalk.
        cyclists_per_scenario: range of the mean number of cyclists on surface layouts.
        max_agents: hard cap of tracks per scenario (WOMD: 128).
    """

    vehicle_gap_m: tuple[float, float] = (3.0, 40.0)
    min_spawn_gap_m: float = 2.5
    spawn_headway_s: float = 1.0
    turn_weights: tuple[float, float, float] = (0.6, 0.2, 0.2)
    truck_prob: float = 0.06
    parking_occupancy: tuple[float, float] = (0.3, 0.85)
    driveway_parked_prob: float = 0.3
    pedestrians_per_scenario: tuple[float, float] = (4.0, 30.0)
    standing_pedestrian_share: float = 0.35
    crossing_pedestrian_share: float = 0.45
    cyclists_per_scenario: tuple[float, float] = (0.5, 5.0)
    max_agents: int = 128


@dataclass(frozen=True)
class BehaviorConfig:
    """Intelligent Driver Model (IDM) and control-device behaviour, per-agent ranges.

    Attributes:
        idm_accel: comfortable acceleration a, m/s^2.
        idm_decel: comfortable deceleration b, m/s^2.
        idm_headway_s: desired time headway T, s.
        idm_min_gap_m: jam distance s0, m.
        idm_delta: free-road exponent.
        max_decel: deceleration limit of every vehicle (kept under 10 m/s^2), m/s^2.
        compliance_sd: spread of the desired speed as a fraction of the limit (normal, mean 1).
        compliance_range: clip of that fraction.
        lateral_accel: comfortable lateral acceleration in curves, m/s^2.
        bump_speed_mps: speed over a speed bump, m/s.
        stop_wait_s: time spent stopped at a stop sign, s.
        gap_acceptance_s: critical gap when yielding (left turns, minor roads), s.
        lane_change_prob: probability that a vehicle on a multi-lane road plans a lane change.
        lane_change_duration_s: duration of a lane change, s.
        perception_period_steps: obstacles are re-detected every this many steps (0.1 s each),
            as a driver's reaction; gaps to a detected obstacle are updated every step.
        cone_range_m: distance ahead within which vehicles react to any obstacle, m.
        cyclist_speed_mps / pedestrian_speed_mps: desired speed ranges, m/s.
        warmup_steps: simulated steps discarded before the recorded window (0.1 s each).
    """

    idm_accel: tuple[float, float] = (1.0, 2.0)
    idm_decel: tuple[float, float] = (1.5, 2.5)
    idm_headway_s: tuple[float, float] = (1.0, 1.8)
    idm_min_gap_m: tuple[float, float] = (1.5, 3.0)
    idm_delta: float = 4.0
    max_decel: float = 8.0
    compliance_sd: float = 0.08
    compliance_range: tuple[float, float] = (0.75, 1.25)
    lateral_accel: tuple[float, float] = (1.8, 3.0)
    bump_speed_mps: tuple[float, float] = (2.5, 4.5)
    stop_wait_s: tuple[float, float] = (0.8, 2.0)
    gap_acceptance_s: tuple[float, float] = (3.5, 5.5)
    lane_change_prob: float = 0.15
    lane_change_duration_s: tuple[float, float] = (3.0, 5.0)
    perception_period_steps: int = 3
    cone_range_m: float = 25.0
    cyclist_speed_mps: tuple[float, float] = (3.0, 7.0)
    pedestrian_speed_mps: tuple[float, float] = (0.9, 1.7)
    warmup_steps: int = 12


@dataclass(frozen=True)
class EventConfig:
    """Long-tail events. Each rate is a per-scenario probability that the event is planted.

    An event names its agents and steps in ``Scenario.extra_metadata["synth_events"]``.

    Attributes:
        hard_braking: a moving vehicle brakes at ``hard_braking_decel`` for a while.
        hard_braking_decel: deceleration range of a hard brake, m/s^2 (under 10).
        cut_in: a vehicle changes lane into a short gap, quickly.
        red_light_running: a vehicle approaching a red light ignores it (signalised maps).
        stop_sign_running: a vehicle rolls through a stop sign (stop-controlled maps).
        u_turn: a vehicle makes a U-turn across the road, off the lane graph.
        near_conflict: a yielding vehicle accepts a very short gap (small TTCP difference).
        erratic_pedestrian: a pedestrian walks with sudden turns and speed changes.
        jaywalking: a pedestrian crosses the road away from crosswalks.
        speeding: a vehicle drives far above the limit.
        speeding_factor: desired speed of a speeder as a multiple of the limit.
        near_conflict_gap_s: critical gap range of a near-conflict yielder, s.
        event_window_s: when set, the time-triggered manoeuvres (hard brakes, launches, a fast
            cyclist's brake) start within this range of seconds after the current step, so that
            they fall inside the prediction horizon; None (v1): anywhere in the recorded window.
        hard_braking_duration_s: duration range of a hard brake, s (a vehicle that comes to a
            stop stays stopped until the end, then drives on).
        hard_braking_min_speed_mps: a hard braker is a vehicle at least this fast at the start, m/s.
        queue_braking: a fast vehicle heading for a stop (a red light, a stop sign or the end of a
            queue) reacts late and brakes hard.
        queue_braking_reaction_s: time headway at which that late driver notices the stop, s.
        queue_braking_factor: its desired speed as a multiple of the limit.
        launch: a vehicle waiting on open road pulls away hard inside the prediction horizon.
        launch_accel: acceleration range of a launch, m/s^2.
        fast_turn: a vehicle approaching a junction on a turning route takes the turn fast.
        fast_turn_lateral_accel: lateral acceleration range of that driver in curves, m/s^2.
        fast_cyclist: a cyclist rides fast (a road cyclist), turns and brakes like one.
        fast_cyclist_speed_mps: that cyclist's desired speed range, m/s.
        fast_cyclist_brake_prob: probability that the fast cyclist also brakes hard.
        manoeuvre_attempts: how many times per scenario each v2 manoeuvre is tried (each time
            with its rate, on another agent). When v2 manoeuvres are planted, hard brakes are
            planted with them (as many attempts, near the SDC, inside the window).
    """

    hard_braking: float = 0.06
    hard_braking_decel: tuple[float, float] = (6.0, 9.0)
    cut_in: float = 0.06
    red_light_running: float = 0.08
    stop_sign_running: float = 0.1
    u_turn: float = 0.04
    near_conflict: float = 0.1
    erratic_pedestrian: float = 0.05
    jaywalking: float = 0.12
    speeding: float = 0.08
    speeding_factor: tuple[float, float] = (1.3, 1.6)
    near_conflict_gap_s: tuple[float, float] = (0.8, 1.8)
    event_window_s: tuple[float, float] | None = field(default=None, metadata=_SINCE_V2)
    hard_braking_duration_s: tuple[float, float] = field(default=(1.0, 2.5), metadata=_SINCE_V2)
    hard_braking_min_speed_mps: float = field(default=3.0, metadata=_SINCE_V2)
    queue_braking: float = field(default=0.0, metadata=_SINCE_V2)
    queue_braking_reaction_s: tuple[float, float] = field(default=(1.6, 2.4), metadata=_SINCE_V2)
    queue_braking_factor: tuple[float, float] = field(default=(1.05, 1.25), metadata=_SINCE_V2)
    launch: float = field(default=0.0, metadata=_SINCE_V2)
    launch_accel: tuple[float, float] = field(default=(3.0, 4.5), metadata=_SINCE_V2)
    fast_turn: float = field(default=0.0, metadata=_SINCE_V2)
    fast_turn_lateral_accel: tuple[float, float] = field(default=(3.5, 4.5), metadata=_SINCE_V2)
    fast_cyclist: float = field(default=0.0, metadata=_SINCE_V2)
    fast_cyclist_speed_mps: tuple[float, float] = field(default=(7.5, 10.5), metadata=_SINCE_V2)
    fast_cyclist_brake_prob: float = field(default=0.5, metadata=_SINCE_V2)
    manoeuvre_attempts: int = field(default=1, metadata=_SINCE_V2)

    @property
    def plants_manoeuvres(self) -> bool:
        """Whether any manoeuvre added by generator v2 can be planted."""
        return any(
            getattr(self, name) > 0 for name in ("queue_braking", "launch", "fast_turn", "fast_cyclist")
        )


@dataclass(frozen=True)
class SensorConfig:
    """Which states the self-driving car observes, and how noisily.

    Attributes:
        vehicle_range_m / pedestrian_range_m: per-scenario range of the observation radius
            around the SDC, m.
        dropouts_per_track: mean number of occlusion gaps per track (Poisson).
        dropout_steps: mean length of an occlusion gap, steps (geometric).
        position_noise_m: white position noise of a moving vehicle, m (WOMD: about 0.013).
        position_drift_m: slowly varying (AR(1), rho 0.95) position error, m.
        pedestrian_noise_scale: noise multiplier for pedestrians and cyclists.
        heading_noise_rad: heading noise of a moving vehicle (AR(1), rho 0.8), rad.
        pedestrian_heading_noise_rad: heading noise of pedestrians, rad.
        size_noise_m: per-step jitter of box dimensions, m.
        signal_unknown_prob: probability that a whole traffic light reads LANE_STATE_UNKNOWN.
        signal_flicker_prob: per-step probability that a light reads LANE_STATE_UNKNOWN.
    """

    vehicle_range_m: tuple[float, float] = (60.0, 90.0)
    pedestrian_range_m: tuple[float, float] = (40.0, 70.0)
    dropouts_per_track: float = 0.3
    dropout_steps: float = 8.0
    position_noise_m: float = 0.013
    position_drift_m: float = 0.05
    pedestrian_noise_scale: float = 2.0
    heading_noise_rad: float = 0.003
    pedestrian_heading_noise_rad: float = 0.05
    size_noise_m: float = 0.02
    signal_unknown_prob: float = 0.08
    signal_flicker_prob: float = 0.01

    def without_noise(self) -> SensorConfig:
        """The same sensor with exact states (no noise, no dropouts), for plausibility checks."""
        return dataclasses.replace(
            self,
            dropouts_per_track=0.0,
            position_noise_m=0.0,
            position_drift_m=0.0,
            heading_noise_rad=0.0,
            pedestrian_heading_noise_rad=0.0,
            size_noise_m=0.0,
            signal_unknown_prob=0.0,
            signal_flicker_prob=0.0,
        )


@dataclass(frozen=True)
class SelectionConfig:
    """WOMD-style metadata: ``tracks_to_predict`` and ``objects_of_interest``.

    Attributes:
        max_tracks_to_predict: at most this many focal tracks (WOMD: 8).
        min_future_valid: a focal track needs this many valid future steps.
        min_history_valid: ... and this many valid history steps (current step included).
        moving_weight / interacting_weight / vulnerable_weight: selection weight multipliers for
            moving agents, agents close to another moving agent, pedestrians and cyclists.
        event_weight: weight multiplier for agents named by a long-tail event.
        interaction_radius_m: agents closer than this to a moving agent interact, m.
        manoeuvre_weight: extra weight of agents that manoeuvre (v2): a candidate's weight is
            multiplied by ``1 + manoeuvre_weight * min(e / manoeuvre_scale_m, 1)``, where ``e`` is
            how far a constant-velocity forecast from the current step misses its last valid
            future position (WOMD also picks its tracks to predict for interesting behaviour).
        manoeuvre_scale_m: constant-velocity miss at which that extra weight is full, m.
    """

    max_tracks_to_predict: int = 8
    min_future_valid: int = 40
    min_history_valid: int = 2
    moving_weight: float = 4.0
    interacting_weight: float = 2.0
    vulnerable_weight: float = 2.0
    event_weight: float = 8.0
    interaction_radius_m: float = 10.0
    manoeuvre_weight: float = field(default=0.0, metadata=_SINCE_V2)
    manoeuvre_scale_m: float = field(default=30.0, metadata=_SINCE_V2)


@dataclass(frozen=True)
class SynthConfig(ConfigBase):
    """Everything that shapes a generated scenario.

    Attributes:
        num_steps: steps per scenario (WOMD: 91 at 10 Hz).
        current_index: index of the current step (WOMD: 10).
        batch_size: scenarios simulated together (vectorised). Blocks start at multiples of it
            in absolute scenario index, so a scenario never depends on how a job is sharded
            (nor on the block size: it only trades memory for speed).
        generator: generator version (``GENERATOR_VERSIONS``): names the scenarios' ``version``
            and file names. ``SynthConfig.preset(name)`` gives each version's configuration.
    """

    num_steps: int = NUM_STEPS
    current_index: int = CURRENT_INDEX
    batch_size: int = 32
    map: MapConfig = field(default_factory=MapConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    events: EventConfig = field(default_factory=EventConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    generator: str = field(default=DEFAULT_GENERATOR, metadata=_SINCE_V2)

    def __post_init__(self) -> None:
        if self.generator not in GENERATOR_VERSIONS:
            raise ConfigError(
                f"SynthConfig: generator must be one of {sorted(GENERATOR_VERSIONS)}, got {self.generator!r}"
            )
        if self.num_steps < 2 or not 0 <= self.current_index < self.num_steps - 1:
            raise ConfigError(
                f"SynthConfig: need 0 <= current_index < num_steps - 1, got "
                f"current_index={self.current_index}, num_steps={self.num_steps}"
            )
        if self.batch_size < 1:
            raise ConfigError(f"SynthConfig: batch_size must be positive, got {self.batch_size}")
        if len(self.map.layout_weights) != len(LAYOUTS) or min(self.map.layout_weights) < 0:
            raise ConfigError(
                f"SynthConfig: map.layout_weights needs {len(LAYOUTS)} non-negative weights "
                f"({', '.join(LAYOUTS)}), got {self.map.layout_weights}"
            )
        if sum(self.map.layout_weights) <= 0:
            raise ConfigError("SynthConfig: map.layout_weights must not all be zero")
        if self.behavior.max_decel >= 10.0:
            raise ConfigError(
                f"SynthConfig: behavior.max_decel must stay under 10 m/s^2, got {self.behavior.max_decel}"
            )
        if self.behavior.perception_period_steps < 1:
            raise ConfigError("SynthConfig: behavior.perception_period_steps must be >= 1")
        rates = dataclasses.asdict(self.events)
        for name in EVENT_TYPES + ("fast_cyclist_brake_prob",):
            if not 0.0 <= rates[name] <= 1.0:
                raise ConfigError(f"SynthConfig: events.{name} is a probability, got {rates[name]}")
        window = self.events.event_window_s
        if window is not None and not (
            len(window) == 2
            and -1.0 <= window[0] <= window[1]
            and window[1] * 10 < self.num_steps - self.current_index
        ):
            raise ConfigError(
                f"SynthConfig: events.event_window_s must be (low, high) seconds with "
                f"-1 <= low <= high inside the future, got {window}"
            )
        if min(self.events.hard_braking_decel) <= 0 or max(self.events.hard_braking_decel) >= 10.0:
            raise ConfigError(
                f"SynthConfig: events.hard_braking_decel must stay within (0, 10) m/s^2, got "
                f"{self.events.hard_braking_decel}"
            )
        if not 1 <= self.selection.max_tracks_to_predict:
            raise ConfigError("SynthConfig: selection.max_tracks_to_predict must be >= 1")

    @property
    def version(self) -> str:
        """The ``version`` string of the scenarios this configuration generates."""
        return GENERATOR_VERSIONS[self.generator]

    @classmethod
    def preset(cls, name: str) -> SynthConfig:
        """The configuration of a generator version.

        ``"v1"`` (the default, frozen with longcomp-synth v1) or ``"v2"`` (a real difficulty tail; see
        ``docs/synthetic_data.md``).
        """
        if name == "v1":
            return cls()
        if name == "v2":
            return _v2_config()
        raise ConfigError(
            f"SynthConfig.preset: unknown generator {name!r}; known: {', '.join(GENERATOR_VERSIONS)}"
        )

    def with_events(self, **rates: Any) -> SynthConfig:
        """A copy with some event rates replaced, e.g. ``config.with_events(u_turn=1.0)``."""
        return dataclasses.replace(self, events=dataclasses.replace(self.events, **rates))

    def without_noise(self) -> SynthConfig:
        """A copy whose sensor reports exact states (see ``SensorConfig.without_noise``)."""
        return dataclasses.replace(self, sensor=self.sensor.without_noise())

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples become lists), suitable for JSON.

        Fields added after v1.0 appear only when they differ from their default, so a v1
        configuration serialises (and fingerprints) exactly as it did before they existed.
        """
        return json.loads(json.dumps(_plain_dict(self)))

    def fingerprint(self) -> str:
        """Stable hex digest of the configuration and generator version."""
        payload = json.dumps({"version": self.version, "config": self.to_dict()}, sort_keys=True)
        return hashlib.sha256(payload.encode("utf-8")).hexdigest()[:16]


def _plain_dict(obj: Any) -> dict[str, Any]:
    """``dataclasses.asdict`` without the post-v1 fields that still hold their default."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.metadata.get("since") and value == field_default(f):
            continue
        out[f.name] = _plain_dict(value) if dataclasses.is_dataclass(value) else value
    return out


def _v2_config() -> SynthConfig:
    """Generator v2: v1's maps and traffic with a real difficulty tail (``docs/synthetic_data.md``).

    Every v1 event is planted more often and the time-triggered ones inside the prediction
    horizon; four manoeuvres that a constant-velocity forecast gets badly wrong are added; the
    focal-track selection favours agents that manoeuvre; blocks of 64 scenarios simulate faster.
    """
    base = SynthConfig()
    events = dataclasses.replace(
        base.events,
        hard_braking=0.18,
        cut_in=0.2,
        red_light_running=0.15,
        stop_sign_running=0.15,
        u_turn=0.3,
        near_conflict=0.1,
        erratic_pedestrian=0.08,
        jaywalking=0.12,
        speeding=0.15,
        event_window_s=(-0.2, 1.2),
        hard_braking_duration_s=(2.5, 5.0),
        hard_braking_min_speed_mps=12.0,
        queue_braking=0.8,
        queue_braking_reaction_s=(1.4, 2.2),
        launch=0.45,
        launch_accel=(3.5, 5.0),
        fast_turn=1.0,
        fast_cyclist=0.4,
        fast_cyclist_speed_mps=(8.0, 11.0),
        fast_cyclist_brake_prob=0.8,
        manoeuvre_attempts=6,
    )
    selection = dataclasses.replace(base.selection, event_weight=40.0, manoeuvre_weight=20.0)
    return dataclasses.replace(base, batch_size=64, events=events, selection=selection, generator="v2")
