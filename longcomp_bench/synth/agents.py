"""Populating a map: who is where, on which route, with which driving style and which event.

Everything here runs once per scenario, before the simulation, and draws every random number
the simulation will need (the time loop itself is deterministic). Agents are placed in
arrays over all simulated agents ``A`` (more than the tracks that end up observed).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from scipy.signal import lfilter

from longcomp_bench.core.constants import STEP_SECONDS
from longcomp_bench.errors import ConfigError
from longcomp_bench.io.scenario import MPH_TO_MPS
from longcomp_bench.synth.config import SynthConfig
from longcomp_bench.synth.geometry import arc_length, hermite, resample_many, unit, wrap_angle
from longcomp_bench.synth.maps import (
    CONTROL_NONE,
    CTRL_NONE,
    CTRL_PED_SIGNAL,
    CTRL_SIGNAL,
    CTRL_STOP,
    CTRL_STOP_MINOR,
    CTRL_YIELD,
    LEFT,
    RIGHT,
    STRAIGHT,
    SynthMap,
)
from longcomp_bench.synth.routes import (
    REFERENCE_LATERAL_ACCEL,
    ROUTE_KEY_M,
    RouteSpec,
    RouteTable,
    build_routes,
    enumerate_paths,
    ped_route_spec,
)
from longcomp_bench.typing import Float64Array, Int64Array

VEHICLE: Final = 1
PEDESTRIAN: Final = 2
CYCLIST: Final = 3
TYPE_NAMES: Final = {VEHICLE: "VEHICLE", PEDESTRIAN: "PEDESTRIAN", CYCLIST: "CYCLIST"}
_DT: Final = STEP_SECONDS  # s, simulation step (WOMD rate)
_REACH_SAMPLES: Final = 16
_REACH_MARGIN_M: Final = 25.0  # m, kept beyond the sensor radius for route followers
_REACH_MARGIN_SCRIPTED_M: Final = 2.0  # m, for parked cars and standing pedestrians
_EVENT_CENTRE_SCALE_M: Final = 40.0  # m, distance scale of event agents' placement around the map centre
_STRIP_KEY: Final = 1.0e5  # m, separates strips in a flat search key
_SPEEDER_ROOM_M: Final = 60.0  # m, free road ahead a speeder is drawn with
_MANOEUVRE_SDC_SCALE_M: Final = 15.0  # m, distance scale of v2 manoeuvre agents' placement around the SDC
_LAUNCH_ROOM_M: Final = 60.0  # m, free road ahead of a vehicle that launches
_LAUNCH_LINE_M: Final = 40.0  # m, a vehicle this close to a stop sign (nobody between) can wait at its line
_LAUNCH_AT_LINE_M: Final = 1.0  # m, the front bumper of a vehicle waiting at a stop line is this far from it
_LAUNCH_MIN_LIMIT_MPS: Final = 13.0  # m/s, launches happen on roads with a limit above this (30 mph)
_LAUNCH_HOLD_DECEL: Final = 3.0  # m/s^2, holds a waiting vehicle at a standstill until it launches
_QUEUE_MIN_SPEED_MPS: Final = 14.0  # m/s, a late braker drives at least this fast
_FAST_TURN_RANGE_M: Final = (8.0, 70.0)  # m, distance to the junction of a fast turner at the start
_CYCLIST_BRAKE_DECEL: Final = (3.5, 5.0)  # m/s^2, hard braking of a fast cyclist
_CYCLIST_BRAKE_S: Final = (1.5, 3.0)  # s, duration of that brake
_CYCLIST_LATERAL_ACCEL: Final = (3.0, 4.0)  # m/s^2, cornering of a fast cyclist


@dataclass
class Strip:
    """One lane of one road direction over the road's whole length (pieces joined)."""

    road: int
    direction: int
    lane_index: int  # inner-to-outer car lane index, -1 bike lane
    lanes: list[int]
    points: Float64Array  # (n, 2) in travel order
    lane_of: Int64Array  # (n,) lane of the segment starting at each point
    s: Float64Array  # (n,) arc length
    lane_start_s: Float64Array  # (len(lanes),) s at which each piece starts

    @property
    def length(self) -> float:
        """Length of the path, metres."""
        return float(self.s[-1])


@dataclass
class Event:
    """A planted long-tail event: its kind, the simulated agent rows involved and its steps."""

    kind: str
    agents: tuple[int, ...]
    start: int = -1  # simulated step; -1 until known (filled from the simulation)
    end: int = -1
    s_range: tuple[float, float] | None = None  # route arc-length range where the event happens


@dataclass
class AgentSet:
    """One scenario's simulated agents, arrays over ``A`` agents (``S`` simulated steps).

    Attributes:
        obj_type: (A,) 1 vehicle, 2 pedestrian, 3 cyclist.
        follower: (A,) driven along a route by the simulator (else scripted).
        parked: (A,) parked vehicle (scripted, never moves).
        route: (A,) route index, -1 when scripted.
        s / v: (A,) initial arc length on the route (m) and speed (m/s).
        length / width / height: (A,) box size, m.
        a_max / b_comf / headway / min_gap: (A,) IDM parameters (m/s^2, m/s^2, s, m).
        lat_scale: (A,) curve speed multiplier (sqrt of lateral acceleration ratio).
        v_factor: (A,) desired speed as a multiple of the speed limit (vehicles).
        v_abs: (A,) desired speed, m/s, for pedestrians and cyclists (NaN for vehicles).
        bias_d: (A,) constant lateral offset from the route, m (cyclists keep right).
        lc_route / lc_step / lc_deadline / lc_duration / lc_cutin: planned lane change:
            target route, earliest and last step, duration (s), aggressive gap acceptance.
        lc_block_a / lc_block_b / lc_block_len: first route point of the lane-change road on the
            current and target routes, and the road's point count.
        hb_start / hb_end / hb_decel: hard-braking window (steps) and deceleration (m/s^2).
        ignore_signal / ignore_stop: red-light and stop-sign runners.
        gap_accept: (A,) critical gap when yielding, s.
        stop_wait: (A,) time stopped at a stop sign before proceeding, s.
        scripted_xy / scripted_heading: (A, S, 2) / (A, S) states of scripted agents.
        sdc: row of the self-driving car.
        sensor_range: (A,) observation radius for this agent's type, m.
        late_reaction: (A,) time headway (s) at which a late driver first notices what it must
            stop for; 0 for attentive drivers (every agent in v1).
    """

    obj_type: np.ndarray
    follower: np.ndarray
    parked: np.ndarray
    route: Int64Array
    s: Float64Array
    v: Float64Array
    length: Float64Array
    width: Float64Array
    height: Float64Array
    a_max: Float64Array
    b_comf: Float64Array
    headway: Float64Array
    min_gap: Float64Array
    lat_scale: Float64Array
    v_factor: Float64Array
    v_abs: Float64Array
    bias_d: Float64Array
    lc_route: Int64Array
    lc_step: Int64Array
    lc_deadline: Int64Array
    lc_duration: Float64Array
    lc_cutin: np.ndarray
    lc_block_a: Int64Array
    lc_block_b: Int64Array
    lc_block_len: Int64Array
    hb_start: Int64Array
    hb_end: Int64Array
    hb_decel: Float64Array
    ignore_signal: np.ndarray
    ignore_stop: np.ndarray
    gap_accept: Float64Array
    stop_wait: Float64Array
    scripted_xy: Float64Array
    scripted_heading: Float64Array
    sdc: int
    sensor_range: Float64Array
    late_reaction: Float64Array
    events: list[Event] = field(default_factory=list)

    @property
    def num_agents(self) -> int:
        """Number of agents."""
        return int(self.obj_type.shape[0])

    def subset(self, keep: np.ndarray) -> AgentSet:
        """The agents where ``keep`` (A,) is true, with the SDC and events re-indexed."""
        rows = np.flatnonzero(keep)
        new_index = np.full(self.num_agents, -1, dtype=np.int64)
        new_index[rows] = np.arange(rows.size)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray) and value.shape[:1] == (self.num_agents,):
                kwargs[f.name] = value[rows]
            else:
                kwargs[f.name] = value
        kwargs["sdc"] = int(new_index[self.sdc])
        kwargs["events"] = [
            Event(ev.kind, tuple(int(new_index[a]) for a in ev.agents), ev.start, ev.end, ev.s_range)
            for ev in self.events
            if all(keep[a] for a in ev.agents)
        ]
        return AgentSet(**kwargs)


@dataclass
class Population:
    """Agents plus the routes they follow and the map's dynamic tables."""

    agents: AgentSet
    routes: RouteTable
    signal_code: np.ndarray  # (G, S) int8, map lights then pedestrian walk signals
    signal_permissive: np.ndarray  # (G, S) bool
    conflicts: np.ndarray  # (C, C) bool
    conn_movement: Int64Array  # (C,)
    conn_major: np.ndarray  # (C,) bool: approach has priority (minor-stop junctions)


