"""The in-memory scenario model: tracks, map, traffic lights and metadata on numpy arrays.

A ``Scenario`` is what every later stage consumes. It is independent of the file format:
``longcomp_bench.io.scenarionet`` converts it to and from ScenarioNet SD dicts, and
``longcomp_bench.io.womd`` builds it from raw WOMD protos.

Conventions:
    * ``A`` tracks, ``T`` steps. Arrays are float64 in metres, radians, m/s.
    * Values at invalid steps are meaningless; always mask with ``Tracks.valid``.
    * Object, lane, road-line and road-edge type strings follow ScenarioNet
      (``VEHICLE``, ``LANE_SURFACE_STREET``, ``ROAD_LINE_SOLID_SINGLE_WHITE``, ...).
    * Ids (tracks and map features) are strings, as in ScenarioNet.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from longcomp_bench.core.constants import CURRENT_INDEX, FUTURE_STEPS, HISTORY_STEPS, NUM_STEPS
from longcomp_bench.core.constants import STEP_SECONDS as STEP_SECONDS  # re-exported: WOMD sampling period, s
from longcomp_bench.typing import BoolArray, Float64Array, Int64Array, StrArray

# WOMD's time base under the names the io stage has always offered (longcomp_bench.core.constants).
WOMD_NUM_STEPS: Final = NUM_STEPS
WOMD_HISTORY_STEPS: Final = HISTORY_STEPS
WOMD_FUTURE_STEPS: Final = FUTURE_STEPS
WOMD_CURRENT_INDEX: Final = CURRENT_INDEX

OBJECT_TYPES: Final = ("UNSET", "VEHICLE", "PEDESTRIAN", "CYCLIST", "OTHER")  # WOMD enum order
FOCAL_TYPES: Final = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
LANE_TYPES: Final = ("LANE_UNKNOWN", "LANE_FREEWAY", "LANE_SURFACE_STREET", "LANE_BIKE_LANE")
ROAD_LINE_TYPES: Final = (
    "UNKNOWN",
    "ROAD_LINE_BROKEN_SINGLE_WHITE",
    "ROAD_LINE_SOLID_SINGLE_WHITE",
    "ROAD_LINE_SOLID_DOUBLE_WHITE",
    "ROAD_LINE_BROKEN_SINGLE_YELLOW",
    "ROAD_LINE_BROKEN_DOUBLE_YELLOW",
    "ROAD_LINE_SOLID_SINGLE_YELLOW",
    "ROAD_LINE_SOLID_DOUBLE_YELLOW",
    "ROAD_LINE_PASSING_DOUBLE_YELLOW",
)
ROAD_EDGE_TYPES: Final = ("UNKNOWN", "ROAD_EDGE_BOUNDARY", "ROAD_EDGE_MEDIAN")
SIGNAL_STATES: Final = (  # WOMD TrafficSignalLaneState.State enum order
    "LANE_STATE_UNKNOWN",
    "LANE_STATE_ARROW_STOP",
    "LANE_STATE_ARROW_CAUTION",
    "LANE_STATE_ARROW_GO",
    "LANE_STATE_STOP",
    "LANE_STATE_CAUTION",
    "LANE_STATE_GO",
    "LANE_STATE_FLASHING_STOP",
    "LANE_STATE_FLASHING_CAUTION",
)
# Simplified light states (MetaDrive's mapping), in the order used by one-hot features.
LIGHT_UNKNOWN: Final = "TRAFFIC_LIGHT_UNKNOWN"
LIGHT_RED: Final = "TRAFFIC_LIGHT_RED"
LIGHT_YELLOW: Final = "TRAFFIC_LIGHT_YELLOW"
LIGHT_GREEN: Final = "TRAFFIC_LIGHT_GREEN"
SIMPLE_LIGHT_STATES: Final = (LIGHT_UNKNOWN, LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN)
_SIMPLIFY_LIGHT: Final = {
    "": LIGHT_UNKNOWN,
    "LANE_STATE_UNKNOWN": LIGHT_UNKNOWN,
    "LANE_STATE_FLASHING_STOP": LIGHT_UNKNOWN,
    "LANE_STATE_ARROW_STOP": LIGHT_RED,
    "LANE_STATE_STOP": LIGHT_RED,
    "LANE_STATE_ARROW_CAUTION": LIGHT_YELLOW,
    "LANE_STATE_CAUTION": LIGHT_YELLOW,
    "LANE_STATE_FLASHING_CAUTION": LIGHT_YELLOW,
    "LANE_STATE_ARROW_GO": LIGHT_GREEN,
    "LANE_STATE_GO": LIGHT_GREEN,
}
MPH_TO_MPS: Final = 0.44704


def simplify_light_state(raw: str) -> str:
    """Collapse a raw WOMD signal state name ("" = no entry) to one of ``SIMPLE_LIGHT_STATES``.

    Already simplified names (``TRAFFIC_LIGHT_*``) pass through unchanged.
    """
    if raw in SIMPLE_LIGHT_STATES:
        return raw
    return _SIMPLIFY_LIGHT.get(raw, LIGHT_UNKNOWN)


def track_id_to_int(track_id: str) -> int:
    """The int64 identity of a track id in manifests and submissions.

    Numeric ids (WOMD ``Track.id``) keep their value. Other ids (nuScenes instance tokens,
    ``"ego"``) map to a stable 62-bit hash, offset above 2**62 so it cannot collide with a
    numeric id below that.
    """
    if track_id.isdigit() and int(track_id) < 2**62:
        return int(track_id)
    digest = hashlib.blake2b(track_id.encode("utf-8"), digest_size=8).digest()
    return 2**62 + (int.from_bytes(digest, "little") % 2**62)


@dataclass(frozen=True, eq=False)
class Tracks:
    """All tracked objects of a scenario over its ``T`` steps.

    Attributes:
        ids: (A,) track ids as strings (WOMD ``Track.id``).
        object_types: (A,) ScenarioNet type strings (``VEHICLE``, ``PEDESTRIAN``, ...).
        position: (A, T, 3) box centre x, y, z in metres.
        heading: (A, T) yaw in radians, counter-clockwise from +x.
        velocity: (A, T, 2) velocity x, y in m/s.
        size: (A, T, 3) box length, width, height in metres.
        valid: (A, T) whether the state at each step exists.
    """

    ids: StrArray
    object_types: StrArray
    position: Float64Array
    heading: Float64Array
    velocity: Float64Array
    size: Float64Array
    valid: BoolArray

    @property
    def num_tracks(self) -> int:
        """Number of tracks N."""
        return int(self.ids.shape[0])

    @property
    def num_steps(self) -> int:
        """Number of time steps T."""
        return int(self.valid.shape[1])

    def index_of(self, track_id: str) -> int:
        """Row of ``track_id``; raises ``KeyError`` naming the id when absent."""
        hits = np.flatnonzero(self.ids == track_id)
        if hits.size == 0:
            raise KeyError(f"track {track_id!r} not in scenario")
        return int(hits[0])

    def int_ids(self) -> Int64Array:
        """(A,) int64 identities used in manifests and submissions (see ``track_id_to_int``)."""
        return np.array([track_id_to_int(str(t)) for t in self.ids], dtype=np.int64)


@dataclass(frozen=True)
class BoundarySegment:
    """A piece of a lane's left or right boundary (WOMD ``BoundarySegment``)."""

    lane_start_index: int
    lane_end_index: int
    boundary_type: str  # road-line type string; "UNKNOWN" for road edges
    boundary_feature_id: str


