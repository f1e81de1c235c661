"""Procedural road networks: roads with lanes, junctions with connectors and control devices.

A map is built in a local frame (metres, junction near the origin) and converted to
``MapFeatures`` in the scenario's global frame (a random rotation and a translation of up to
``MapConfig.max_offset_m``, as WOMD frames are kilometres from their origin).

Conventions (right-hand traffic):
    * A road has a reference curve sampled every ``point_spacing_m`` along arc length ``u``.
      "Forward" lanes travel towards increasing ``u`` on the right of the reference (negative
      offsets); "backward" lanes travel the other way on the left (positive offsets).
    * Every lane of a road is sampled at the same stations, so lane pieces of neighbouring
      lanes have the same number of points and a route's road block maps point-by-point onto a
      neighbour lane's block (used for lane changes).
    * Lanes are indexed inner (next to the centre line) to outer.
    * A junction arm's road starts (or ends) at the arm's stop line; the space between the stop
      lines is the junction, crossed by connector lanes (cubic Hermite curves).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from longcomp_bench.io.scenario import (
    BoundarySegment,
    Lane,
    LaneNeighbor,
    MapFeatures,
    Polygon,
    Polyline,
    StopSign,
)
from longcomp_bench.synth.config import LAYOUTS, MapConfig
from longcomp_bench.synth.geometry import (
    frame_points,
    heading_profile,
    hermite,
    integrate_heading,
    left_normal,
    polyline_headings,
    rectangle,
    resample_many,
    resample_ragged,
    smooth_ragged,
    unit,
    wrap_angle,
)
from longcomp_bench.typing import Float64Array

# Junction control kinds.
CONTROL_NONE: Final = "none"
CONTROL_SIGNAL: Final = "signal"
CONTROL_ALL_STOP: Final = "all_way_stop"
CONTROL_MINOR_STOP: Final = "minor_stop"

# Connector movements.
STRAIGHT: Final = 0
RIGHT: Final = 1
LEFT: Final = 2
MOVEMENT_NAMES: Final = ("straight", "right", "left")

# Per-connector control codes used by the simulator.
CTRL_NONE: Final = 0  # pass freely (occupancy still tracked)
CTRL_SIGNAL: Final = 1  # obey the connector's light; permissive lefts yield
CTRL_STOP: Final = 2  # all-way stop: stop, then first come first served
CTRL_STOP_MINOR: Final = 3  # stop, then yield to the major road
CTRL_YIELD: Final = 4  # major-road left turn at a minor-stop junction: yield to oncoming
CTRL_PED_SIGNAL: Final = 5  # pedestrian crossing at a signalised junction: wait for walk and a gap
CTRL_PED_GAP: Final = 6  # pedestrian crossing without signal: wait for a gap in traffic

_CONNECTOR_SAMPLES: Final = 48
_PED_CORNER_SIGMA_M: Final = 1.5  # m, smoothing scale of pedestrian paths (corner radius)


@dataclass
class LaneRec:
    """A lane under construction, in the local frame."""

    polyline: Float64Array  # (N, 2)
    lane_type: str
    speed_limit_mph: float
    road: int = -1  # -1 for connectors
    direction: int = 0  # +1 forward, -1 backward, 0 connector
    lane_index: int = 0  # inner-to-outer car lane index; -1 for bike lanes
    piece: int = 0
    sample_start: int = 0  # road sample index of the first point (forward) / last (backward)
    entries: list[int] = field(default_factory=list)
    exits: list[int] = field(default_factory=list)
    left_neighbor: int = -1
    right_neighbor: int = -1
    left_boundary: tuple[int, str] | None = None  # (feature list index, boundary type)
    right_boundary: tuple[int, str] | None = None
    boundary_kind: tuple[str, str] = ("line", "line")  # "line" or "edge" for left / right
    junction: int = -1
    movement: int = -1
    from_arm: int = -1
    to_arm: int = -1
    control: int = CTRL_NONE
    signal: int = -1  # index into SynthMap.signals
    is_bike: bool = False


@dataclass
class RoadRec:
    """A road: reference curve, cross-section and its lane grid."""

    index: int
    ref: Float64Array  # (n, 2)
    heading: Float64Array  # (n,)
    step: float
    kind: str  # "main" | "minor" | "freeway"
    n_fwd: int
    n_bwd: int
    lane_width: float
    bike_width: float
    bike_fwd: bool
    bike_bwd: bool
    park_fwd: bool
    park_bwd: bool
    median: float
    speed_limit_mph: float
    lane_type: str
    sidewalk: bool
    sidewalk_offset: float
    park_width: float
    breaks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    fwd: list[list[int]] = field(default_factory=list)  # [lane_index][piece] -> lane rec index
    bwd: list[list[int]] = field(default_factory=list)
    bike_fwd_lanes: list[int] = field(default_factory=list)
    bike_bwd_lanes: list[int] = field(default_factory=list)
    start_junction: int = -1
    end_junction: int = -1

    @property
    def length(self) -> float:
        """Length of the road's reference line, metres."""
        return float((self.ref.shape[0] - 1) * self.step)

    def car_offsets(self, direction: int) -> Float64Array:
        """(n,) signed offsets of the car lane centres of one direction, inner to outer."""
        n = self.n_fwd if direction > 0 else self.n_bwd
        off = 0.5 * self.median + (np.arange(n) + 0.5) * self.lane_width
        return -off if direction > 0 else off

    def bike_offset(self, direction: int) -> float:
        """Signed offset of the bike lane centre on the side of one direction, metres."""
        n = self.n_fwd if direction > 0 else self.n_bwd
        off = 0.5 * self.median + n * self.lane_width + 0.5 * self.bike_width
        return -off if direction > 0 else off

    def edge_offset(self, direction: int) -> float:
        """Signed offset of the road edge on the side of one direction."""
        n = self.n_fwd if direction > 0 else self.n_bwd
        bike = self.bike_fwd if direction > 0 else self.bike_bwd
        park = self.park_fwd if direction > 0 else self.park_bwd
        off = 0.5 * self.median + n * self.lane_width + bike * self.bike_width + park * self.park_width
        return -off if direction > 0 else off

    def points(self, u: Float64Array, offset: Float64Array) -> Float64Array:
        """(K, 2) points at arc lengths ``u`` and signed lateral ``offset`` from the reference line, metres."""
        return frame_points(self.ref, self.heading, self.step, u, offset)


@dataclass
class ArmRec:
    """One road end meeting a junction."""

    road: int
    at_start: bool  # the road's u = 0 end is at the junction
    angle: float  # outward direction, rad
    setback: float  # distance from the junction centre to the stop line, m
    group: int  # signal group (0 main, 1 cross)
    major: bool  # priority road at minor-stop junctions
    crosswalk: bool
    crosswalk_depth: float

    @property
    def in_direction(self) -> int:
        """Travel direction (+1 forward / -1 backward) of the lanes entering the junction."""
        return -1 if self.at_start else 1

    def stop_u(self, road: RoadRec) -> float:
        """Arc length along ``road`` of the arm's stop line (its junction end), metres."""
        return 0.0 if self.at_start else road.length