# ----------------------------------------------------------------------------------------------
def _strips(smap: SynthMap) -> list[Strip]:
    out = []
    for road in smap.roads:
        for direction, table, bikes in (
            (1, road.fwd, road.bike_fwd_lanes),
            (-1, road.bwd, road.bike_bwd_lanes),
        ):
            rows = [(k, row) for k, row in enumerate(table)] + ([(-1, bikes)] if bikes else [])
            for k, row in rows:
                polys = [smap.lanes[x].polyline for x in row]
                counts = [p.shape[0] - (1 if i else 0) for i, p in enumerate(polys)]
                pts = np.concatenate([p if i == 0 else p[1:] for i, p in enumerate(polys)])
                lane_of = np.repeat(np.asarray(row, dtype=np.int64), counts)
                bounds = np.cumsum(counts)[:-1]
                lane_of[bounds - 1] = np.asarray(row[1:], dtype=np.int64)
                s = arc_length(pts)
                starts = s[np.concatenate([[0], bounds - 1])]
                out.append(Strip(road.index, direction, k, list(row), pts, lane_of, s, starts))
    return out


@dataclass
class _StripTable:
    """Strips as arrays: per strip its pieces, neighbours and opposite inner lane."""

    length: Float64Array  # (K,)
    piece_start: Float64Array  # (K, P) s at which each piece starts, inf padding
    piece_lane: Int64Array  # (K, P) lane of each piece, -1 padding
    npieces: Int64Array  # (K,)
    lane_index: Int64Array  # (K,) car lane index, -1 bike
    inner: Int64Array  # (K,) strip of the next lane towards the centre, -1 none
    outer: Int64Array  # (K,) strip of the next lane towards the curb, -1 none
    outermost: np.ndarray  # (K,) the outermost car lane of its road direction
    opposite_inner: Int64Array  # (K,) inner car lane strip of the opposite direction, -1 none
    speed_limit: Float64Array  # (K,) m/s
    npoints: Int64Array  # (K,) points of the strip (the road's sample count)


def _strip_table(smap: SynthMap, strips: list[Strip]) -> _StripTable:
    k = len(strips)
    width = max(len(st.lanes) for st in strips)
    piece_start = np.full((k, width), np.inf)
    piece_lane = np.full((k, width), -1, dtype=np.int64)
    index = {(st.road, st.direction, st.lane_index): i for i, st in enumerate(strips)}
    widest: dict[tuple[int, int], int] = {}
    for st in strips:
        widest[(st.road, st.direction)] = max(widest.get((st.road, st.direction), -1), st.lane_index)
    for i, st in enumerate(strips):
        piece_start[i, : len(st.lanes)] = st.lane_start_s
        piece_lane[i, : len(st.lanes)] = st.lanes
    return _StripTable(
        length=np.array([st.length for st in strips]),
        piece_start=piece_start,
        piece_lane=piece_lane,
        npieces=np.array([len(st.lanes) for st in strips], dtype=np.int64),
        lane_index=np.array([st.lane_index for st in strips], dtype=np.int64),
        inner=np.array(
            [
                index.get((st.road, st.direction, st.lane_index - 1), -1) if st.lane_index > 0 else -1
                for st in strips
            ],
            dtype=np.int64,
        ),
        outer=np.array(
            [
                index.get((st.road, st.direction, st.lane_index + 1), -1) if st.lane_index >= 0 else -1
                for st in strips
            ],
            dtype=np.int64,
        ),
        outermost=np.array(
            [st.lane_index >= 0 and st.lane_index == widest[(st.road, st.direction)] for st in strips]
        ),
        opposite_inner=np.array(
            [index.get((st.road, -st.direction, 0), -1) for st in strips], dtype=np.int64
        ),
        speed_limit=np.array([smap.roads[st.road].speed_limit_mph for st in strips]) * MPH_TO_MPS,
        npoints=np.array([st.points.shape[0] for st in strips], dtype=np.int64),
    )


def _lane_csr(
    paths: list[tuple[tuple[int, ...], float]], num_lanes: int
) -> tuple[Int64Array, Int64Array, Float64Array]:
    """Lane -> paths containing it: ``(offsets (L+1,), path index (E,), cumulative weight (E,))``."""
    lane_ids: list[int] = []
    path_ids: list[int] = []
    weights: list[float] = []
    for p, (lanes, prob) in enumerate(paths):
        lane_ids.extend(lanes)
        path_ids.extend([p] * len(lanes))
        weights.extend([prob] * len(lanes))
    lane_arr = np.asarray(lane_ids, dtype=np.int64)
    order = np.argsort(lane_arr, kind="stable")
    lane_arr = lane_arr[order]
    path_arr = np.asarray(path_ids, dtype=np.int64)[order]
    w = np.asarray(weights)[order]
    offsets = np.searchsorted(lane_arr, np.arange(num_lanes + 1), side="left").astype(np.int64)
    return offsets, path_arr, w.cumsum()


def _pick_paths(
    lanes: Int64Array, u: Float64Array, csr: tuple[Int64Array, Int64Array, Float64Array]
) -> Int64Array:
    """For each lane, a path containing it, drawn by weight with uniforms ``u``; -1 if none."""
    offsets, path_arr, cum = csr
    lo, hi = offsets[lanes], offsets[lanes + 1]
    ok = hi > lo
    base = np.where(lo > 0, cum[np.maximum(lo - 1, 0)], 0.0)
    top = cum[np.maximum(hi - 1, 0)]
    q = base + u * (top - base)
    pos = np.clip(np.searchsorted(cum, q, side="right"), lo, np.maximum(hi - 1, lo))
    return np.where(ok, path_arr[np.minimum(pos, path_arr.shape[0] - 1)], -1)


def _vehicle_sizes(rng: np.random.Generator, n: int, truck_prob: float) -> tuple[Float64Array, ...]:
    truck = rng.random(n) < truck_prob
    length = np.where(
        truck, rng.uniform(7.0, 12.5, n), np.minimum(np.maximum(rng.normal(4.65, 0.4, n), 3.6), 6.0)
    )
    width = np.where(
        truck, rng.uniform(2.3, 2.6, n), np.minimum(np.maximum(rng.normal(1.98, 0.12, n), 1.6), 2.3)
    )
    height = np.where(
        truck, rng.uniform(2.8, 3.6, n), np.minimum(np.maximum(rng.normal(1.62, 0.18, n), 1.3), 2.2)
    )
    return length, width, height