@dataclass(frozen=True)
class LaneNeighbor:
    """A same-direction neighbour lane over an index range (WOMD ``LaneNeighbor``)."""

    feature_id: str
    self_start_index: int
    self_end_index: int
    neighbor_start_index: int
    neighbor_end_index: int
    boundaries: tuple[BoundarySegment, ...] = ()


@dataclass(frozen=True, eq=False)
class Lane:
    """A lane centre line.

    Attributes:
        id: map feature id.
        lane_type: one of ``LANE_TYPES`` (or another ScenarioNet lane string, kept as read).
        polyline: (N, 3) centre-line points in metres.
        speed_limit_mph: speed limit in miles per hour; NaN when unknown.
        entry_lanes / exit_lanes: ids of predecessor / successor lanes.
        left_neighbors / right_neighbors: same-direction neighbours.
        left_boundaries / right_boundaries: boundary pieces.
        interpolating: lane interpolates between two others (junctions).
        extra: fields kept verbatim from the source (e.g. ScenarioNet ``width``, ``polygon``).
    """

    id: str
    lane_type: str
    polyline: Float64Array
    speed_limit_mph: float = float("nan")
    entry_lanes: tuple[str, ...] = ()
    exit_lanes: tuple[str, ...] = ()
    left_neighbors: tuple[LaneNeighbor, ...] = ()
    right_neighbors: tuple[LaneNeighbor, ...] = ()
    left_boundaries: tuple[BoundarySegment, ...] = ()
    right_boundaries: tuple[BoundarySegment, ...] = ()
    interpolating: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def speed_limit_mps(self) -> float:
        """Speed limit in m/s; NaN when unknown."""
        return self.speed_limit_mph * MPH_TO_MPS