@dataclass
class JunctionRec:
    """A junction under construction: centre, arms, control and signal timing."""

    center: Float64Array
    arms: list[ArmRec]
    control: str
    connectors: list[int] = field(default_factory=list)
    conflicts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    protected_left: bool = False
    # Signal timing (seconds): phase durations and offset into the cycle at simulation start.
    left_s: float = 0.0
    green_s: tuple[float, float] = (0.0, 0.0)
    yellow_s: float = 0.0
    all_red_s: float = 0.0
    offset_s: float = 0.0


@dataclass
class SignalRec:
    """A traffic light on one connector; ``raw`` holds WOMD state names per simulated step."""

    lane: int
    stop_point: Float64Array  # (2,)
    code: np.ndarray  # (S,) int8: 1 red, 2 yellow, 3 green
    permissive: np.ndarray  # (S,) bool: green without protection (left turns must yield)
    raw: np.ndarray  # (S,) raw state names


@dataclass
class PedPath:
    """A candidate pedestrian path: polyline and an optional waiting point."""

    points: Float64Array  # (N, 2)
    wait_index: int  # point index where the pedestrian may wait (-1: never)
    walk: np.ndarray | None  # (S,) bool walk permission, None = always
    kind: str  # "sidewalk" | "crossing" | "jaywalk"
    cross_range: tuple[float, float] = (0.0, 0.0)  # arc-length range (m) spent on the roadway