def populate(
    smap: SynthMap,
    rng: np.random.Generator,
    config: SynthConfig,
    manoeuvre_rng: np.random.Generator | None = None,
) -> Population:
    """Place every agent, build their routes and plan the long-tail events of one scenario.

    ``manoeuvre_rng`` draws the manoeuvres added by generator v2 (needed when the config plants
    them); it is a stream of its own, so the draws of ``rng`` are the same as in v1.
    """
    tcfg, bcfg, ecfg = config.traffic, config.behavior, config.events
    steps = bcfg.warmup_steps + config.num_steps
    surface = smap.layout != "freeway"
    strips = _strips(smap)
    paths = enumerate_paths(smap, tcfg.turn_weights)
    csr = _lane_csr(paths, len(smap.lanes))

    st = _strip_table(smap, strips)

    # ----- moving vehicles: a gap process along every car strip -----------------------------
    car = np.flatnonzero(st.lane_index >= 0)
    mean_gap = float(rng.uniform(*tcfg.vehicle_gap_m))
    if smap.layout == "freeway":
        mean_gap *= 1.6
    lengths_strip = st.length[car]
    slots = int(np.ceil(lengths_strip.max() / (4.0 + tcfg.min_spawn_gap_m))) + 2
    size_l, size_w, size_h = (
        x.reshape(car.size, slots) for x in _vehicle_sizes(rng, car.size * slots, tcfg.truck_prob)
    )
    # A spawn gap is the jam gap plus a time headway at the road's speed limit plus an
    # exponential extra whose mean sets the scenario's traffic density.
    gaps = (
        tcfg.min_spawn_gap_m
        + tcfg.spawn_headway_s * st.speed_limit[car][:, None]
        + rng.exponential(mean_gap, size=(car.size, slots))
    )
    first = rng.uniform(0.0, mean_gap + 5.0, size=(car.size, 1))
    centre_step = 0.5 * (size_l[:, 1:] + size_l[:, :-1]) + gaps[:, 1:]
    pos = (
        first
        + 0.5 * size_l[:, :1]
        + np.concatenate([np.zeros((car.size, 1)), np.cumsum(centre_step, axis=1)], axis=1)
    )
    keep = (pos + 0.5 * size_l) < (lengths_strip[:, None] - 1.0)
    si, sj = np.nonzero(keep)
    if si.size == 0:  # a map always carries at least one car: the self-driving car
        si, sj = np.array([0]), np.array([0])
        pos[0, 0] = 0.3 * lengths_strip[0]
        keep[0, 0] = True
    veh_strip = car[si]
    veh_pos = pos[si, sj]
    veh_len, veh_wid, veh_hgt = size_l[si, sj], size_w[si, sj], size_h[si, sj]
    # Gap to the spawned vehicle ahead in the same strip (for consistent initial speeds).
    nj = np.minimum(sj + 1, slots - 1)
    nxt = np.where(keep[si, nj] & (sj + 1 < slots), pos[si, nj], np.inf)
    veh_gap_ahead = nxt - veh_pos - 0.5 * veh_len - 3.0
    n_veh = veh_pos.shape[0]

    # ----- cyclists: on bike lanes, or converted from outer-lane vehicles ----------------------
    bike = np.flatnonzero(st.lane_index < 0)
    n_cyc = int(rng.poisson(rng.uniform(*tcfg.cyclists_per_scenario))) if surface else 0
    cyc_strip = np.zeros(0, dtype=np.int64)
    cyc_pos = np.zeros(0)
    convert = np.zeros(n_veh, dtype=bool)
    if n_cyc and bike.size:
        cyc_strip = bike[rng.integers(0, bike.size, n_cyc)]
        cyc_pos = rng.uniform(0.1, 0.9, n_cyc) * st.length[cyc_strip]
    elif n_cyc:
        cand = np.flatnonzero(st.outermost[veh_strip])
        if cand.size > 1:  # never the first: it may be the only car
            convert[rng.choice(cand[1:], size=min(n_cyc, cand.size - 1), replace=False)] = True

    # ----- assemble followers: vehicles then cyclists ----------------------------------------
    f_strip = np.concatenate([veh_strip, cyc_strip])
    f_pos = np.concatenate([veh_pos, cyc_pos])
    f_type = np.concatenate(
        [np.where(convert, CYCLIST, VEHICLE), np.full(cyc_strip.shape[0], CYCLIST)]
    ).astype(np.int8)
    n_f = f_strip.shape[0]
    f_xy = _strip_xy(strips, f_strip, f_pos)
    centrality = np.exp(-np.sqrt((f_xy * f_xy).sum(axis=1)) / _EVENT_CENTRE_SCALE_M)
    piece = (st.piece_start[f_strip] <= f_pos[:, None]).sum(axis=1) - 1
    f_lane = st.piece_lane[f_strip, piece]
    f_s_in_lane = f_pos - st.piece_start[f_strip, piece]
    f_path = _pick_paths(f_lane, np.asarray(rng.random(n_f)), csr)

    # Lane changes (normal and cut-in) are planned before routes are built.
    remaining = st.length[f_strip] - f_pos
    inner, outer = st.inner[f_strip], st.outer[f_strip]
    neighbour_strip = np.where(
        (rng.random(n_f) < 0.5) & (inner >= 0), inner, np.where(outer >= 0, outer, inner)
    )
    cand_lc = (f_type == VEHICLE) & (remaining > 70.0) & (neighbour_strip >= 0)
    plan_lc = cand_lc & (rng.random(n_f) < bcfg.lane_change_prob)
    lc_cutin = np.zeros(n_f, dtype=bool)
    draw = rng.random(4)
    cut_agent = -1
    if draw[0] < ecfg.cut_in and cand_lc.any():
        options = np.flatnonzero(cand_lc)
        cut_agent = _weighted_pick(options, centrality[options], draw[1])
        plan_lc[cut_agent] = True
        lc_cutin[cut_agent] = True
    lc_agents = np.flatnonzero(plan_lc)
    lc_target_path = np.full(n_f, -1, dtype=np.int64)
    ns = neighbour_strip[lc_agents]
    tgt_lane = st.piece_lane[ns, np.minimum(piece[lc_agents], st.npieces[ns] - 1)]
    lc_target_path[lc_agents] = _pick_paths(tgt_lane, rng.random(lc_agents.size), csr)

    # U-turn: an inner-lane vehicle on a two-way surface road leaves the lane graph.
    uturn_agent = -1
    uturn_spec: RouteSpec | None = None
    if surface and draw[2] < ecfg.u_turn:
        ok = (f_type == VEHICLE) & (st.lane_index[f_strip] == 0) & (remaining > 60.0) & ~plan_lc
        cand = np.flatnonzero(ok & (st.opposite_inner[f_strip] >= 0))
        if cand.size:
            uturn_agent = _weighted_pick(cand, centrality[cand], draw[3])
            k = int(f_strip[uturn_agent])
            at = f_pos[uturn_agent] + float(rng.uniform(15.0, 40.0))
            uturn_spec = _uturn_route(smap, strips[k], strips[int(st.opposite_inner[k])], at, csr, paths, rng)

    # ----- route specs: distinct paths, lane-change targets, U-turn --------------------------
    used = np.unique(np.concatenate([f_path[f_path >= 0], lc_target_path[lc_target_path >= 0]]))
    specs = [RouteSpec(lanes=paths[int(p)][0]) for p in used]
    f_route = np.searchsorted(used, f_path).astype(np.int64)
    lc_route = np.where(lc_target_path >= 0, np.searchsorted(used, lc_target_path), -1).astype(np.int64)
    if uturn_spec is not None:
        f_route[uturn_agent] = len(specs)
        specs.append(uturn_spec)

    # ----- pedestrians -----------------------------------------------------------------------
    n_ped = int(rng.poisson(rng.uniform(*tcfg.pedestrians_per_scenario))) if surface and smap.ped_paths else 0
    ped_kinds = np.array([p.kind for p in smap.ped_paths])
    cross_paths = np.flatnonzero(ped_kinds == "crossing")
    walk_paths = np.flatnonzero(ped_kinds == "sidewalk")
    jay_paths = np.flatnonzero(ped_kinds == "jaywalk")
    standing = rng.random(n_ped) < tcfg.standing_pedestrian_share
    crossing = (rng.random(n_ped) < tcfg.crossing_pedestrian_share) & (cross_paths.size > 0)
    pick_cross = (
        cross_paths[rng.integers(0, cross_paths.size, n_ped)] if cross_paths.size else np.full(n_ped, -1)
    )
    pick_walk = walk_paths[rng.integers(0, walk_paths.size, n_ped)] if walk_paths.size else np.full(n_ped, -1)
    ped_path = np.where(crossing, pick_cross, pick_walk)
    ped_frac = rng.random(n_ped)
    ped_draw = rng.random(2)
    jaywalk = surface and bool(ped_draw[0] < ecfg.jaywalking) and jay_paths.size > 0
    erratic = surface and bool(ped_draw[1] < ecfg.erratic_pedestrian) and walk_paths.size > 0
    # Event pedestrians appear where the SDC will be: near the map centre (the junction).
    jay_path = _near_centre(smap, jay_paths, rng) if jaywalk else -1
    jay_start = float(rng.uniform(0.0, 3.0)) if jaywalk else 0.0
    err_path = _near_centre(smap, walk_paths, rng) if erratic else -1
    moving_ped = np.flatnonzero(~standing & (ped_path >= 0))
    ped_used = np.unique(
        np.concatenate([ped_path[moving_ped], [jay_path] if jaywalk else []]).astype(np.int64)
    )
    ped_route_of = np.full(len(smap.ped_paths) + 1, -1, dtype=np.int64)
    ped_route_of[ped_used] = len(specs) + np.arange(ped_used.size)
    specs.extend(ped_route_spec(smap.ped_paths[int(p)]) for p in ped_used)
    table, ped_code, _ = build_routes(smap, specs, steps)

    # Initial positions on routes: the spawn lane's start on the route plus the offset in it.
    f_s = _lane_start_on_route(table, f_route, f_lane) + f_s_in_lane
    ped_routes = ped_route_of[ped_path[moving_ped]]
    ped_s = np.zeros(moving_ped.size)
    if moving_ped.size:
        total = table.length[ped_routes]
        wait = table.ctrl_s[ped_routes, 0]
        # Crossers start before their crossing; walkers anywhere.
        limit = np.where(np.isfinite(wait), np.minimum(wait, total), total * 0.9)
        ped_s = ped_frac[moving_ped] * limit
    n_mped = moving_ped.size + int(jaywalk)

    # ----- scripted agents: parked vehicles, standing and erratic pedestrians ------------------
    occupancy = float(rng.uniform(*tcfg.parking_occupancy))
    spots = (
        smap.parking[rng.random(smap.parking.shape[0]) < occupancy] if smap.parking.size else np.zeros((0, 3))
    )
    drive_park = [d for d in smap.driveways if rng.random() < tcfg.driveway_parked_prob]
    parked_pose = np.concatenate(
        [
            spots,
            np.array([[c[0], c[1], h + np.pi * (rng.random() < 0.5)] for _, c, h in drive_park]).reshape(
                -1, 3
            ),
        ]
    )
    parked_pose[:, 2] = wrap_angle(parked_pose[:, 2] + rng.normal(0.0, 0.03, parked_pose.shape[0]))
    n_park = parked_pose.shape[0]
    p_len, p_wid, p_hgt = _vehicle_sizes(rng, n_park, tcfg.truck_prob * 0.5)
    stand = np.flatnonzero(standing & (ped_path >= 0))
    stand_xy = np.zeros((stand.size, 2))
    if stand.size:
        pp = [smap.ped_paths[int(ped_path[i])].points for i in stand]
        pick = [int(f * (p.shape[0] - 1)) for f, p in zip(ped_frac[stand], pp)]
        stand_xy = np.array([p[k] for p, k in zip(pp, pick)]) + rng.normal(0.0, 0.7, (stand.size, 2))
    stand_heading = rng.uniform(-np.pi, np.pi, stand.size)
    n_scripted = n_park + stand.size + int(erratic)
    scripted_xy = np.zeros((n_scripted, steps, 2))
    scripted_heading = np.zeros((n_scripted, steps))
    scripted_xy[:n_park] = parked_pose[:, None, :2]
    scripted_heading[:n_park] = parked_pose[:, None, 2]
    scripted_xy[n_park : n_park + stand.size] = stand_xy[:, None]
    scripted_heading[n_park : n_park + stand.size] = stand_heading[:, None]
    if erratic:
        start_pts = smap.ped_paths[err_path].points
        p0 = start_pts[int(np.argmin((start_pts * start_pts).sum(axis=1)))]
        scripted_xy[-1], scripted_heading[-1] = _erratic_walk(rng, p0, steps, bcfg.warmup_steps)

    # ----- one array over all agents: followers, moving pedestrians, scripted -------------------
    A = n_f + n_mped + n_scripted
    obj_type = np.concatenate(
        [
            f_type,
            np.full(n_mped, PEDESTRIAN),
            np.full(n_park, VEHICLE),
            np.full(stand.size + int(erratic), PEDESTRIAN),
        ]
    ).astype(np.int8)
    follower = np.zeros(A, dtype=bool)
    follower[: n_f + n_mped] = True
    parked = np.zeros(A, dtype=bool)
    parked[n_f + n_mped : n_f + n_mped + n_park] = True
    route = np.full(A, -1, dtype=np.int64)
    route[:n_f] = f_route
    route[n_f : n_f + moving_ped.size] = ped_routes
    s = np.zeros(A)
    s[:n_f] = f_s
    s[n_f : n_f + moving_ped.size] = ped_s
    if jaywalk:
        route[n_f + moving_ped.size] = ped_route_of[jay_path]
        s[n_f + moving_ped.size] = jay_start
    is_ped = obj_type == PEDESTRIAN
    is_cyc = obj_type == CYCLIST
    length = np.empty(A)
    width = np.empty(A)
    height = np.empty(A)
    length[:n_veh] = veh_len
    width[:n_veh] = veh_wid
    height[:n_veh] = veh_hgt
    length[n_veh:n_f], width[n_veh:n_f], height[n_veh:n_f] = 1.8, 0.8, 1.7
    length[n_f + n_mped : n_f + n_mped + n_park] = p_len
    width[n_f + n_mped : n_f + n_mped + n_park] = p_wid
    height[n_f + n_mped : n_f + n_mped + n_park] = p_hgt
    ped_l = np.minimum(np.maximum(rng.normal(0.85, 0.15, A), 0.4), 1.3)
    ped_w = np.minimum(np.maximum(rng.normal(0.8, 0.12, A), 0.4), 1.2)
    ped_h = np.minimum(np.maximum(rng.normal(1.72, 0.1, A), 1.1), 2.0)
    cyc_l = np.minimum(np.maximum(rng.normal(1.8, 0.12, A), 1.4), 2.2)
    cyc_w = np.minimum(np.maximum(rng.normal(0.8, 0.1, A), 0.5), 1.1)
    length = np.where(is_ped, ped_l, np.where(is_cyc, cyc_l, length))
    width = np.where(is_ped, ped_w, np.where(is_cyc, cyc_w, width))
    height = np.where(is_ped, ped_h, np.where(is_cyc, ped_h, height))

    a_max = rng.uniform(*bcfg.idm_accel, A)
    b_comf = rng.uniform(*bcfg.idm_decel, A)
    headway = rng.uniform(*bcfg.idm_headway_s, A)
    min_gap = rng.uniform(*bcfg.idm_min_gap_m, A)
    lat = rng.uniform(*bcfg.lateral_accel, A)
    v_factor = np.clip(rng.normal(1.0, bcfg.compliance_sd, A), *bcfg.compliance_range)
    v_abs = np.where(
        is_ped,
        rng.uniform(*bcfg.pedestrian_speed_mps, A),
        np.where(is_cyc, rng.uniform(*bcfg.cyclist_speed_mps, A), np.nan),
    )
    a_max = np.where(is_ped, 0.8 * a_max, np.where(is_cyc, 0.7 * a_max, a_max))
    min_gap = np.where(is_ped, 0.5, min_gap)
    headway = np.where(is_ped, 0.5, headway)
    # Cyclists riding in a car lane keep to its right; walkers spread across the sidewalk.
    bias_d = np.where(is_cyc & np.isin(np.arange(A), np.flatnonzero(convert)), -1.0, 0.0)
    bias_d = np.where(is_ped & follower, rng.uniform(-1.0, 1.0, A), bias_d)
    gap_accept = rng.uniform(*bcfg.gap_acceptance_s, A)
    stop_wait = rng.uniform(*bcfg.stop_wait_s, A)
    lat_scale = np.sqrt(lat / REFERENCE_LATERAL_ACCEL)
    lc_step = np.full(A, -1, dtype=np.int64)
    lc_deadline = np.full(A, -1, dtype=np.int64)
    lc_duration = rng.uniform(*bcfg.lane_change_duration_s, A)
    lc_route_all = np.full(A, -1, dtype=np.int64)
    lc_route_all[:n_f] = lc_route
    lc_cut = np.zeros(A, dtype=bool)
    lc_cut[:n_f] = lc_cutin
    lc_when = rng.integers(0, steps - 20, A)
    lc_step[:n_f] = np.where(lc_route >= 0, lc_when[:n_f], -1)
    lc_deadline[:n_f] = np.where(lc_route >= 0, lc_when[:n_f] + 60, -1)
    cut_draw = rng.random(2)
    if cut_agent >= 0:
        # The cut-in happens around the current step, quickly.
        lc_step[cut_agent] = bcfg.warmup_steps + int(cut_draw[0] * (config.current_index + 30))
        lc_deadline[cut_agent] = lc_step[cut_agent] + 40
        lc_duration[cut_agent] = 2.0 + 0.6 * float(cut_draw[1])
    here_lane = np.full(A, -1, dtype=np.int64)
    target_lane = np.full(A, -1, dtype=np.int64)
    block_points = np.zeros(A, dtype=np.int64)
    here_lane[:n_f] = st.piece_lane[f_strip, 0]
    target_lane[:n_f] = st.piece_lane[np.maximum(neighbour_strip, 0), 0]
    block_points[:n_f] = st.npoints[f_strip]
    lc_block_a, lc_block_b, lc_block_len = _lane_change_blocks(
        table, route, lc_route_all, here_lane, target_lane, block_points
    )

    hb_start = np.full(A, -1, dtype=np.int64)
    hb_end = np.full(A, -1, dtype=np.int64)
    hb_decel = np.zeros(A)
    ignore_signal = np.zeros(A, dtype=bool)
    ignore_stop = np.zeros(A, dtype=bool)
    events: list[Event] = []
    if cut_agent >= 0:
        events.append(Event("cut_in", (cut_agent,)))
    if uturn_agent >= 0:
        events.append(Event("u_turn", (uturn_agent,)))
    if jaywalk:
        lo, hi = smap.ped_paths[jay_path].cross_range
        events.append(Event("jaywalking", (n_f + moving_ped.size,), s_range=(lo, hi)))
    if erratic:
        events.append(Event("erratic_pedestrian", (A - 1,), 0, steps - 1))

    # Initial speeds: desired speed, capped by the gap ahead and by a red light or stop sign.
    point = _route_points(table, route, s, follower)
    vlim = table.vlim[point]
    vallow = table.vallow[point] * lat_scale
    v_des = np.where(np.isnan(v_abs), vlim * v_factor, v_abs)
    v0 = np.minimum(v_des, vallow)
    gap_cap = np.full(A, np.inf)
    gap_cap[:n_veh] = veh_gap_ahead[:n_veh] if veh_gap_ahead.shape[0] >= n_veh else np.inf
    v0 = np.minimum(v0, np.sqrt(2.0 * 2.0 * np.maximum(gap_cap, 0.0)))
    ctrl_dist, ctrl_k = _next_control(table, route, s, length)
    kind = np.where(ctrl_k >= 0, table.ctrl_kind[np.maximum(route, 0), np.maximum(ctrl_k, 0)], 0)
    sig = np.where(ctrl_k >= 0, table.ctrl_signal[np.maximum(route, 0), np.maximum(ctrl_k, 0)], -1)
    signal_code = np.concatenate(
        [
            np.stack([x.code for x in smap.signals]) if smap.signals else np.zeros((0, steps), dtype=np.int8),
            ped_code,
        ]
    ).astype(np.int8)
    red0 = (
        (sig >= 0) & (signal_code[np.maximum(sig, 0), 0] != 3)
        if signal_code.size
        else np.zeros(A, dtype=bool)
    )
    # Agents that must stop or may have to yield at their next line start slow enough to do so
    # (as if they had been braking for it), so that no one starts out committed mid-decision.
    permissive0 = np.zeros(A, dtype=bool)
    if smap.signals:
        perm_rows = np.concatenate(
            [np.stack([x.permissive for x in smap.signals]), np.zeros((ped_code.shape[0], steps), dtype=bool)]
        )
        permissive0 = (sig >= 0) & perm_rows[np.maximum(sig, 0), 0]
    must = (
        (kind == CTRL_STOP)
        | (kind == CTRL_STOP_MINOR)
        | (kind == CTRL_YIELD)
        | (kind == CTRL_PED_SIGNAL) & red0
        | (kind == CTRL_SIGNAL) & (red0 | permissive0)
    )
    v0 = np.where(must, np.minimum(v0, np.sqrt(2.0 * 2.0 * np.maximum(ctrl_dist - 2.0, 0.0))), v0)
    v0 = np.where(follower, np.maximum(v0, 0.0), 0.0)

    # ----- events that only change behaviour ----------------------------------------------------
    # Event agents are drawn with a preference for the map centre, where the SDC will be.
    here = np.zeros((A, 2))
    here[follower] = _route_xy(table, route[follower], s[follower])
    near_centre = np.exp(-np.sqrt((here * here).sum(axis=1)) / _EVENT_CENTRE_SCALE_M)
    draws = rng.random(16)
    moving_veh = np.flatnonzero(follower & (obj_type == VEHICLE) & (v0 > 3.0))
    # With the v2 manoeuvres on, hard brakes are planted with them (near the SDC).
    if draws[0] < ecfg.hard_braking and moving_veh.size and not ecfg.plants_manoeuvres:
        brakers = moving_veh
        if ecfg.hard_braking_min_speed_mps > 3.0:
            fast = moving_veh[v0[moving_veh] > ecfg.hard_braking_min_speed_mps]
            brakers = fast if fast.size else moving_veh
        i = _weighted_pick(brakers, near_centre[brakers], draws[1])
        if ecfg.event_window_s is None:
            start = bcfg.warmup_steps + int(draws[2] * (config.num_steps - 30))
        else:
            start = _window_step(ecfg.event_window_s, draws[2], config)
        lo_s, hi_s = ecfg.hard_braking_duration_s
        hb_start[i] = start
        hb_end[i] = start + int(lo_s * 10 + draws[3] * ((hi_s - lo_s) * 10))
        hb_decel[i] = ecfg.hard_braking_decel[0] + draws[4] * (
            ecfg.hard_braking_decel[1] - ecfg.hard_braking_decel[0]
        )
        events.append(Event("hard_braking", (i,), start, int(hb_end[i])))
    approaching = follower & (obj_type != PEDESTRIAN) & (ctrl_k >= 0) & (ctrl_dist > 5.0) & (ctrl_dist < 90.0)
    if smap.control != CONTROL_NONE and draws[5] < ecfg.red_light_running:
        eta = bcfg.warmup_steps + np.round(np.minimum(ctrl_dist, 1e4) / np.maximum(v0, 3.0) * 10.0).astype(
            np.int64
        )
        eta = np.minimum(np.maximum(eta, 0), steps - 1)
        red_at = (
            (sig >= 0) & (signal_code[np.maximum(sig, 0), eta] == 1)
            if signal_code.size
            else np.zeros(A, bool)
        )
        cand = np.flatnonzero(approaching & (kind == CTRL_SIGNAL) & red_at)
        if cand.size:
            i = _weighted_pick(cand, near_centre[cand], draws[6])
            ignore_signal[i] = True
            v0[i] = max(v0[i], min(v_des[i], vallow[i]))
            events.append(Event("red_light_running", (i,)))
    if draws[7] < ecfg.stop_sign_running:
        cand = np.flatnonzero(
            approaching & ((kind == CTRL_STOP) | (kind == CTRL_STOP_MINOR)) & (ctrl_dist > 20.0)
        )
        if cand.size:
            i = _weighted_pick(cand, near_centre[cand], draws[8])
            ignore_stop[i] = True
            v0[i] = min(v_des[i], vallow[i])
            events.append(Event("stop_sign_running", (i,)))
    if draws[9] < ecfg.near_conflict:
        yielding = (
            (kind == CTRL_YIELD)
            | (kind == CTRL_STOP_MINOR)
            | (kind == CTRL_STOP)
            | (
                (kind == CTRL_SIGNAL)
                & (table.ctrl_conn[np.maximum(route, 0), np.maximum(ctrl_k, 0)] >= 0)
                & _is_left(smap, table, route, ctrl_k)
            )
        )
        cand = np.flatnonzero(approaching & yielding & ~ignore_stop & ~ignore_signal)
        if cand.size:
            i = _weighted_pick(cand, near_centre[cand], draws[10])
            lo, hi = ecfg.near_conflict_gap_s
            gap_accept[i] = lo + draws[11] * (hi - lo)
            stop_wait[i] = 0.3
            events.append(Event("near_conflict", (i,)))
    if draws[12] < ecfg.speeding and moving_veh.size:
        # A speeder needs open road: among vehicles with room ahead, one near the centre; an
        # aggressive driver, it accelerates and corners harder too.
        room = np.minimum(gap_cap[moving_veh], ctrl_dist[moving_veh])
        open_road = moving_veh[room > _SPEEDER_ROOM_M]
        if open_road.size:
            i = _weighted_pick(open_road, near_centre[open_road], draws[13])
        else:
            i = int(moving_veh[int(np.argmax(room))])
        lo, hi = ecfg.speeding_factor
        v_factor[i] = lo + draws[14] * (hi - lo)
        a_max[i] = max(a_max[i], 2.5)
        lat_scale[i] *= 1.3
        v0[i] = min(vlim[i] * v_factor[i], vallow[i] * 1.3, np.sqrt(4.0 * max(gap_cap[i], 0.0)))
        events.append(Event("speeding", (i,), 0, steps - 1))

    # ----- the self-driving car: a moving vehicle heading into the (first) junction ---------------
    in_event = np.zeros(A, dtype=bool)
    in_event[[a for ev in events for a in ev.agents]] = True
    veh_rows = np.flatnonzero(follower & (obj_type == VEHICLE) & ~in_event)
    if veh_rows.size == 0:
        veh_rows = np.flatnonzero(follower & (obj_type == VEHICLE))
    # It must not run out of map during the window, and preferably approaches a junction.
    remaining = table.length[route[veh_rows]] - s[veh_rows]
    needed = np.maximum(v_des[veh_rows], v0[veh_rows]) * steps * _DT + 20.0
    score = np.where(remaining > needed, 1.0, 0.01)
    if smap.junctions:
        d = ctrl_dist[veh_rows]
        score *= np.where((ctrl_k[veh_rows] >= 0) & (d > 10.0) & (d < 80.0), 8.0, 1.0)
    else:
        centre = _route_xy(table, route[veh_rows], s[veh_rows])
        score *= np.exp(-np.sqrt((centre * centre).sum(axis=1)) / 60.0) + 0.05
    score = score * (0.3 + (v0[veh_rows] > 2.0))
    sdc = int(
        veh_rows[
            int(
                np.searchsorted(score.cumsum(), rng.random() * score.sum(), side="right").clip(
                    0, veh_rows.size - 1
                )
            )
        ]
    )

    late_reaction = np.zeros(A)
    if ecfg.plants_manoeuvres:
        # v2 manoeuvres go to agents the SDC will see throughout the prediction horizon: near it
        # from the current step to the end of the horizon (both driving at their initial speed).
        if manoeuvre_rng is None:
            raise ConfigError("populate: this configuration plants v2 manoeuvres and needs a manoeuvre_rng")
        now_s = (bcfg.warmup_steps + config.current_index) * _DT
        far = np.zeros(A)
        far_still = np.zeros(A)  # the same for an agent that waits where it starts (launches)
        start_xy = np.zeros((A, 2))
        start_xy[follower] = _route_xy(table, route[follower], s[follower])
        for ahead_s in (0.0, 3.0, 6.0):
            at = np.zeros((A, 2))
            s_at = np.minimum(s[follower] + v0[follower] * (now_s + ahead_s), table.length[route[follower]])
            at[follower] = _route_xy(table, route[follower], s_at)
            gap = at - at[sdc]
            far = np.maximum(far, np.sqrt((gap * gap).sum(axis=1)))
            gap = start_xy - at[sdc]
            far_still = np.maximum(far_still, np.sqrt((gap * gap).sum(axis=1)))
        near_sdc = np.exp(-far / _MANOEUVRE_SDC_SCALE_M)
        near_sdc_still = np.exp(-far_still / _MANOEUVRE_SDC_SCALE_M)
        near_sdc[sdc] = near_sdc_still[sdc] = 0.0
        plan = _Manoeuvres(
            follower=follower,
            obj_type=obj_type,
            route=route,
            s=s,
            stop_wait=stop_wait,
            v0=v0,
            v_des=v_des,
            v_abs=v_abs,
            vlim=vlim,
            point=point,
            a_max=a_max,
            headway=headway,
            v_factor=v_factor,
            lat_scale=lat_scale,
            gap_accept=gap_accept,
            hb_start=hb_start,
            hb_end=hb_end,
            hb_decel=hb_decel,
            late_reaction=late_reaction,
            ctrl_dist=ctrl_dist,
            ctrl_k=ctrl_k,
            kind=kind,
            sig=sig,
            signal_code=signal_code,
            permissive=perm_rows if smap.signals else None,
            near_sdc=near_sdc,
            near_sdc_still=near_sdc_still,
            gap_cap=gap_cap,
            ahead_row=np.where(np.isfinite(veh_gap_ahead), np.arange(n_veh) + 1, -1),
            sdc=sdc,
            events=events,
        )
        _plant_manoeuvres(plan, smap, table, config, manoeuvre_rng)

    sensor_range = np.where(
        obj_type == VEHICLE,
        rng.uniform(*config.sensor.vehicle_range_m),
        rng.uniform(*config.sensor.pedestrian_range_m),
    )
    agents = AgentSet(
        obj_type=obj_type,
        follower=follower,
        parked=parked,
        route=route,
        s=s,
        v=v0,
        length=length,
        width=width,
        height=height,
        a_max=a_max,
        b_comf=b_comf,
        headway=headway,
        min_gap=min_gap,
        lat_scale=lat_scale,
        v_factor=v_factor,
        v_abs=v_abs,
        bias_d=bias_d,
        lc_route=lc_route_all,
        lc_step=lc_step,
        lc_deadline=lc_deadline,
        lc_duration=lc_duration,
        lc_cutin=lc_cut,
        lc_block_a=lc_block_a,
        lc_block_b=lc_block_b,
        lc_block_len=lc_block_len,
        hb_start=hb_start,
        hb_end=hb_end,
        hb_decel=hb_decel,
        ignore_signal=ignore_signal,
        ignore_stop=ignore_stop,
        gap_accept=gap_accept,
        stop_wait=stop_wait,
        scripted_xy=_full_scripted(scripted_xy, A, n_f + n_mped, steps),
        scripted_heading=_full_scripted(scripted_heading, A, n_f + n_mped, steps),
        sdc=sdc,
        sensor_range=sensor_range,
        late_reaction=late_reaction,
        events=events,
    )
    agents = agents.subset(_reachable(agents, table, np.where(np.isnan(v_des), 0.0, v_des), steps))
    conflicts, movement, major = _connector_tables(smap)
    permissive = np.concatenate(
        [
            np.stack([x.permissive for x in smap.signals])
            if smap.signals
            else np.zeros((0, steps), dtype=bool),
            np.zeros(ped_code.shape, dtype=bool),
        ]
    )
    return Population(
        agents=agents,
        routes=table,
        signal_code=signal_code,
        signal_permissive=permissive,
        conflicts=conflicts,
        conn_movement=movement,
        conn_major=major,
    )