@dataclass(frozen=True, eq=False)
class Polyline:
    """A road line or road edge: ``kind`` is its ScenarioNet type string."""

    id: str
    kind: str
    polyline: Float64Array  # (N, 3) metres
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class StopSign:
    """A stop sign at ``position`` (3,), controlling ``lanes``."""

    id: str
    position: Float64Array
    lanes: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Polygon:
    """A crosswalk, speed bump or driveway outline (implicitly closed), ``kind`` its SD string."""

    id: str
    kind: str  # "CROSSWALK" | "SPEED_BUMP" | "DRIVEWAY" | other polygon kinds kept as read
    polygon: Float64Array  # (M, 3) metres
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class MapFeatures:
    """The static map. Features keep their source order."""

    lanes: tuple[Lane, ...] = ()
    road_lines: tuple[Polyline, ...] = ()
    road_edges: tuple[Polyline, ...] = ()
    stop_signs: tuple[StopSign, ...] = ()
    crosswalks: tuple[Polygon, ...] = ()
    speed_bumps: tuple[Polygon, ...] = ()
    driveways: tuple[Polygon, ...] = ()
    other: tuple[Polygon | Polyline, ...] = ()  # kinds this model does not interpret, kept for round trips

    def lane_by_id(self) -> dict[str, Lane]:
        """Lane id -> lane."""
        return {lane.id: lane for lane in self.lanes}

    def counts(self) -> dict[str, int]:
        """Number of features of each kind."""
        return {
            "lane": len(self.lanes),
            "road_line": len(self.road_lines),
            "road_edge": len(self.road_edges),
            "stop_sign": len(self.stop_signs),
            "crosswalk": len(self.crosswalks),
            "speed_bump": len(self.speed_bumps),
            "driveway": len(self.driveways),
            "other": len(self.other),
        }


@dataclass(frozen=True, eq=False)
class TrafficLight:
    """The signal controlling one lane over time.

    Attributes:
        lane_id: id of the controlled lane.
        stop_point: (3,) stop position in metres (the last one observed).
        states: (T,) raw state names per step (``LANE_STATE_*``, or already simplified
            ``TRAFFIC_LIGHT_*``); "" where the lane had no signal entry at that step.
    """

    lane_id: str
    stop_point: Float64Array
    states: StrArray
    extra: dict[str, Any] = field(default_factory=dict)

    def simplified_states(self) -> StrArray:
        """(T,) states collapsed to ``SIMPLE_LIGHT_STATES``."""
        return np.array([simplify_light_state(str(s)) for s in self.states], dtype=object).astype(str)


@dataclass(frozen=True, eq=False)
class Scenario:
    """One driving scenario.

    Attributes:
        scenario_id: unique id within the dataset.
        dataset: dataset name (``waymo``, ``nuscenes``, ``longcomp-synth``).
        version: dataset version string (ScenarioNet top-level ``version``).
        timestamps: (T,) seconds from the start.
        current_time_index: index of "now"; history is steps ``0..current_time_index``.
        sdc_index: row of the self-driving car in ``tracks``; -1 when unknown.
        tracks_to_predict: (K,) rows of ``tracks`` to forecast (WOMD: up to 8).
        tracks_to_predict_difficulty: (K,) WOMD difficulty level of each (0 when unknown).
        objects_of_interest: ids of an interacting group of tracks.
        tracks: every object's states.
        map: static map features.
        traffic_lights: one entry per signal-controlled lane.
        extra_metadata: metadata kept verbatim from the source (``source_file``, ``map``, ...).
    """

    scenario_id: str
    dataset: str
    timestamps: Float64Array
    current_time_index: int
    tracks: Tracks
    map: MapFeatures = field(default_factory=MapFeatures)
    traffic_lights: tuple[TrafficLight, ...] = ()
    version: str = ""
    sdc_index: int = -1
    tracks_to_predict: Int64Array = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tracks_to_predict_difficulty: Int64Array = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    objects_of_interest: tuple[str, ...] = ()
    extra_metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        """Number of time steps of the scenario."""
        return int(self.timestamps.shape[0])

    @property
    def num_history_steps(self) -> int:
        """Steps up to and including the current one."""
        return self.current_time_index + 1

    @property
    def num_future_steps(self) -> int:
        """Steps after the current one."""
        return self.num_steps - self.num_history_steps