@dataclass
class SynthMap:
    """A generated map in the local frame, plus the transform to the global frame."""

    layout: str
    control: str
    roads: list[RoadRec]
    lanes: list[LaneRec]
    junctions: list[JunctionRec]
    signals: list[SignalRec]
    road_lines: list[tuple[str, Float64Array]]
    road_edges: list[tuple[str, Float64Array]]
    stop_signs: list[tuple[Float64Array, list[int]]]
    crosswalks: list[Float64Array]
    speed_bumps: list[tuple[int, float, float, Float64Array]]  # road, u, depth, polygon
    driveways: list[tuple[Float64Array, Float64Array, float]]  # polygon, parking spot, heading
    parking: Float64Array  # (P, 3) x, y, heading of parking spots
    ped_paths: list[PedPath]
    rotation: float
    translation: Float64Array  # (2,)
    grade: Float64Array  # (2,) dz/dx, dz/dy in the local frame
    z0: float
    id_base: int

    # ----- global frame -------------------------------------------------------------------
    def to_global(self, xy: Float64Array) -> Float64Array:
        """(..., 2) local points to the global frame."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        x, y = xy[..., 0], xy[..., 1]
        return np.stack([c * x - s * y + self.translation[0], s * x + c * y + self.translation[1]], axis=-1)

    def ground_z(self, xy: Float64Array) -> Float64Array:
        """(...,) ground height at local points, m."""
        return self.z0 + xy[..., 0] * self.grade[0] + xy[..., 1] * self.grade[1]

    def to_global3(self, xy: Float64Array) -> Float64Array:
        """(N, 2) local points to (N, 3) global points on the ground."""
        out = np.empty(xy.shape[:-1] + (3,))
        out[..., :2] = self.to_global(xy)
        out[..., 2] = self.ground_z(xy)
        return out

    def feature_ids(self) -> dict[str, list[str]]:
        """String ids of every feature, in ``MapFeatures`` order (lanes first)."""
        counts = [
            len(self.lanes),
            len(self.road_lines),
            len(self.road_edges),
            len(self.stop_signs),
            len(self.crosswalks),
            len(self.speed_bumps),
            len(self.driveways),
        ]
        names = ["lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump", "driveway"]
        out: dict[str, list[str]] = {}
        start = self.id_base
        for name, count in zip(names, counts):
            out[name] = [str(start + k) for k in range(count)]
            start += count
        return out

    def to_features(self, ids: dict[str, list[str]] | None = None) -> MapFeatures:
        """The static map as ``MapFeatures`` in the global frame (``ids``: from ``feature_ids``)."""
        ids = ids if ids is not None else self.feature_ids()
        lane_ids, line_ids, edge_ids = ids["lane"], ids["road_line"], ids["road_edge"]
        # Transform every point of every feature at once, then hand out per-feature slices.
        shapes = (
            [rec.polyline for rec in self.lanes]
            + [p for _, p in self.road_lines]
            + [p for _, p in self.road_edges]
            + [pos[None] for pos, _ in self.stop_signs]
            + list(self.crosswalks)
            + [b[3] for b in self.speed_bumps]
            + [d[0] for d in self.driveways]
        )
        bounds = [0]
        for p in shapes:
            bounds.append(bounds[-1] + p.shape[0])
        glob = self.to_global3(np.concatenate(shapes)) if shapes else np.zeros((0, 3))
        pieces = iter([glob[a:b] for a, b in zip(bounds[:-1], bounds[1:])])
        lane_pts = [next(pieces) for _ in self.lanes]
        line_pts = [next(pieces) for _ in self.road_lines]
        edge_pts = [next(pieces) for _ in self.road_edges]
        stop_pts = [next(pieces)[0] for _ in self.stop_signs]
        cw_pts = [next(pieces) for _ in self.crosswalks]
        bump_pts = [next(pieces) for _ in self.speed_bumps]
        drive_pts = [next(pieces) for _ in self.driveways]

        def boundary(ref: tuple[int, str] | None, kind: str, n: int) -> tuple[BoundarySegment, ...]:
            if ref is None:
                return ()
            fid = line_ids[ref[0]] if kind == "line" else edge_ids[ref[0]]
            return (BoundarySegment(0, n - 1, ref[1], fid),)

        lanes = []
        recs = self.lanes
        lane_id = lane_ids.__getitem__
        for rec, lid, poly in zip(recs, lane_ids, lane_pts):
            n = poly.shape[0]
            left_b = boundary(rec.left_boundary, rec.boundary_kind[0], n)
            right_b = boundary(rec.right_boundary, rec.boundary_kind[1], n)
            left_n: tuple[LaneNeighbor, ...] = ()
            right_n: tuple[LaneNeighbor, ...] = ()
            if rec.left_neighbor >= 0:
                m = recs[rec.left_neighbor].polyline.shape[0]
                left_n = (LaneNeighbor(lane_ids[rec.left_neighbor], 0, n - 1, 0, m - 1, left_b),)
            if rec.right_neighbor >= 0:
                m = recs[rec.right_neighbor].polyline.shape[0]
                right_n = (LaneNeighbor(lane_ids[rec.right_neighbor], 0, n - 1, 0, m - 1, right_b),)
            lanes.append(
                Lane(
                    id=lid,
                    lane_type=rec.lane_type,
                    polyline=poly,
                    speed_limit_mph=float(rec.speed_limit_mph),
                    entry_lanes=tuple(map(lane_id, rec.entries)),
                    exit_lanes=tuple(map(lane_id, rec.exits)),
                    left_neighbors=left_n,
                    right_neighbors=right_n,
                    left_boundaries=left_b,
                    right_boundaries=right_b,
                    interpolating=rec.junction >= 0,
                )
            )
        lines = tuple(
            Polyline(fid, kind, pts) for fid, (kind, _), pts in zip(line_ids, self.road_lines, line_pts)
        )
        edges = tuple(
            Polyline(fid, kind, pts) for fid, (kind, _), pts in zip(edge_ids, self.road_edges, edge_pts)
        )
        stops = tuple(
            StopSign(fid, pos, tuple(lane_ids[k] for k in lanes_))
            for fid, (_, lanes_), pos in zip(ids["stop_sign"], self.stop_signs, stop_pts)
        )
        crosswalks = tuple(Polygon(fid, "CROSSWALK", p) for fid, p in zip(ids["crosswalk"], cw_pts))
        bumps = tuple(Polygon(fid, "SPEED_BUMP", p) for fid, p in zip(ids["speed_bump"], bump_pts))
        driveways = tuple(Polygon(fid, "DRIVEWAY", p) for fid, p in zip(ids["driveway"], drive_pts))
        return MapFeatures(
            lanes=tuple(lanes),
            road_lines=lines,
            road_edges=edges,
            stop_signs=stops,
            crosswalks=crosswalks,
            speed_bumps=bumps,
            driveways=driveways,
        )


# ----------------------------------------------------------------------------------------------
class _Builder:
    """Builds one ``SynthMap``; every random draw comes from ``rng`` in a fixed order."""

    def __init__(self, rng: np.random.Generator, config: MapConfig, num_sim_steps: int) -> None:
        self.rng = rng
        self.cfg = config
        self.step = config.point_spacing_m
        self.num_sim_steps = num_sim_steps
        self.roads: list[RoadRec] = []
        self.lanes: list[LaneRec] = []
        self.junctions: list[JunctionRec] = []
        self.signals: list[SignalRec] = []
        self.lines: list[tuple[str, Float64Array]] = []
        self.edges: list[tuple[str, Float64Array]] = []
        self.stop_signs: list[tuple[Float64Array, list[int]]] = []
        self.crosswalks: list[Float64Array] = []
        self.bumps: list[tuple[int, float, float, Float64Array]] = []
        self.driveways: list[tuple[Float64Array, Float64Array, float]] = []
        self.parking: list[Float64Array] = []
        self.ped_paths: list[PedPath] = []
        self.midblock: list[tuple[int, float]] = []  # (road, u) of mid-block crosswalks

    # ----- cross-sections ------------------------------------------------------------------
    def _uniform(self, bounds: tuple[float, float]) -> float:
        return float(self.rng.uniform(bounds[0], bounds[1]))

    def _road_spec(self, kind: str) -> dict:
        cfg, rng = self.cfg, self.rng
        if kind == "freeway":
            n = int(rng.integers(cfg.lanes_freeway[0], cfg.lanes_freeway[1] + 1))
            return dict(
                kind=kind,
                n_fwd=n,
                n_bwd=n,
                lane_width=self._uniform(cfg.lane_width_m),
                bike_width=0.0,
                bike_fwd=False,
                bike_bwd=False,
                park_fwd=False,
                park_bwd=False,
                median=self._uniform(cfg.median_width_m),
                speed_limit_mph=float(rng.choice(cfg.freeway_speed_limits_mph)),
                lane_type="LANE_FREEWAY",
                sidewalk=False,
                sidewalk_offset=0.0,
                park_width=cfg.parking_width_m,
            )
        bounds = cfg.lanes_main if kind == "main" else cfg.lanes_minor
        n = int(rng.integers(bounds[0], bounds[1] + 1))
        bike = bool(rng.random() < cfg.bike_lane_prob)
        limits = cfg.main_speed_limits_mph if kind == "main" else cfg.minor_speed_limits_mph
        park = rng.random(2) < cfg.parking_prob
        return dict(
            kind=kind,
            n_fwd=n,
            n_bwd=n,
            lane_width=self._uniform(cfg.lane_width_m),
            bike_width=self._uniform(cfg.bike_lane_width_m),
            bike_fwd=bike,
            bike_bwd=bike,
            park_fwd=bool(park[0]),
            park_bwd=bool(park[1]),
            median=0.0,
            speed_limit_mph=float(rng.choice(limits)),
            lane_type="LANE_SURFACE_STREET",
            sidewalk=True,
            sidewalk_offset=self._uniform(cfg.sidewalk_offset_m),
            park_width=cfg.parking_width_m,
        )

    @staticmethod
    def _half_width(spec: dict) -> float:
        n = max(spec["n_fwd"], spec["n_bwd"])
        extra = spec["bike_width"] * spec["bike_fwd"] + spec["park_width"] * max(
            spec["park_fwd"], spec["park_bwd"]
        )
        return 0.5 * spec["median"] + n * spec["lane_width"] + extra

    # ----- roads ---------------------------------------------------------------------------
    def _bends(self, length: float, straight_start: float) -> np.ndarray:
        cfg, rng = self.cfg, self.rng
        if rng.random() >= cfg.bend_prob or length - straight_start < 40.0:
            return np.zeros((0, 3))
        turn = np.radians(rng.uniform(10.0, cfg.max_bend_deg)) * rng.choice([-1.0, 1.0])
        start = rng.uniform(straight_start, max(straight_start, length - 40.0))
        span = max(abs(turn) * cfg.min_curve_radius_m, min(length - start, rng.uniform(30.0, 90.0)))
        return np.array([[start, start + span, turn]])

    def _add_road(
        self, spec: dict, start: Float64Array, theta0: float, length: float, bends: np.ndarray
    ) -> RoadRec:
        heading = heading_profile(length, self.step, theta0, bends)
        ref = integrate_heading(np.asarray(start, dtype=np.float64), heading, self.step)
        road = RoadRec(index=len(self.roads), ref=ref, heading=heading, step=self.step, **spec)
        self.roads.append(road)
        return road

    def _build_road_lanes(self, road: RoadRec) -> None:
        """Split the road into pieces and create lanes, lines, edges and their links."""
        cfg, rng, step = self.cfg, self.rng, self.step
        n = road.ref.shape[0]
        lo, hi = cfg.lane_piece_m
        pieces = rng.uniform(lo, hi, size=int(road.length / lo) + 2)
        cuts = pieces.cumsum()
        cuts = cuts[cuts < road.length - 0.5 * lo]
        breaks = np.unique(np.concatenate([[0], np.round(cuts / step).astype(np.int64), [n - 1]]))
        road.breaks = breaks
        speed = road.speed_limit_mph

        # Cross-section: (offset, kind) of every line position, right edge to left edge.
        positions: list[tuple[float, str, str]] = []  # (offset, feature kind, boundary type)
        for direction in (1, -1):
            offs = road.car_offsets(direction)
            nlanes = offs.shape[0]
            sign = -1.0 if direction > 0 else 1.0
            for k in range(nlanes - 1):
                positions.append(
                    (
                        sign * (0.5 * road.median + (k + 1) * road.lane_width),
                        "line",
                        "ROAD_LINE_BROKEN_SINGLE_WHITE",
                    )
                )
            bike = road.bike_fwd if direction > 0 else road.bike_bwd
            if bike:
                positions.append(
                    (
                        sign * (0.5 * road.median + nlanes * road.lane_width),
                        "line",
                        "ROAD_LINE_SOLID_SINGLE_WHITE",
                    )
                )
            positions.append((road.edge_offset(direction), "edge", "ROAD_EDGE_BOUNDARY"))
        if road.median > 0:
            positions.append((-0.5 * road.median, "edge", "ROAD_EDGE_MEDIAN"))
            positions.append((0.5 * road.median, "edge", "ROAD_EDGE_MEDIAN"))
        else:
            centre = "ROAD_LINE_SOLID_DOUBLE_YELLOW"
            if road.kind == "minor" and road.n_fwd == 1:
                centre = str(
                    rng.choice(
                        [
                            "ROAD_LINE_BROKEN_SINGLE_YELLOW",
                            "ROAD_LINE_SOLID_SINGLE_YELLOW",
                            "ROAD_LINE_SOLID_DOUBLE_YELLOW",
                            "ROAD_LINE_PASSING_DOUBLE_YELLOW",
                        ],
                        p=[0.35, 0.25, 0.3, 0.1],
                    )
                )
            positions.append((0.0, "line", centre))
        offsets = np.array([p[0] for p in positions])
        # All line positions of all pieces at once: (L, n, 2).
        normal = left_normal(road.heading)
        grid = road.ref[None] + offsets[:, None, None] * normal[None]
        line_index: dict[tuple[int, int], tuple[int, str, str]] = {}  # (position, piece) -> ref
        for p in range(breaks.shape[0] - 1):
            a, b = breaks[p], breaks[p + 1] + 1
            for q, (_, kind, btype) in enumerate(positions):
                store = self.lines if kind == "line" else self.edges
                store.append((btype, grid[q, a:b]))
                line_index[(q, p)] = (len(store) - 1, "UNKNOWN" if kind == "edge" else btype, kind)

        nearest: dict[float, int] = {}

        def boundary_at(offset: float, piece: int) -> tuple[tuple[int, str], str]:
            q = nearest.get(offset)
            if q is None:
                q = nearest[offset] = int(np.argmin(np.abs(offsets - offset)))
            idx, btype, kind = line_index[(q, piece)]
            return (idx, btype), kind

        # Lanes: car lanes both directions, then bike lanes.
        npieces = breaks.shape[0] - 1
        for direction in (1, -1):
            offs = road.car_offsets(direction)
            grid_l = road.ref[None] + offs[:, None, None] * normal[None]
            table: list[list[int]] = []
            bike = road.bike_fwd if direction > 0 else road.bike_bwd
            lane_sets = [(k, offs[k], grid_l[k], False) for k in range(offs.shape[0])]
            if bike:
                boff = road.bike_offset(direction)
                lane_sets.append((-1, boff, road.ref + boff * normal, True))
            for k, off, pts, is_bike in lane_sets:
                row = []
                order = range(npieces) if direction > 0 else range(npieces - 1, -1, -1)
                for piece_no, p in enumerate(order):
                    a, b = breaks[p], breaks[p + 1] + 1
                    poly = pts[a:b] if direction > 0 else pts[a:b][::-1]
                    half = road.lane_width * 0.5 if not is_bike else road.bike_width * 0.5
                    inner = off + half if direction > 0 else off - half
                    outer = off - half if direction > 0 else off + half
                    lb, lkind = boundary_at(inner, p)
                    rb, rkind = boundary_at(outer, p)
                    rec = LaneRec(
                        polyline=poly,
                        lane_type="LANE_BIKE_LANE" if is_bike else road.lane_type,
                        speed_limit_mph=speed,
                        road=road.index,
                        direction=direction,
                        lane_index=k,
                        piece=piece_no,
                        sample_start=int(a if direction > 0 else b - 1),
                        left_boundary=lb,
                        right_boundary=rb,
                        boundary_kind=(lkind, rkind),
                        is_bike=is_bike,
                    )
                    row.append(len(self.lanes))
                    self.lanes.append(rec)
                for x, y in zip(row[:-1], row[1:]):
                    self.lanes[x].exits.append(y)
                    self.lanes[y].entries.append(x)
                if is_bike:
                    if direction > 0:
                        road.bike_fwd_lanes = row
                    else:
                        road.bike_bwd_lanes = row
                else:
                    table.append(row)
            # Same-direction neighbours (inner lane = left neighbour).
            for k in range(len(table) - 1):
                for p in range(npieces):
                    inner_l, outer_l = table[k][p], table[k + 1][p]
                    self.lanes[inner_l].right_neighbor = outer_l
                    self.lanes[outer_l].left_neighbor = inner_l
            bike_row = road.bike_fwd_lanes if direction > 0 else road.bike_bwd_lanes
            if bike_row and table:
                for p in range(npieces):
                    self.lanes[table[-1][p]].right_neighbor = bike_row[p]
                    self.lanes[bike_row[p]].left_neighbor = table[-1][p]
            if direction > 0:
                road.fwd = table
            else:
                road.bwd = table

    # ----- road-side features ----------------------------------------------------------------
    def _roadside(self, road: RoadRec, keep_clear: list[tuple[float, float]]) -> None:
        """Driveways, parking spots, speed bumps and mid-block crosswalks of a surface road."""
        cfg, rng = self.cfg, self.rng
        if road.kind == "freeway":
            return
        length = road.length
        blocked = list(keep_clear)
        # Mid-block crosswalk (also used by crossing pedestrians).
        if rng.random() < cfg.midblock_crosswalk_prob and length > 80.0:
            u_m = rng.uniform(30.0, length - 30.0)
            depth = self._uniform(cfg.crosswalk_depth_m)
            self._crosswalk(road, u_m, depth)
            self.midblock.append((road.index, float(u_m)))
            blocked.append((u_m - depth, u_m + depth))
        bump_prob = cfg.speed_bump_prob * (1.0 if road.kind == "minor" else 0.4)
        if rng.random() < bump_prob and length > 60:
            u_b = rng.uniform(20.0, length - 20.0)
            depth = rng.uniform(1.0, 3.0)
            w = abs(road.edge_offset(1)) + abs(road.edge_offset(-1))
            centre = road.points(
                np.array([u_b]), np.array([0.5 * (road.edge_offset(1) + road.edge_offset(-1))])
            )[0]
            theta = float(np.interp(u_b, np.arange(road.heading.shape[0]) * road.step, road.heading))
            self.bumps.append((road.index, float(u_b), float(depth), rectangle(centre, theta, depth, w)))
        for direction in (1, -1):
            edge = road.edge_offset(direction)
            sign = 1.0 if edge > 0 else -1.0
            count = rng.poisson(cfg.driveways_per_100m * length / 100.0)
            u_d = np.sort(rng.uniform(15.0, max(16.0, length - 15.0), size=count))
            widths = rng.uniform(3.0, 6.0, size=count)
            # Deep enough that a car parked at its far end clears the sidewalk.
            depths = road.sidewalk_offset + rng.uniform(8.0, 11.0, size=count)
            accepted = []
            for k, (u0, w) in enumerate(zip(u_d, widths)):
                if any(a - w <= u0 <= b + w for a, b in blocked):
                    continue
                accepted.append(k)
                blocked.append((u0 - 0.5 * w, u0 + 0.5 * w))
            if accepted:
                sel = np.asarray(accepted)
                u_sel = np.concatenate([u_d[sel], u_d[sel]])
                off = np.concatenate(
                    [
                        edge + sign * 0.5 * depths[sel],
                        np.full(sel.size, edge + sign * (road.sidewalk_offset + 5.0)),
                    ]
                )
                pts = road.points(u_sel, off)
                theta = np.interp(u_d[sel], np.arange(road.heading.shape[0]) * road.step, road.heading)
                for k in range(sel.size):
                    poly = rectangle(pts[k], theta[k] + 0.5 * np.pi, depths[sel[k]], widths[sel[k]])
                    self.driveways.append((poly, pts[sel.size + k], float(theta[k] + sign * 0.5 * np.pi)))
            park = road.park_fwd if direction > 0 else road.park_bwd
            if park:
                spots = np.arange(12.0, length - 12.0, 6.5) + rng.uniform(-0.5, 0.5)
                free = np.ones(spots.shape[0], dtype=bool)
                for a, b in blocked:
                    free &= ~((spots > a - 3.5) & (spots < b + 3.5))
                spots = spots[free]
                if spots.size:
                    off = np.full(spots.shape[0], edge - sign * 1.2)
                    xy = road.points(spots, off)
                    theta = np.interp(spots, np.arange(road.heading.shape[0]) * road.step, road.heading)
                    theta = theta if direction > 0 else theta + np.pi
                    self.parking.append(np.column_stack([xy, wrap_angle(theta)]))

    def _crosswalk(self, road: RoadRec, u_c: float, depth: float) -> None:
        half_r, half_l = road.edge_offset(1) - 0.3, road.edge_offset(-1) + 0.3
        u = np.array([u_c - 0.5 * depth, u_c + 0.5 * depth, u_c + 0.5 * depth, u_c - 0.5 * depth])
        off = np.array([half_r, half_r, half_l, half_l])
        self.crosswalks.append(road.points(u, off))

    # ----- junctions -------------------------------------------------------------------------
    def _junction(
        self,
        center: Float64Array,
        arm_specs: list[tuple[dict, float, int, bool]],
        control: str,
        lengths: Sequence[float | None],
    ) -> JunctionRec:
        """Create a junction and the roads of its arms.

        Args:
            center: (2,) junction centre.
            arm_specs: per arm ``(road spec, outward angle, signal group, major)``.
            control: one of the CONTROL_* kinds.
            lengths: per arm, the road length to build, or None when the arm's road is built by
                the caller (the road to the next junction of a corridor).
        """
        cfg, rng = self.cfg, self.rng
        corner = self._uniform(cfg.corner_radius_m)
        half = [self._half_width(spec) for spec, *_ in arm_specs]
        arms: list[ArmRec] = []
        for a, (spec, angle, group, major) in enumerate(arm_specs):
            need = 0.0
            for b, (_, angle_b, _, _) in enumerate(arm_specs):
                if b == a:
                    continue
                sin = abs(np.sin(angle_b - angle))
                if sin > 0.5:
                    need = max(need, half[b] / sin + half[a] * abs(np.cos(angle_b - angle)) / sin)
            crosswalk = (
                control != CONTROL_NONE and spec["kind"] != "freeway" and rng.random() < cfg.crosswalk_prob
            )
            depth = self._uniform(cfg.crosswalk_depth_m)
            setback = need + corner + (depth + 2.0 if crosswalk else 0.5)
            arms.append(
                ArmRec(
                    road=-1,
                    at_start=True,
                    angle=float(angle),
                    setback=float(setback),
                    group=group,
                    major=major,
                    crosswalk=crosswalk,
                    crosswalk_depth=depth,
                )
            )
        junction = JunctionRec(center=np.asarray(center, dtype=np.float64), arms=arms, control=control)
        index = len(self.junctions)
        self.junctions.append(junction)
        for arm, (spec, angle, _, _), length in zip(arms, arm_specs, lengths):
            if length is None:
                continue
            start = junction.center + arm.setback * unit(angle)
            road = self._add_road(spec, start, angle, length, self._bends(length, 25.0))
            road.start_junction = index
            arm.road = road.index
            arm.at_start = True
        return junction

    def _connect(self, jindex: int) -> None:
        """Connector lanes, conflicts, control devices and signal plans of a junction."""
        junction = self.junctions[jindex]
        starts, dirs0, ends, dirs1, meta = [], [], [], [], []
        for a, arm in enumerate(junction.arms):
            road = self.roads[arm.road]
            din = arm.in_direction
            table_in = road.bwd if din < 0 else road.fwd
            in_lanes = [row[-1] for row in table_in]
            bike_in = (road.bike_bwd_lanes if din < 0 else road.bike_fwd_lanes)[-1:]
            targets = []
            for b, arm_b in enumerate(junction.arms):
                if b == a:
                    continue
                turn = wrap_angle(arm_b.angle - (arm.angle + np.pi))
                movement = STRAIGHT if abs(turn) < np.radians(35) else (LEFT if turn > 0 else RIGHT)
                targets.append((b, arm_b, movement))
            has_straight = any(m == STRAIGHT for *_, m in targets)
            n_in = len(in_lanes)
            for b, arm_b, movement in targets:
                road_b = self.roads[arm_b.road]
                dout = -arm_b.in_direction
                table_out = road_b.fwd if dout > 0 else road_b.bwd
                out_lanes = [row[0] for row in table_out]
                bike_out = (road_b.bike_fwd_lanes if dout > 0 else road_b.bike_bwd_lanes)[:1]
                if not in_lanes or not out_lanes:
                    continue
                # Lanes per movement: all lanes go straight; the outer lane turns right, the inner
                # lane left. Without a straight arm (T-junction stem) the outer half turns right
                # and the inner half left, so every approach lane has somewhere to go.
                if movement == STRAIGHT:
                    ks = list(range(n_in))
                elif movement == RIGHT:
                    ks = [n_in - 1] if has_straight else list(range(n_in // 2, n_in))
                else:
                    ks = [0] if has_straight else list(range(0, max(1, n_in // 2)))
                pairs: list[tuple[int, int, bool]] = []
                for k in ks:
                    if movement == RIGHT:
                        out = len(out_lanes) - 1 - (n_in - 1 - k)
                    else:
                        out = k
                    pairs.append((in_lanes[k], out_lanes[min(max(out, 0), len(out_lanes) - 1)], False))
                if movement != LEFT and bike_in and bike_out:
                    pairs.append((bike_in[0], bike_out[0], True))
                for lane_in, lane_out, is_bike in pairs:
                    p0 = self.lanes[lane_in].polyline[-1]
                    p1 = self.lanes[lane_out].polyline[0]
                    h0 = polyline_headings(self.lanes[lane_in].polyline[-2:])[0]
                    h1 = polyline_headings(self.lanes[lane_out].polyline[:2])[0]
                    starts.append(p0)
                    ends.append(p1)
                    dirs0.append(unit(h0))
                    dirs1.append(unit(h1))
                    meta.append((lane_in, lane_out, a, b, movement, is_bike))
        if not meta:
            return
        p0, p1 = np.array(starts), np.array(ends)
        chord = np.hypot(*(p1 - p0).T)
        turn_mag = np.abs(
            wrap_angle(
                np.arctan2(np.array(dirs1)[:, 1], np.array(dirs1)[:, 0])
                - np.arctan2(np.array(dirs0)[:, 1], np.array(dirs0)[:, 0])
            )
        )
        scale = chord * (1.0 + 0.15 * turn_mag / (0.5 * np.pi))
        dense = hermite(p0, np.array(dirs0), p1, np.array(dirs1), scale, _CONNECTOR_SAMPLES)
        points, offsets = resample_many(dense, self.step, min_points=3)
        for c, (lane_in, lane_out, a, b, movement, is_bike) in enumerate(meta):
            src, dst = self.lanes[lane_in], self.lanes[lane_out]
            rec = LaneRec(
                polyline=points[offsets[c] : offsets[c + 1]],
                lane_type="LANE_BIKE_LANE" if is_bike else src.lane_type,
                speed_limit_mph=min(src.speed_limit_mph, dst.speed_limit_mph),
                junction=jindex,
                movement=movement,
                from_arm=a,
                to_arm=b,
                is_bike=is_bike,
                lane_index=src.lane_index,
            )
            src.exits.append(len(self.lanes))
            dst.entries.append(len(self.lanes))
            rec.entries.append(lane_in)
            rec.exits.append(lane_out)
            junction.connectors.append(len(self.lanes))
            self.lanes.append(rec)
        self._conflicts(junction)
        self._controls(jindex)

    def _conflicts(self, junction: JunctionRec) -> None:
        """Connector pairs whose paths cross (chords of the junction circle) or merge."""
        conn = [self.lanes[k] for k in junction.connectors]
        start = np.array([c.polyline[0] for c in conn]) - junction.center
        end = np.array([c.polyline[-1] for c in conn]) - junction.center
        a = np.arctan2(start[:, 1], start[:, 0])
        b = np.arctan2(end[:, 1], end[:, 0])
        span = (b - a) % (2 * np.pi)

        def inside(x: Float64Array) -> np.ndarray:  # x[j] strictly inside arc a_i -> b_i, (C, C)
            rel = (x[None, :] - a[:, None]) % (2 * np.pi)
            return (rel > 1e-6) & (rel < span[:, None] - 1e-6)

        crosses = inside(a) ^ inside(b)
        crosses = crosses & crosses.T
        src = np.array([c.entries[0] for c in conn])
        dst = np.array([c.exits[0] for c in conn])
        merge = dst[:, None] == dst[None, :]
        same_src = src[:, None] == src[None, :]
        bike = np.array([c.is_bike for c in conn])
        mixed = bike[:, None] != bike[None, :]
        conflicts = (crosses | merge) & ~same_src & ~mixed
        np.fill_diagonal(conflicts, False)
        junction.conflicts = conflicts

    def _controls(self, jindex: int) -> None:
        junction = self.junctions[jindex]
        rng = self.rng
        control = junction.control
        for k in junction.connectors:
            rec = self.lanes[k]
            arm = junction.arms[rec.from_arm]
            if control == CONTROL_SIGNAL:
                rec.control = CTRL_SIGNAL
            elif control == CONTROL_ALL_STOP:
                rec.control = CTRL_STOP
            elif control == CONTROL_MINOR_STOP:
                rec.control = (
                    CTRL_YIELD
                    if (arm.major and rec.movement == LEFT)
                    else (CTRL_NONE if arm.major else CTRL_STOP_MINOR)
                )
        # Stop signs on the approaches that must stop.
        if control in (CONTROL_ALL_STOP, CONTROL_MINOR_STOP):
            for arm in junction.arms:
                if control == CONTROL_MINOR_STOP and arm.major:
                    continue
                road = self.roads[arm.road]
                din = arm.in_direction
                table = road.bwd if din < 0 else road.fwd
                lanes_ = [row[-1] for row in table]
                edge = road.edge_offset(din)
                u0 = arm.stop_u(road) + (0.8 if arm.at_start else -0.8)
                pos = road.points(np.array([u0]), np.array([edge + np.sign(edge) * 0.6]))[0]
                self.stop_signs.append((pos, lanes_))
        if control != CONTROL_SIGNAL:
            return
        # Signal timing; light states over the simulated steps.
        junction.protected_left = len(junction.arms) == 4 and bool(
            rng.random() < self.cfg.protected_left_prob
        )
        junction.left_s = float(rng.uniform(6.0, 10.0)) if junction.protected_left else 0.0
        junction.green_s = (float(rng.uniform(15.0, 35.0)), float(rng.uniform(12.0, 28.0)))
        junction.yellow_s = float(rng.uniform(3.0, 4.0))
        junction.all_red_s = float(rng.uniform(1.0, 2.0))
        cycle = 2 * (junction.yellow_s + junction.all_red_s) + sum(junction.green_s) + 2 * junction.left_s
        junction.offset_s = float(rng.uniform(0.0, cycle))
        t = junction.offset_s + np.arange(self.num_sim_steps) * 0.1
        phase_group, phase_kind = _phase_table(junction, t % cycle)
        for k in junction.connectors:
            rec = self.lanes[k]
            if rec.is_bike:
                continue
            group = junction.arms[rec.from_arm].group
            mine = phase_group == group
            is_left = rec.movement == LEFT
            code = np.ones(t.shape[0], dtype=np.int8)
            raw = np.full(t.shape[0], "LANE_STATE_STOP", dtype=object)
            green = mine & (phase_kind == 1)
            yellow = mine & (phase_kind == 2)
            code[green] = 3
            code[yellow] = 2
            raw[green] = "LANE_STATE_GO"
            raw[yellow] = "LANE_STATE_CAUTION"
            permissive = green & is_left
            if is_left and junction.protected_left:
                arrow = mine & (phase_kind == 0)
                arrow_end = arrow & (_time_left_in_phase(junction, t % cycle) < junction.yellow_s)
                code[arrow] = 3
                code[arrow_end] = 2
                raw[arrow] = "LANE_STATE_ARROW_GO"
                raw[arrow_end] = "LANE_STATE_ARROW_CAUTION"
                raw[code == 1] = "LANE_STATE_ARROW_STOP"
            rec.signal = len(self.signals)
            self.signals.append(
                SignalRec(
                    lane=k,
                    stop_point=rec.polyline[0].copy(),
                    code=code,
                    permissive=permissive,
                    raw=raw.astype(str),
                )
            )

    def _walk_permission(self, junction: JunctionRec, arm: ArmRec) -> np.ndarray | None:
        """(S,) walk signal for crossing ``arm`` at a signalised junction; None elsewhere."""
        if junction.control != CONTROL_SIGNAL:
            return None
        cycle = 2 * (junction.yellow_s + junction.all_red_s) + sum(junction.green_s) + 2 * junction.left_s
        t = (junction.offset_s + np.arange(self.num_sim_steps) * 0.1) % cycle
        group, kind = _phase_table(junction, t)
        remaining = _time_left_in_phase(junction, t)
        other = 1 - arm.group
        return (group == other) & (kind == 1) & (remaining > 4.0)

    # ----- pedestrians ---------------------------------------------------------------------
    def _ped_paths(self) -> None:
        """Sidewalk walks, crosswalk crossings and jaywalking lines on every surface road.

        Every path is a sequence of ``(u, offset)`` road-frame samples; all paths of a road are
        mapped to the plane in one call.
        """
        rng = self.rng
        step = self.step
        all_frames: list[tuple[np.ndarray, np.ndarray, tuple[int, int], np.ndarray | None, str]] = []
        all_points: list[Float64Array] = []
        for road in self.roads:
            if not road.sidewalk:
                continue
            length = road.length
            sw_r = road.edge_offset(1) - road.sidewalk_offset
            sw_l = road.edge_offset(-1) + road.sidewalk_offset
            # (u, offset, first and last roadway sample, walk signal, kind)
            frames: list[tuple[np.ndarray, np.ndarray, tuple[int, int], np.ndarray | None, str]] = []
            # Walks along each side.
            for side in (sw_r, sw_l):
                for _ in range(2):
                    a, b = np.sort(rng.uniform(0.0, length, size=2))
                    if b - a < 20.0:
                        b = min(length, a + 40.0)
                    u = np.arange(a, b, step)
                    if rng.random() < 0.5:
                        u = u[::-1]
                    if u.size >= 4:
                        frames.append((u, np.full(u.shape, side), (-1, -1), None, "sidewalk"))
            # Crossings at junction crosswalks and mid-block crosswalks.
            crossings: list[tuple[float, np.ndarray | None]] = []
            for jindex in (road.start_junction, road.end_junction):
                if jindex < 0:
                    continue
                junction = self.junctions[jindex]
                for arm in junction.arms:
                    if arm.road != road.index or not arm.crosswalk:
                        continue
                    depth = arm.crosswalk_depth
                    u_c = -(1.0 + 0.5 * depth) if arm.at_start else length + 1.0 + 0.5 * depth
                    crossings.append((u_c, self._walk_permission(junction, arm)))
            for rindex, u_m in self.midblock:
                if rindex == road.index:
                    crossings.append((u_m, None))
            lat_n = max(int(abs(sw_l - sw_r) / step), 4)
            for u_c, walk in crossings:
                for _ in range(2):
                    start_side, end_side = (sw_r, sw_l) if rng.random() < 0.5 else (sw_l, sw_r)
                    away = 1.0 if u_c < 0.5 * length else -1.0
                    lead = rng.uniform(8.0, 35.0)
                    tail = rng.uniform(8.0, 35.0)
                    u_in = np.arange(u_c + away * lead, u_c, -away * step)
                    lat = np.linspace(start_side, end_side, lat_n)
                    u_out = np.arange(u_c, u_c + away * tail, away * step)[1:]
                    u = np.concatenate([u_in, np.full(lat.shape, u_c), u_out])
                    off = np.concatenate(
                        [np.full(u_in.shape, start_side), lat, np.full(u_out.shape, end_side)]
                    )
                    frames.append(
                        (u, off, (int(u_in.shape[0]), int(u_in.shape[0] + lat_n - 1)), walk, "crossing")
                    )
            # Jaywalking lines (used only by the jaywalking event).
            for _ in range(2):
                u_j = rng.uniform(15.0, max(16.0, length - 15.0))
                start_side, end_side = (sw_r, sw_l) if rng.random() < 0.5 else (sw_l, sw_r)
                angle = rng.uniform(-0.5, 0.5)
                lat = np.linspace(start_side, end_side, lat_n)
                u_cross = u_j + (lat - start_side) * np.tan(angle)
                u_in = np.arange(u_j - 6.0, u_j, step)
                u_out = np.arange(u_cross[-1], u_cross[-1] + 15.0, step)[1:]
                u = np.concatenate([u_in, u_cross, u_out])
                off = np.concatenate([np.full(u_in.shape, start_side), lat, np.full(u_out.shape, end_side)])
                frames.append((u, off, (int(u_in.shape[0]), int(u_in.shape[0] + lat_n - 1)), None, "jaywalk"))
            pts = road.points(np.concatenate([f[0] for f in frames]), np.concatenate([f[1] for f in frames]))
            all_frames.extend(frames)
            all_points.append(pts)
        if not all_frames:
            return
        # People round corners: smooth every path, then resample it evenly (all paths at once).
        offsets = np.zeros(len(all_frames) + 1, dtype=np.int64)
        np.cumsum([f[0].shape[0] for f in all_frames], out=offsets[1:])
        smooth = smooth_ragged(np.concatenate(all_points), offsets, _PED_CORNER_SIGMA_M / step)
        even, new_off, cum, spacing = resample_ragged(smooth, offsets, step)
        for c, (_, _, (a, b), walk, kind) in enumerate(all_frames):
            path = even[new_off[c] : new_off[c + 1]]
            wait, span = -1, (0.0, 0.0)
            if kind != "sidewalk":
                sa, sb = cum[offsets[c] + a], cum[offsets[c] + b]
                wait = int(round(sa / spacing[c])) if kind == "crossing" else -1
                span = (float(sa), float(sb))
            self.ped_paths.append(PedPath(path, wait, walk, kind, span))

    def _corners(self, junction: JunctionRec) -> None:
        """Curb curves joining the road edges of neighbouring arms."""
        order = sorted(range(len(junction.arms)), key=lambda a: junction.arms[a].angle % (2 * np.pi))
        p0s, d0s, p1s, d1s = [], [], [], []
        for i, a in enumerate(order):
            b = order[(i + 1) % len(order)]
            arm_a, arm_b = junction.arms[a], junction.arms[b]
            road_a, road_b = self.roads[arm_a.road], self.roads[arm_b.road]
            # The edge on the counter-clockwise side of arm a, and the clockwise side of arm b.
            side_a = road_a.edge_offset(-1) if arm_a.at_start else road_a.edge_offset(1)
            side_b = road_b.edge_offset(1) if arm_b.at_start else road_b.edge_offset(-1)
            pa = road_a.points(np.array([arm_a.stop_u(road_a)]), np.array([side_a]))[0]
            pb = road_b.points(np.array([arm_b.stop_u(road_b)]), np.array([side_b]))[0]
            p0s.append(pa)
            p1s.append(pb)
            d0s.append(unit(arm_a.angle + np.pi))
            d1s.append(unit(arm_b.angle))
        p0, p1 = np.array(p0s), np.array(p1s)
        chord = np.hypot(*(p1 - p0).T)
        dense = hermite(p0, np.array(d0s), p1, np.array(d1s), chord, _CONNECTOR_SAMPLES)
        points, offsets = resample_many(dense, self.step)
        for c in range(len(order)):
            self.edges.append(("ROAD_EDGE_BOUNDARY", points[offsets[c] : offsets[c + 1]]))
        for arm in junction.arms:
            if arm.crosswalk:
                road = self.roads[arm.road]
                u_c = (
                    -(1.0 + 0.5 * arm.crosswalk_depth)
                    if arm.at_start
                    else road.length + 1.0 + 0.5 * arm.crosswalk_depth
                )
                self._crosswalk(road, u_c, arm.crosswalk_depth)

    # ----- layouts ---------------------------------------------------------------------------
    def build(self) -> SynthMap:
        cfg, rng = self.cfg, self.rng
        weights = np.asarray(cfg.layout_weights, dtype=np.float64)
        layout = str(LAYOUTS[int(rng.choice(len(LAYOUTS), p=weights / weights.sum()))])
        control = CONTROL_NONE
        if layout in ("intersection4", "intersection3", "corridor"):
            four = layout != "intersection3"
            p_signal = cfg.signal_prob_4way if four else cfg.signal_prob_3way
            control = (
                CONTROL_SIGNAL
                if rng.random() < p_signal
                else (CONTROL_ALL_STOP if four else CONTROL_MINOR_STOP)
            )
            main, cross = self._road_spec("main"), self._road_spec("minor" if rng.random() < 0.6 else "main")
            jitter = np.radians(rng.uniform(-12.0, 12.0, size=2))
            main_angles = [0.0, np.pi + jitter[0] * 0.3]
            cross_angles = [0.5 * np.pi + jitter[0], 1.5 * np.pi + jitter[1]]
            if layout == "intersection4":
                specs = [
                    (main, main_angles[0], 0, True),
                    (cross, cross_angles[0], 1, False),
                    (dict(main), main_angles[1], 0, True),
                    (dict(cross), cross_angles[1], 1, False),
                ]
                lengths = [self._uniform(cfg.arm_length_m) for _ in specs]
                self._junction(np.zeros(2), specs, control, lengths)
            elif layout == "intersection3":
                stem = cross_angles[0] if rng.random() < 0.5 else cross_angles[1]
                specs = [
                    (main, main_angles[0], 0, True),
                    (cross, stem, 1, False),
                    (dict(main), main_angles[1], 0, True),
                ]
                lengths = [self._uniform(cfg.arm_length_m) for _ in specs]
                self._junction(np.zeros(2), specs, control, lengths)
            else:
                spacing = self._uniform(cfg.corridor_spacing_m)
                specs1 = [
                    (main, np.pi, 0, True),
                    (cross, cross_angles[0], 1, False),
                    (dict(main), 0.0, 0, True),
                    (dict(cross), cross_angles[1], 1, False),
                ]
                j1 = self._junction(
                    np.zeros(2),
                    specs1,
                    control,
                    [
                        self._uniform(cfg.arm_length_m),
                        self._uniform(cfg.arm_length_m),
                        None,
                        self._uniform(cfg.arm_length_m),
                    ],
                )
                stem_angle = (0.5 * np.pi if rng.random() < 0.5 else 1.5 * np.pi) + jitter[1] * 0.5
                minor = self._road_spec("minor")
                control2 = CONTROL_MINOR_STOP if rng.random() < 0.7 else CONTROL_SIGNAL
                specs2 = [
                    (dict(main), np.pi, 0, True),
                    (minor, stem_angle, 1, False),
                    (dict(main), 0.0, 0, True),
                ]
                j2 = self._junction(
                    np.array([spacing, 0.0]),
                    specs2,
                    control2,
                    [None, self._uniform(cfg.arm_length_m), self._uniform(cfg.arm_length_m)],
                )
                start = j1.center + j1.arms[2].setback * unit(0.0)
                stop = j2.center - j2.arms[0].setback * unit(0.0)
                road = self._add_road(
                    dict(main), start, 0.0, float(np.hypot(*(stop - start))), np.zeros((0, 3))
                )
                road.start_junction, road.end_junction = 0, 1
                j1.arms[2].road, j1.arms[2].at_start = road.index, True
                j2.arms[0].road, j2.arms[0].at_start = road.index, False
        else:
            spec = self._road_spec("freeway" if layout == "freeway" else "main")
            length = self._uniform(cfg.road_length_m)
            bends = np.zeros((0, 3))
            if rng.random() < max(cfg.bend_prob, 0.6):
                n_b = int(rng.integers(1, 3))
                edges_ = np.sort(rng.uniform(0.1 * length, 0.9 * length, size=2 * n_b)).reshape(n_b, 2)
                turns = np.radians(rng.uniform(10.0, cfg.max_bend_deg, size=n_b)) * rng.choice(
                    [-1.0, 1.0], size=n_b
                )
                radius = cfg.min_freeway_radius_m if layout == "freeway" else cfg.min_curve_radius_m
                spans = np.maximum(edges_[:, 1] - edges_[:, 0], np.abs(turns) * radius * 1.5)
                if layout == "freeway":
                    turns = np.sign(turns) * np.minimum(np.abs(turns), spans / radius)
                bends = np.column_stack([edges_[:, 0], edges_[:, 0] + spans, turns])
            self._add_road(spec, np.array([-0.5 * length, 0.0]), 0.0, length, bends)
        for road in self.roads:
            self._build_road_lanes(road)
        for jindex, junction in enumerate(self.junctions):
            self._connect(jindex)
            self._corners(junction)
        for road in self.roads:
            keep = []
            if road.start_junction >= 0:
                keep.append((-10.0, 20.0))
            if road.end_junction >= 0:
                keep.append((road.length - 20.0, road.length + 10.0))
            self._roadside(road, keep)
        self._ped_paths()
        parking = np.concatenate(self.parking) if self.parking else np.zeros((0, 3))
        return SynthMap(
            layout=layout,
            control=control,
            roads=self.roads,
            lanes=self.lanes,
            junctions=self.junctions,
            signals=self.signals,
            road_lines=self.lines,
            road_edges=self.edges,
            stop_signs=self.stop_signs,
            crosswalks=self.crosswalks,
            speed_bumps=self.bumps,
            driveways=self.driveways,
            parking=parking,
            ped_paths=self.ped_paths,
            rotation=float(rng.uniform(-np.pi, np.pi)),
            translation=rng.uniform(-cfg.max_offset_m, cfg.max_offset_m, size=2),
            grade=rng.uniform(-cfg.max_grade, cfg.max_grade, size=2),
            z0=float(rng.uniform(-20.0, 80.0)),
            id_base=int(rng.integers(1, 400)),
        )


def _phase_table(junction: JunctionRec, t: Float64Array) -> tuple[np.ndarray, np.ndarray]:
    """Active signal group and phase kind (0 left arrow, 1 green, 2 yellow, 3 all red) at times ``t``.

    The cycle is: group 0 left arrow, group 0 green, yellow, all red, then the same for group 1.
    """
    bounds = []
    for g in (0, 1):
        bounds += [
            (g, 0, junction.left_s),
            (g, 1, junction.green_s[g]),
            (g, 2, junction.yellow_s),
            (g, 3, junction.all_red_s),
        ]
    ends = np.cumsum([b[2] for b in bounds])
    idx = np.minimum(np.searchsorted(ends, t, side="right"), len(bounds) - 1)
    group = np.array([b[0] for b in bounds])[idx]
    kind = np.array([b[1] for b in bounds])[idx]
    return group, kind


def _time_left_in_phase(junction: JunctionRec, t: Float64Array) -> Float64Array:
    durations = []
    for group in (0, 1):
        durations += [junction.left_s, junction.green_s[group], junction.yellow_s, junction.all_red_s]
    ends = np.cumsum(durations)
    idx = np.minimum(np.searchsorted(ends, t, side="right"), len(durations) - 1)
    return ends[idx] - t


def build_map(rng: np.random.Generator, config: MapConfig, num_sim_steps: int) -> SynthMap:
    """Generate one map.

    Args:
        rng: the scenario's random generator (draws happen in a fixed order).
        config: map configuration.
        num_sim_steps: simulated steps (warm-up plus recorded) for which signal states are made.

    Returns:
        The map in its local frame, with the transform to the global frame.
    """
    return _Builder(rng, config, num_sim_steps).build()