def _reachable(agents: AgentSet, table: RouteTable, v_des: Float64Array, steps: int) -> np.ndarray:
    """(A,) agents that may come within their sensor radius of the SDC, or act on one that does.

    Each agent's reachable positions over the simulated steps are bounded by its route from
    its start over ``steps`` at a speed bound (scripted agents: their precomputed states). An
    agent is kept when these positions pass within its sensor radius plus a margin of the
    SDC's reachable positions; the margin keeps queues and crossing traffic that could still
    influence observed agents. Culling the rest changes nothing the SDC could see in practice
    and saves most of the simulation.
    """
    horizon = steps * _DT
    v_bound = np.maximum(np.maximum(agents.v, v_des) * 1.25, 3.0)
    reach = np.where(agents.follower, v_bound * horizon, 0.0)
    frac = np.linspace(0.0, 1.0, _REACH_SAMPLES)
    s_samp = agents.s[:, None] + reach[:, None] * frac[None, :]
    fol = agents.follower
    route = np.repeat(np.maximum(agents.route, 0), _REACH_SAMPLES)
    xy = _route_xy(table, route, s_samp.ravel()).reshape(agents.num_agents, _REACH_SAMPLES, 2)
    picks = np.linspace(0, agents.scripted_xy.shape[1] - 1, _REACH_SAMPLES).astype(np.int64)
    xy = np.where(fol[:, None, None], xy, agents.scripted_xy[:, picks])
    ego = xy[agents.sdc]
    d = np.hypot(xy[:, :, None, 0] - ego[None, None, :, 0], xy[:, :, None, 1] - ego[None, None, :, 1]).min(
        axis=(1, 2)
    )
    margin = np.where(fol, _REACH_MARGIN_M, _REACH_MARGIN_SCRIPTED_M)
    keep = d < agents.sensor_range + margin
    keep[agents.sdc] = True
    for ev in agents.events:
        keep[list(ev.agents)] = True
    return keep


def _full_scripted(part: Float64Array, num: int, first: int, steps: int) -> Float64Array:
    out = np.zeros((num, steps) + part.shape[2:])
    out[first:] = part
    return out


def _route_points(table: RouteTable, route: Int64Array, s: Float64Array, active: np.ndarray) -> Int64Array:
    """Point index of each agent's position on its route (0 for inactive agents)."""
    r = np.maximum(route, 0)
    idx = np.searchsorted(table.search_key, r * ROUTE_KEY_M + s, side="right") - 1
    idx = np.minimum(np.maximum(idx, table.offsets[r]), table.offsets[r + 1] - 2)
    return np.where(active, idx, 0)


def _route_xy(table: RouteTable, route: Int64Array, s: Float64Array) -> Float64Array:
    idx = _route_points(table, route, s, np.ones(route.shape[0], dtype=bool))
    w = np.minimum(np.maximum((s - table.s[idx]) / table.seg_len[idx], 0.0), 1.0)
    return table.xy[idx] * (1 - w)[:, None] + table.xy[idx + 1] * w[:, None]


def _next_control(
    table: RouteTable, route: Int64Array, s: Float64Array, length: Float64Array
) -> tuple[Float64Array, Int64Array]:
    """Distance from the front bumper to the next junction entry, and its control slot (-1 none)."""
    r = np.maximum(route, 0)
    front = s + 0.5 * length
    ahead = (table.ctrl_s[r] > front[:, None]) & np.isfinite(table.ctrl_s[r]) & (route >= 0)[:, None]
    k = np.where(ahead.any(axis=1), np.argmax(ahead, axis=1), -1)
    dist = np.where(k >= 0, table.ctrl_s[r, np.maximum(k, 0)] - front, np.inf)
    return dist, k


def _is_left(smap: SynthMap, table: RouteTable, route: Int64Array, ctrl_k: Int64Array) -> np.ndarray:
    movement = np.array(
        [smap.lanes[k].movement for j in smap.junctions for k in j.connectors] + [-1], dtype=np.int64
    )
    conn = table.ctrl_conn[np.maximum(route, 0), np.maximum(ctrl_k, 0)]
    return (ctrl_k >= 0) & (movement[conn] == LEFT)


def _connector_tables(smap: SynthMap) -> tuple[np.ndarray, Int64Array, np.ndarray]:
    """Scenario-wide connector conflict matrix (block diagonal over junctions).

    Also each connector's movement and whether its approach has priority (minor-stop junctions).
    """
    n = sum(len(j.connectors) for j in smap.junctions)
    conflicts = np.zeros((n, n), dtype=bool)
    movement = np.zeros(n, dtype=np.int64)
    major = np.zeros(n, dtype=bool)
    start = 0
    for junction in smap.junctions:
        m = len(junction.connectors)
        conflicts[start : start + m, start : start + m] = junction.conflicts
        recs = [smap.lanes[k] for k in junction.connectors]
        movement[start : start + m] = [rec.movement for rec in recs]
        major[start : start + m] = [junction.arms[rec.from_arm].major for rec in recs]
        start += m
    return conflicts, movement, major


def _lane_start_on_route(table: RouteTable, route: Int64Array, lane: Int64Array) -> Float64Array:
    """(N,) arc length at which ``lane`` starts on ``route`` (each lane appears once on a route)."""
    owner = np.repeat(np.arange(table.num_routes), np.diff(table.lane_off))
    width = int(max(table.lane_seq.max(initial=0), lane.max(initial=0))) + 1
    keys = owner * width + table.lane_seq
    order = np.argsort(keys, kind="stable")
    at = np.searchsorted(keys[order], route * width + lane)
    at = np.minimum(at, max(keys.size - 1, 0))
    hit = keys[order][at] == route * width + lane if keys.size else np.zeros(route.shape, dtype=bool)
    return np.where(hit, table.lane_s0[order][at] if keys.size else 0.0, 0.0)


def _lane_change_blocks(
    table: RouteTable,
    route: Int64Array,
    lc_route: Int64Array,
    here_lane: Int64Array,
    target_lane: Int64Array,
    block_points: Int64Array,
) -> tuple[Int64Array, Int64Array, Int64Array]:
    """First route point of the lane-change road on the current and on the target route.

    Args:
        table: the routes.
        route: (A,) current routes.
        lc_route: (A,) target routes (-1: no lane change planned).
        here_lane: (A,) first lane piece of the road on the current route.
        target_lane: (A,) first lane piece of the road on the target route.
        block_points: (A,) points of that road.

    Returns:
        ``(block_a, block_b, block_len)``, -1 / 0 where no lane change is planned. A plan whose
        road is missing from either route is dropped (``lc_route`` set to -1 in place).
    """
    rows = np.flatnonzero(lc_route >= 0)
    block_a = np.full(route.shape[0], -1, dtype=np.int64)
    block_b = np.full(route.shape[0], -1, dtype=np.int64)
    block_len = np.zeros(route.shape[0], dtype=np.int64)
    a = _lane_first_point(table, route[rows], here_lane[rows])
    b = _lane_first_point(table, lc_route[rows], target_lane[rows])
    ok = (a >= 0) & (b >= 0)
    block_a[rows[ok]], block_b[rows[ok]] = a[ok], b[ok]
    block_len[rows[ok]] = block_points[rows[ok]]
    lc_route[rows[~ok]] = -1
    return block_a, block_b, block_len


def _lane_first_point(table: RouteTable, route: Int64Array, lane: Int64Array) -> Int64Array:
    """(N,) route point index where ``lane`` begins on ``route`` (-1 when it is not on it)."""
    s0 = _lane_start_on_route(table, route, lane)
    at = np.searchsorted(table.search_key, route * ROUTE_KEY_M + s0, side="left")
    at = np.minimum(np.maximum(at, table.offsets[route]), table.offsets[route + 1] - 1)
    found = table.lane[at] == lane
    return np.where(found, at, -1)


def _uturn_route(
    smap: SynthMap, here: Strip, opposite: Strip, at: float, csr: tuple, paths: list, rng: np.random.Generator
) -> RouteSpec:
    """A route that leaves ``here`` at arc length ``at``, turns around and continues on ``opposite``."""
    i = int(np.minimum(np.maximum(np.searchsorted(here.s, at), 2), here.points.shape[0] - 3))
    n = opposite.points.shape[0]
    j = int(np.minimum(np.maximum(n - 1 - i, 1), n - 3))
    p0, p1 = here.points[i], opposite.points[j]
    d0 = unit(np.arctan2(*(here.points[i + 1] - here.points[i])[::-1]))
    d1 = unit(np.arctan2(*(opposite.points[j + 1] - opposite.points[j])[::-1]))
    lateral = float(np.hypot(*(p1 - p0)))
    dense = hermite(p0[None], d0[None], p1[None], d1[None], np.array([max(2.5 * lateral, 12.0)]), 64)
    arc, _ = resample_many(dense, 0.5)
    tail_lane = opposite.lanes[-1]
    suffix: list[int] = []
    pick = _pick_paths(np.array([tail_lane]), rng.random(1), csr)[0]
    if pick >= 0:
        lanes = paths[int(pick)][0]
        suffix = list(lanes[lanes.index(tail_lane) + 1 :])
    pts = [here.points[: i + 1], arc[1:-1], opposite.points[j:]]
    lane_of = [here.lane_of[: i + 1], np.full(arc.shape[0] - 2, -1, dtype=np.int64), opposite.lane_of[j:]]
    for k in suffix:
        poly = smap.lanes[k].polyline
        pts.append(poly[1:])
        lane_of.append(np.full(poly.shape[0] - 1, k, dtype=np.int64))
    lane_arr = np.concatenate(lane_of)
    lane_arr[i] = -1  # the turn starts at point i
    return RouteSpec(points=np.concatenate(pts), point_lane=lane_arr)


def _weighted_pick(rows: np.ndarray, weight: np.ndarray, u: float) -> int:
    """The row at quantile ``u`` of the weights' cumulative sum."""
    cum = weight.cumsum()
    return int(rows[min(int(np.searchsorted(cum, u * cum[-1], side="right")), rows.size - 1)])


def _strip_xy(strips: list[Strip], strip: Int64Array, s: Float64Array) -> Float64Array:
    """(N, 2) points at arc length ``s`` along each agent's strip."""
    counts = np.array([x.points.shape[0] for x in strips])
    offsets = np.concatenate([[0], counts.cumsum()])
    pts = np.concatenate([x.points for x in strips])
    cum = np.concatenate([x.s for x in strips])
    owner = np.repeat(np.arange(len(strips)), counts)
    keys = owner * _STRIP_KEY + cum
    i = np.searchsorted(keys, strip * _STRIP_KEY + s, side="right") - 1
    i = np.minimum(np.maximum(i, offsets[strip]), offsets[strip + 1] - 2)
    w = np.minimum(np.maximum((s - cum[i]) / np.maximum(cum[i + 1] - cum[i], 1e-9), 0.0), 1.0)
    return pts[i] * (1.0 - w)[:, None] + pts[i + 1] * w[:, None]


def _near_centre(smap: SynthMap, candidates: np.ndarray, rng: np.random.Generator) -> int:
    """A pedestrian path drawn with weight decaying with its distance to the map centre."""
    mid = np.array([smap.ped_paths[int(k)].points.mean(axis=0) for k in candidates])
    weight = np.exp(-np.sqrt((mid * mid).sum(axis=1)) / _EVENT_CENTRE_SCALE_M)
    cum = weight.cumsum()
    return int(
        candidates[min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), candidates.size - 1)]
    )


def _erratic_walk(
    rng: np.random.Generator, p0: Float64Array, steps: int, warmup: int
) -> tuple[Float64Array, Float64Array]:
    """(S, 2) positions and (S,) headings of an erratic pedestrian: jerky speed and sudden turns.

    Speed is an AR(1) process with running bursts; the heading drifts and makes at least two
    sudden turns (over half a second each) inside the recorded window.
    """
    dt = 0.1
    noise = rng.normal(0.0, 0.35, steps)
    bursts = rng.random(steps) < 0.02
    target = np.where(bursts, 3.2, 1.4)
    # AR(1) speed, level_t = 0.9 level_{t-1} + 0.1 target_t + noise_t sqrt(dt), started at 1.4.
    drive = 0.1 * target + noise * np.sqrt(dt)
    drive[0] += 0.9 * 1.4
    speed = np.minimum(np.maximum(lfilter([1.0], [1.0, -0.9], drive), 0.0), 3.5)
    n_turns = 2 + int(rng.poisson(1.5))
    when = rng.integers(warmup, max(warmup + 1, steps - 6), n_turns)
    turns = np.zeros(steps)
    np.add.at(turns, when, rng.uniform(1.5, 3.0, n_turns) * rng.choice([-1.0, 1.0], n_turns))
    ramp = np.convolve(turns.cumsum(), np.ones(5) / 5.0)[:steps]
    heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0.0, 0.05, steps)) + ramp
    xy = p0 + np.concatenate([[[0.0, 0.0]], np.cumsum(dt * speed[:-1, None] * unit(heading[:-1]), axis=0)])
    return xy, wrap_angle(heading)


# ----- manoeuvres of generator v2 ---------------------------------------------------------------
def _window_step(window_s: tuple[float, float], u: float, config: SynthConfig) -> int:
    """Simulated step ``window_s`` seconds (at quantile ``u`` of the range) after the current step."""
    lo, hi = window_s
    return config.behavior.warmup_steps + config.current_index + int(round((lo + u * (hi - lo)) / _DT))


@dataclass
class _Manoeuvres:
    """The per-agent arrays (A,) that v2 manoeuvres read and change in place.

    As ``populate`` holds them after the v1 events are planted.
    """

    follower: np.ndarray
    obj_type: np.ndarray
    route: Int64Array
    s: Float64Array
    stop_wait: Float64Array
    v0: Float64Array
    v_des: Float64Array
    v_abs: Float64Array
    vlim: Float64Array
    point: Int64Array
    a_max: Float64Array
    headway: Float64Array
    v_factor: Float64Array
    lat_scale: Float64Array
    gap_accept: Float64Array
    hb_start: Int64Array
    hb_end: Int64Array
    hb_decel: Float64Array
    late_reaction: Float64Array
    ctrl_dist: Float64Array
    ctrl_k: Int64Array
    kind: Int64Array
    sig: Int64Array
    signal_code: np.ndarray  # (G, S)
    permissive: np.ndarray | None  # (G, S)
    near_sdc: Float64Array  # (A,) preference: decays with the largest distance to the SDC over the horizon
    near_sdc_still: Float64Array  # (A,) the same for an agent waiting where it starts
    gap_cap: Float64Array
    ahead_row: Int64Array  # (n_veh,) the spawned vehicle ahead in the same lane, -1 none
    sdc: int
    events: list[Event]


def _plant_manoeuvres(
    m: _Manoeuvres, smap: SynthMap, table: RouteTable, config: SynthConfig, rng: np.random.Generator
) -> None:
    """Plant the manoeuvres of generator v2 (``docs/synthetic_data.md``).

    Each goes on an agent that no other event uses (nor the SDC), with a preference for agents near the SDC
    at the current step.

    * queue braking: a fast vehicle heading for a red light or a stop sign, or for the end of a
      queue (a stopped vehicle ahead), notices it late (``late_reaction``) and brakes hard;
    * launch: a vehicle waiting at a stop sign's line, or on open road, pulls away hard inside
      the prediction horizon;
    * fast turn: a vehicle approaching a junction on a turning route corners fast;
    * fast cyclist: a road cyclist rides fast, corners harder, and may brake hard;
    * hard braking (v1's event, planted here with the others): a vehicle brakes hard from speed.
    """
    A = m.obj_type.shape[0]
    taken = np.zeros(A, dtype=bool)
    taken[[a for ev in m.events for a in ev.agents]] = True
    taken[m.sdc] = True
    for attempt in range(config.events.manoeuvre_attempts):
        _plant_once(m, smap, table, config, rng.random(32), taken, first=attempt == 0)


def _plant_once(
    m: _Manoeuvres,
    smap: SynthMap,
    table: RouteTable,
    config: SynthConfig,
    draws: Float64Array,
    taken: np.ndarray,
    *,
    first: bool,
) -> None:
    """One attempt at each v2 manoeuvre and at a hard brake, with uniforms ``draws``.

    The fast cyclist is tried only on the ``first``; ``taken`` (A,) marks the agents already in an event and
    is updated.
    """
    ecfg = config.events
    steps = config.behavior.warmup_steps + config.num_steps
    now_s = (config.behavior.warmup_steps + config.current_index) * _DT
    lo_w, hi_w = ecfg.event_window_s if ecfg.event_window_s is not None else (0.0, 2.0)
    A = m.obj_type.shape[0]
    vehicle = m.follower & (m.obj_type == VEHICLE)
    r = np.maximum(m.route, 0)
    vallow = table.vallow[m.point]
    # Movement of each scenario connector (-1: the padding entry that ctrl_conn -1 reads).
    movement = np.array(
        [smap.lanes[k].movement for j in smap.junctions for k in j.connectors] + [-1], dtype=np.int64
    )

    def uniform(bounds: tuple[float, float], u: float) -> float:
        return float(bounds[0] + u * (bounds[1] - bounds[0]))

    def pick(cand: np.ndarray, u: float) -> int:
        return _weighted_pick(cand, m.near_sdc[cand] + 1e-9, u)

    # Hard braking from speed, inside the window.
    if draws[22] < ecfg.hard_braking:
        cand = np.flatnonzero(vehicle & ~taken & (m.v0 > ecfg.hard_braking_min_speed_mps))
        if cand.size:
            # Faster vehicles are likelier: braking from speed is what a forecast misses most.
            i = _weighted_pick(cand, (m.near_sdc[cand] + 1e-9) * m.v0[cand] ** 2, draws[23])
            start = _window_step((lo_w, hi_w), draws[24], config)
            lo_s, hi_s = ecfg.hard_braking_duration_s
            m.hb_start[i] = start
            m.hb_end[i] = start + int(lo_s * 10 + draws[25] * ((hi_s - lo_s) * 10))
            m.hb_decel[i] = uniform(ecfg.hard_braking_decel, draws[26])
            taken[i] = True
            m.events.append(Event("hard_braking", (i,), start, int(m.hb_end[i])))

    # Queue braking.
    if draws[0] < ecfg.queue_braking:
        factor = uniform(ecfg.queue_braking_factor, draws[1])
        react = uniform(ecfg.queue_braking_reaction_s, draws[2])
        v_fast = np.minimum(m.vlim * factor, vallow * m.lat_scale)
        eta = np.minimum(m.ctrl_dist, 1e4) / np.maximum(v_fast, 1.0)
        at = np.minimum(config.behavior.warmup_steps + np.round(eta / _DT).astype(np.int64), steps - 1)
        red = np.zeros(A, dtype=bool)
        if m.signal_code.size:
            red = (m.sig >= 0) & (m.signal_code[np.maximum(m.sig, 0), at] != 3)
        stops = (m.ctrl_k >= 0) & (
            ((m.kind == CTRL_SIGNAL) & red) | (m.kind == CTRL_STOP) | (m.kind == CTRL_STOP_MINOR)
        )
        # It notices the line ``react`` seconds before reaching it: inside the prediction horizon.
        notice = eta - react
        # Nothing else ahead that it would notice first (the queue at the line is fine: it is
        # what the late driver runs into).
        clear = m.gap_cap > np.minimum(m.ctrl_dist, v_fast * (react + 1.0))
        ok = (
            vehicle
            & ~taken
            & stops
            & clear
            & (v_fast > _QUEUE_MIN_SPEED_MPS)
            & (notice > now_s + lo_w)
            & (notice < now_s + hi_w)
        )
        cand = np.flatnonzero(ok)
        leader = -1
        if cand.size == 0:
            # The end of a queue: the vehicle ahead in the lane stands still, far enough ahead.
            rows = np.flatnonzero(
                vehicle[: m.ahead_row.size] & ~taken[: m.ahead_row.size] & (m.ahead_row >= 0)
            )
            lead = m.ahead_row[rows]
            usable = ~taken[lead] & m.follower[lead] & (m.obj_type[lead] == VEHICLE)
            rows, lead = rows[usable], lead[usable]
            free = (m.gap_cap[rows] - react * v_fast[rows]) / np.maximum(v_fast[rows], 1.0)
            fits = (v_fast[rows] > _QUEUE_MIN_SPEED_MPS) & (free > now_s + lo_w) & (free < now_s + hi_w + 1.0)
            if fits.any():
                k = pick(np.flatnonzero(fits), draws[3])
                cand, leader = np.array([rows[k]]), int(lead[k])
        if cand.size:
            i = pick(cand, draws[4]) if leader < 0 else int(cand[0])
            m.v_factor[i] = factor
            m.v_des[i] = m.vlim[i] * factor
            m.v0[i] = min(m.vlim[i] * factor, vallow[i] * m.lat_scale[i])
            m.a_max[i] = max(m.a_max[i], 2.0)
            m.late_reaction[i] = react
            agents: tuple[int, ...] = (i,)
            if leader >= 0:
                # A vehicle stopped in the lane (the tail of a jam): it stays put.
                m.v0[leader] = 0.0
                m.hb_start[leader], m.hb_end[leader], m.hb_decel[leader] = 0, steps, _LAUNCH_HOLD_DECEL
                agents = (i, leader)
            taken[list(agents)] = True
            m.events.append(Event("queue_braking", agents))

    # Launch: first in line at a stop sign, it waits there until a step inside the window, or
    # else it waits on open road (a car that stopped to let someone cross); then it pulls away hard.
    if draws[5] < ecfg.launch and smap.layout != "freeway":  # nobody waits in a freeway lane
        # Straight through the junction (turns would cap the speed it reaches).
        at_sign = (
            (m.ctrl_k >= 0)
            & ((m.kind == CTRL_STOP) | (m.kind == CTRL_STOP_MINOR))
            & (movement[table.ctrl_conn[r, np.maximum(m.ctrl_k, 0)]] == STRAIGHT)
        )
        first_in_line = (m.ctrl_dist < _LAUNCH_LINE_M) & (m.gap_cap > m.ctrl_dist)
        cand = np.flatnonzero(vehicle & ~taken & at_sign & first_in_line)
        room = np.minimum(m.gap_cap, m.ctrl_dist)
        open_road = np.flatnonzero(
            vehicle & ~taken & (room > _LAUNCH_ROOM_M) & (m.vlim > _LAUNCH_MIN_LIMIT_MPS)
        )
        if cand.size or open_road.size:
            go = _window_step((lo_w, hi_w), draws[7], config)
            if cand.size:
                i = _weighted_pick(cand, m.near_sdc_still[cand] + 1e-9, draws[6])
                # At the line already, stopped: the stop sign holds it until ``go`` (then it still
                # yields as the junction requires).
                m.s[i] += m.ctrl_dist[i] - _LAUNCH_AT_LINE_M
                m.stop_wait[i] = go * _DT
            else:
                i = _weighted_pick(open_road, m.near_sdc_still[open_road] + 1e-9, draws[6])
                m.hb_start[i], m.hb_end[i], m.hb_decel[i] = 0, go, _LAUNCH_HOLD_DECEL
            m.v0[i] = 0.0
            m.a_max[i] = uniform(ecfg.launch_accel, draws[8])
            m.v_factor[i] = max(m.v_factor[i], uniform((1.2, 1.4), draws[9]))
            m.v_des[i] = m.vlim[i] * m.v_factor[i]
            m.headway[i] = min(m.headway[i], 1.0)
            taken[i] = True
            m.events.append(Event("launch", (i,), go, go + 60))

    # Fast turn.
    if draws[10] < ecfg.fast_turn and smap.junctions:
        conn = table.ctrl_conn[r, np.maximum(m.ctrl_k, 0)]
        turning = (m.ctrl_k >= 0) & np.isin(movement[conn], (LEFT, RIGHT))
        v_fast = np.maximum(m.v0, 3.0)
        eta = np.minimum(m.ctrl_dist, 1e4) / v_fast
        at = np.minimum(config.behavior.warmup_steps + np.round(eta / _DT).astype(np.int64), steps - 1)
        # Through a free movement: no control, the major road's yield-free turns, or a green light.
        free = (m.kind == CTRL_NONE) | (m.kind == CTRL_YIELD)
        if m.signal_code.size:
            green = (m.sig >= 0) & (m.signal_code[np.maximum(m.sig, 0), at] == 3)
            free |= (m.kind == CTRL_SIGNAL) & green
        near = (m.ctrl_dist > _FAST_TURN_RANGE_M[0]) & (m.ctrl_dist < _FAST_TURN_RANGE_M[1])
        ok = vehicle & ~taken & turning & free & near & (eta < now_s + hi_w + 1.0)
        cand = np.flatnonzero(ok)
        if cand.size:
            i = pick(cand, draws[11])
            m.lat_scale[i] = np.sqrt(
                uniform(ecfg.fast_turn_lateral_accel, draws[12]) / REFERENCE_LATERAL_ACCEL
            )
            m.v_factor[i] = max(m.v_factor[i], uniform((1.15, 1.35), draws[13]))
            m.v_des[i] = m.vlim[i] * m.v_factor[i]
            m.v0[i] = max(
                m.v0[i], min(m.v_des[i], vallow[i] * m.lat_scale[i], np.sqrt(4.0 * max(m.gap_cap[i], 0.0)))
            )
            m.a_max[i] = max(m.a_max[i], 2.5)
            m.gap_accept[i] = min(m.gap_accept[i], 3.0)
            taken[i] = True
            m.events.append(Event("fast_turn", (i,)))

    # Fast cyclist.
    if draws[14] < ecfg.fast_cyclist and first:
        cand = np.flatnonzero(m.follower & (m.obj_type == CYCLIST) & ~taken)
        if cand.size:
            i = pick(cand, draws[15])
            m.v_abs[i] = uniform(ecfg.fast_cyclist_speed_mps, draws[16])
            m.v_des[i] = m.v_abs[i]
            m.lat_scale[i] = np.sqrt(uniform(_CYCLIST_LATERAL_ACCEL, draws[17]) / REFERENCE_LATERAL_ACCEL)
            m.a_max[i] = max(m.a_max[i], 1.5)
            m.v0[i] = max(
                m.v0[i], min(m.v_abs[i], vallow[i] * m.lat_scale[i], np.sqrt(4.0 * max(m.gap_cap[i], 0.0)))
            )
            start, end = 0, steps - 1
            if draws[18] < ecfg.fast_cyclist_brake_prob:
                start = _window_step((lo_w, hi_w), draws[19], config)
                end = start + int(round(uniform(_CYCLIST_BRAKE_S, draws[20]) / _DT))
                m.hb_start[i], m.hb_end[i] = start, end
                m.hb_decel[i] = uniform(_CYCLIST_BRAKE_DECEL, draws[21])
            taken[i] = True
            m.events.append(Event("fast_cyclist", (i,), start, end))
