"""The traffic simulation: a block of scenarios stepped together, vectorised over all agents.

The agents of every scenario of a block live in flat arrays; route followers (vehicles,
cyclists, walking pedestrians) come first, so the driving logic runs on a contiguous prefix
of ``F`` agents and the scripted ones (parked cars, standing or erratic pedestrians, which
follow precomputed states) only appear as obstacles. The only Python loop runs over time steps.

Route followers move along their routes with the Intelligent Driver Model (IDM), reacting to
the most constraining of three obstacles:

* the leader on the same lane sequence (agents sorted by lane and position along it),
* any road user ahead within the driving corridor (a perception check redone every few steps,
  with the gap to the detected obstacle updated every step),
* a virtual stop line when a signal, stop sign, yield rule or walk signal says so.

A late driver (generator v2's queue braking) sees none of the three until the nearest is closer
than its reaction headway; from then on it sees them like everyone else.

Scenarios of a block never influence each other: perception pairs and junction cells are per
scenario, and car following is keyed by lane ids, which are distinct between scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.core.constants import STEP_SECONDS
from longcomp_bench.core.geometry import wrap_angle
from longcomp_bench.synth.agents import PEDESTRIAN, VEHICLE, Population
from longcomp_bench.synth.config import SynthConfig
from longcomp_bench.synth.maps import (
    CTRL_PED_GAP,
    CTRL_PED_SIGNAL,
    CTRL_SIGNAL,
    CTRL_STOP,
    CTRL_STOP_MINOR,
    CTRL_YIELD,
    LEFT,
)
from longcomp_bench.synth.routes import MAX_CONTROLS, ROUTE_KEY_M
from longcomp_bench.typing import Float64Array

DT: Final = STEP_SECONDS  # s, simulation step (WOMD rate)
_LANE_KEY: Final = 1.0e4  # m, separates lanes in the sorted occupancy key (lanes are < 1e4 m)
_LOOKAHEAD_LANES: Final = 3
_STOP_MARGIN_M: Final = 0.3  # front bumper stops this far before a stop line
_STOPPED_MPS: Final = 0.3
_AT_LINE_M: Final = 3.0  # m, stopped this close to a stop sign's line counts as having stopped
_YIELD_RANGE_M: Final = 40.0  # m, yielding is decided within this distance of the line
_TTA_RANGE_M: Final = 150.0  # m, approaching traffic farther away never blocks a yielder
_CLAIM_RANGE_M: Final = 15.0  # m, a released agent this close to its line claims its connector
_EMERGENCY_RANGE_M: Final = 10.0  # m, anything this close ahead is an obstacle whatever its heading
_COS_SAME_DIRECTION: Final = float(np.cos(np.radians(45.0)))
_PAIR_REFRESH_S: Final = 0.6  # s, period of the distance prefilter of perception pairs
_PAIR_MARGIN_M: Final = 25.0  # m, prefilter radius beyond the perception range (relative motion in 0.6 s)
_CELL_SLACK_M: Final = 1.0  # m, perception cells are this much wider than the candidate radius
_CELL_OFFSET: Final = 1 << 19  # keeps cell indices positive (maps span far less than 2^19 cells)
_CELL_KEY: Final = 1 << 20  # separates cell rows and scenarios in the flat cell key
_NEIGHBOUR_KEYS: Final = np.array(
    [dx * _CELL_KEY + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64
)
_MAX_ADVANCE: Final = 16  # route points an agent can pass in one step
_X, _Y, _S, _SEG, _H = range(5)  # columns of the packed route point table
_LC_MIN_SPEED: Final = 3.0  # m/s, no lane change below this speed
_LC_LATERAL_RATIO: Final = 0.3  # peak lateral speed of a lane change, as a fraction of the forward speed
_LC_MAX_DURATION_S: Final = 8.0
_LC_ROOM_M: Final = 15.0  # m, road left after a lane change completes
_CURB_CHECK_M: Final = 1.5  # m, a pedestrian this close to the curb looks for traffic
_PED_CLEAR_M: Final = 6.0  # m, a vehicle this close always keeps a pedestrian waiting
_PED_GAP_S: Final = 4.0  # s, time gap a pedestrian needs to cross in front of a vehicle
_VRU_LOOKAHEAD_S: Final = 2.0  # s, how far ahead drivers anticipate pedestrians and cyclists


@dataclass
class SimResult:
    """Recorded states of one scenario's simulated agents over the recorded window.

    Attributes:
        xy: (A, T, 2) positions, local frame, m.
        heading: (A, T) headings, rad.
        s: (A, T) arc length along the agent's route, m (0 for scripted agents).
        lc_step: (A,) simulated step at which a lane change started (-1 none).
        lc_duration: (A,) duration of that lane change, s.
        cross_step: (A, K) simulated step at which the front crossed each junction entry (-1).
        cross_code: (A, K) light code at that moment (0 none, 1 red, 2 yellow, 3 green).
        stopped_before: (A, K) whether the agent had stopped at that stop sign.
        off_lane: (A, T) whether the agent is on a route part outside the lane graph.
        alert_step: (A,) simulated step at which a late driver noticed what it must stop for (-1).
    """

    xy: Float64Array
    heading: Float64Array
    s: Float64Array
    lc_step: np.ndarray
    lc_duration: Float64Array
    cross_step: np.ndarray
    cross_code: np.ndarray
    stopped_before: np.ndarray
    off_lane: np.ndarray
    alert_step: np.ndarray


@dataclass
class _Routes:
    """The routes, signals and connector tables of a block, with global offsets applied."""

    pts: Float64Array  # (P, 5) x, y, s, segment length, heading
    lane: np.ndarray  # (P,) global lane id, -1 off the lane graph
    lanepos: np.ndarray  # (P,) position in the route's lane sequence
    vlim: Float64Array
    vallow: Float64Array
    key: Float64Array  # (P,) route * ROUTE_KEY_M + s, sorted
    start: np.ndarray  # (R,) first point
    end: np.ndarray  # (R,) one past the last point
    lane_off: np.ndarray  # (R,) first lane-sequence entry
    nseq: np.ndarray  # (R,) lane-sequence length
    route_end: Float64Array  # (R,) last s
    seq_lane: np.ndarray  # (M + 1,) global lane id (sentinel -1 last)
    seq_s0: Float64Array
    seq_s1: Float64Array
    c_s: Float64Array  # (R, K)
    c_end: Float64Array
    c_kind: np.ndarray
    c_conn: np.ndarray
    c_sig: np.ndarray
    sig_code: np.ndarray  # (G + 1, S) int8; the last row is "always green"
    sig_perm: np.ndarray  # (G + 1, S) bool
    conflicts: np.ndarray  # (B, C, C)
    conn_left: np.ndarray  # (B, C)
    conn_major: np.ndarray  # (B, C)
    num_lanes: int
    point_offset: np.ndarray  # (B,) first point of each scenario
    route_offset: np.ndarray  # (B,)

    @property
    def no_signal(self) -> int:
        return self.sig_code.shape[0] - 1


def _block_routes(pops: list[Population], total_steps: int) -> _Routes:
    pt_off = np.cumsum([0] + [p.routes.xy.shape[0] for p in pops])
    rt_off = np.cumsum([0] + [p.routes.num_routes for p in pops])
    seq_off = np.cumsum([0] + [p.routes.lane_seq.shape[0] for p in pops])
    sig_off = np.cumsum([0] + [p.signal_code.shape[0] for p in pops])
    lane_off = np.cumsum([0] + [int(p.routes.lane.max(initial=-1)) + 1 for p in pops])
    r = [p.routes for p in pops]
    owner = np.concatenate(
        [np.repeat(np.arange(t.num_routes) + rt_off[b], np.diff(t.offsets)) for b, t in enumerate(r)]
    )
    s = np.concatenate([t.s for t in r])
    nb = len(pops)
    cmax = max(max(p.conflicts.shape[0] for p in pops), 1)
    conflicts = np.zeros((nb, cmax, cmax), dtype=bool)
    conn_left = np.zeros((nb, cmax), dtype=bool)
    conn_major = np.zeros((nb, cmax), dtype=bool)
    for b, p in enumerate(pops):
        n = p.conflicts.shape[0]
        conflicts[b, :n, :n] = p.conflicts
        conn_left[b, :n] = p.conn_movement == LEFT
        conn_major[b, :n] = p.conn_major
    return _Routes(
        pts=np.column_stack(
            [
                np.concatenate([t.xy for t in r]),
                s,
                np.concatenate([t.seg_len for t in r]),
                np.concatenate([t.heading for t in r]),
            ]
        ),
        lane=np.concatenate([np.where(t.lane >= 0, t.lane + lane_off[b], -1) for b, t in enumerate(r)]),
        lanepos=np.concatenate([t.lanepos for t in r]),
        vlim=np.concatenate([t.vlim for t in r]),
        vallow=np.concatenate([t.vallow for t in r]),
        key=owner * ROUTE_KEY_M + s,
        start=np.concatenate([t.offsets[:-1] + pt_off[b] for b, t in enumerate(r)]),
        end=np.concatenate([t.offsets[1:] + pt_off[b] for b, t in enumerate(r)]),
        lane_off=np.concatenate([t.lane_off[:-1] + seq_off[b] for b, t in enumerate(r)]),
        nseq=np.concatenate([np.diff(t.lane_off) for t in r]),
        route_end=np.concatenate([t.s[t.offsets[1:] - 1] for t in r]),
        seq_lane=np.concatenate([t.lane_seq + lane_off[b] for b, t in enumerate(r)] + [[-1]]),
        seq_s0=np.concatenate([t.lane_s0 for t in r] + [[0.0]]),
        seq_s1=np.concatenate([t.lane_s1 for t in r] + [[0.0]]),
        c_s=np.concatenate([t.ctrl_s for t in r]),
        c_end=np.concatenate([t.ctrl_end for t in r]),
        c_kind=np.concatenate([t.ctrl_kind for t in r]),
        c_conn=np.concatenate([t.ctrl_conn for t in r]),
        c_sig=np.concatenate(
            [np.where(t.ctrl_signal >= 0, t.ctrl_signal + sig_off[b], -1) for b, t in enumerate(r)]
        ),
        sig_code=np.concatenate(
            [p.signal_code for p in pops] + [np.full((1, total_steps), 3, dtype=np.int8)]
        ),
        sig_perm=np.concatenate(
            [p.signal_permissive for p in pops] + [np.zeros((1, total_steps), dtype=bool)]
        ),
        conflicts=conflicts,
        conn_left=conn_left,
        conn_major=conn_major,
        num_lanes=int(lane_off[-1]) + 1,
        point_offset=pt_off[:-1],
        route_offset=rt_off[:-1],
    )


def simulate_block(pops: list[Population], config: SynthConfig) -> list[SimResult]:
    """Simulate several scenarios together.

    Args:
        pops: populated scenarios (their agents, routes, signal and connector tables).
        config: generator configuration (steps, warm-up, behaviour).

    Returns:
        One ``SimResult`` per scenario, covering the ``config.num_steps`` recorded steps, with
        agents in the scenario's own order.
    """
    bcfg = config.behavior
    warm, rec_steps = bcfg.warmup_steps, config.num_steps
    total_steps = warm + rec_steps
    nb = len(pops)
    rt = _block_routes(pops, total_steps)
    ag = [p.agents for p in pops]
    counts = np.array([a.num_agents for a in ag], dtype=np.int64)

    # Flat agent order: the followers of every scenario, then the scripted agents.
    scn_nat = np.repeat(np.arange(nb), counts)
    fol_nat = np.concatenate([a.follower for a in ag]).astype(bool)
    order = np.argsort(~fol_nat, kind="stable")
    nf = int(fol_nat.sum())
    n_all = order.shape[0]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(a, name) for a in ag])[order]

    def cat_routes(name: str, offsets: np.ndarray) -> np.ndarray:
        vals = [getattr(a, name) for a in ag]
        return np.concatenate([np.where(x >= 0, x + offsets[b], -1) for b, x in enumerate(vals)])[
            order
        ].astype(np.int64)

    scn = scn_nat[order]
    local = (np.arange(n_all) - np.concatenate([[0], counts.cumsum()])[scn_nat])[order]
    obj = cat("obj_type")
    length, width = cat("length"), cat("width")
    parked = cat("parked").astype(bool)
    vru = obj != VEHICLE
    # Follower state, (F,)
    F = slice(0, nf)
    route = cat_routes("route", rt.route_offset)[F]
    s, v = cat("s")[F], cat("v")[F]
    a_max, b_comf = cat("a_max")[F], cat("b_comf")[F]
    headway, min_gap = cat("headway")[F], cat("min_gap")[F]
    lat_scale, v_factor, v_abs, bias = (
        cat("lat_scale")[F],
        cat("v_factor")[F],
        cat("v_abs")[F],
        cat("bias_d")[F],
    )
    lc_route = cat_routes("lc_route", rt.route_offset)[F]
    lc_step, lc_deadline = cat("lc_step")[F], cat("lc_deadline")[F]
    lc_dur, lc_cut = cat("lc_duration")[F].copy(), cat("lc_cutin")[F].astype(bool)
    lc_ba = cat_routes("lc_block_a", rt.point_offset)[F]
    lc_bb = cat_routes("lc_block_b", rt.point_offset)[F]
    lc_bl = cat("lc_block_len")[F]
    hb_start, hb_end, hb_decel = cat("hb_start")[F], cat("hb_end")[F], cat("hb_decel")[F]
    late_s = cat("late_reaction")[F]
    late_rows = np.flatnonzero(late_s > 0.0)
    alert_step = np.full(nf, -1, dtype=np.int64)
    ign_sig, ign_stop = cat("ignore_signal")[F].astype(bool), cat("ignore_stop")[F].astype(bool)
    gap_acc, stop_wait = cat("gap_accept")[F], cat("stop_wait")[F]
    f_len, f_wid, f_scn, f_local = length[F], width[F], scn[F], local[F]
    is_ped = obj[F] == PEDESTRIAN
    drives = ~is_ped
    sqrt_ab = np.sqrt(a_max * b_comf)
    p_rows = np.flatnonzero(is_ped)
    d_rows = np.flatnonzero(drives)
    # Scripted agents, (A - F, S)
    scripted_nat = np.flatnonzero(~fol_nat)
    scr_xy = (
        np.concatenate([a.scripted_xy[~a.follower] for a in ag])
        if scripted_nat.size
        else np.zeros((0, total_steps, 2))
    )
    scr_h = (
        np.concatenate([a.scripted_heading[~a.follower] for a in ag])
        if scripted_nat.size
        else np.zeros((0, total_steps))
    )
    scr_v = np.zeros(scr_xy.shape[:2])
    if scripted_nat.size and total_steps > 1:
        step = np.diff(scr_xy, axis=1)
        scr_v[:, 1:] = np.sqrt((step * step).sum(axis=-1)) / DT
        scr_v[:, 0] = scr_v[:, 1]

    # Perception candidates: (driver, other agent) of the same scenario; parked cars sit outside
    # every driving corridor, so they are never obstacles.
    obstacles = np.flatnonzero(~parked)

    idx, idx_hi = _seat(rt, route, s)
    route_end = rt.route_end[route] - 0.01
    cur = _Controls(rt, route, np.zeros(nf, dtype=np.int64))
    ctrl_k = np.zeros(nf, dtype=np.int64)
    lc_state = np.zeros(nf, dtype=np.int8)  # 0 none or pending, 1 changing, 2 done or cancelled
    lc_t0 = np.zeros(nf, dtype=np.int64)
    lc_d0 = np.zeros(nf)
    lc_done_step = np.full(nf, -1, dtype=np.int64)
    cleared = np.zeros(nf, dtype=bool)
    committed = np.zeros(nf, dtype=bool)
    stop_timer = np.zeros(nf)
    ready_since = np.full(nf, -1, dtype=np.int64)
    must_prev = np.zeros(nf, dtype=bool)
    was_stopped = np.zeros(nf, dtype=bool)
    before_prev = np.zeros(nf, dtype=bool)
    cone_j = np.full(nf, -1, dtype=np.int64)
    cross_step = np.full((nf, MAX_CONTROLS), -1, dtype=np.int64)
    cross_code = np.zeros((nf, MAX_CONTROLS), dtype=np.int8)
    stopped_before = np.zeros((nf, MAX_CONTROLS), dtype=bool)
    rec_xy = np.zeros((n_all, rec_steps, 2))
    rec_h = np.zeros((n_all, rec_steps))
    rec_s = np.zeros((n_all, rec_steps))
    rec_off = np.zeros((n_all, rec_steps), dtype=bool)
    pos = np.zeros((n_all, 2))
    head = np.zeros(n_all)
    speed = np.zeros(n_all)
    period = bcfg.perception_period_steps
    refresh = period * max(1, int(round(_PAIR_REFRESH_S / (period * DT))))
    cone_range = bcfg.cone_range_m
    max_decel = bcfg.max_decel
    spacing = config.map.point_spacing_m
    pts = rt.pts
    cand_i = cand_j = np.zeros(0, dtype=np.int64)

    for t in range(total_steps):
        # ----- where is everyone --------------------------------------------------------------
        # The route point index only moves forward: advance it while the next point is passed.
        moving = np.flatnonzero((s >= pts[idx + 1, _S]) & (idx < idx_hi))
        for _ in range(_MAX_ADVANCE):
            if moving.size == 0:
                break
            idx[moving] += 1
            moving = moving[(s[moving] >= pts[idx[moving] + 1, _S]) & (idx[moving] < idx_hi[moving])]
        here, ahead = pts[idx], pts[idx + 1]
        w = np.minimum(np.maximum((s - here[:, _S]) / here[:, _SEG], 0.0), 1.0)
        theta = here[:, _H] + w * wrap_angle(ahead[:, _H] - here[:, _H])
        changing = lc_state == 1
        tau = np.minimum(np.maximum((t - lc_t0) * DT / lc_dur, 0.0), 1.0)
        d_now = np.where(changing, lc_d0 * (1.0 - tau * tau * (3.0 - 2.0 * tau)), 0.0) + bias
        base_x = here[:, _X] + w * (ahead[:, _X] - here[:, _X])
        base_y = here[:, _Y] + w * (ahead[:, _Y] - here[:, _Y])
        pos[F, 0] = base_x - d_now * np.sin(theta)
        pos[F, 1] = base_y + d_now * np.cos(theta)
        head[F] = theta
        lc_rows = np.flatnonzero(changing & (tau < 1.0))
        if lc_rows.size:
            d_rate = -lc_d0[lc_rows] * 6.0 * tau[lc_rows] * (1.0 - tau[lc_rows]) / lc_dur[lc_rows]
            head[lc_rows] += np.arctan2(d_rate, np.maximum(v[lc_rows], 1.0))
        speed[F] = v
        pos[nf:] = scr_xy[:, t]
        head[nf:] = scr_h[:, t]
        speed[nf:] = scr_v[:, t]
        lane_g = rt.lane[idx]
        lanepos = rt.lanepos[idx]
        seq_base = rt.lane_off[route] + np.maximum(lanepos, 0)
        s_in = s - rt.seq_s0[seq_base]
        if t >= warm:
            rec_xy[:, t - warm] = pos
            rec_h[:, t - warm] = head
            rec_s[F, t - warm] = s
            rec_off[F, t - warm] = lane_g < 0

        # ----- leaders along the lane graph (vehicles and cyclists) ---------------------------
        occ = np.flatnonzero(drives & (lane_g >= 0))
        occ_key = lane_g[occ] * _LANE_KEY + s_in[occ]
        srt = np.argsort(occ_key, kind="stable")
        srt_agent, srt_key = occ[srt], occ_key[srt]
        srt_lane = lane_g[srt_agent]
        same_next = srt_lane[1:] == srt_lane[:-1]
        leader = np.full(nf, -1, dtype=np.int64)
        leader[srt_agent[:-1][same_next]] = srt_agent[1:][same_next]
        first_on = np.full(rt.num_lanes, -1, dtype=np.int64)
        last_on = np.full(rt.num_lanes, -1, dtype=np.int64)
        if srt_agent.size:
            first = np.concatenate([[True], ~same_next])
            last = np.concatenate([~same_next, [True]])
            first_on[srt_lane[first]] = srt_agent[first]
            last_on[srt_lane[last]] = srt_agent[last]
        has_lead = leader >= 0
        ls = np.maximum(leader, 0)
        g_lead = np.where(has_lead, s_in[ls] - s_in - 0.5 * (f_len + f_len[ls]), np.inf)
        v_lead = np.where(has_lead, v[ls], 0.0)
        nseq = rt.nseq[route]
        for q in range(1, _LOOKAHEAD_LANES + 1):
            need = np.flatnonzero(drives & ~has_lead & (lanepos >= 0) & (lanepos + q < nseq))
            if need.size == 0:
                break
            pos_q = seq_base[need] + q
            nxt = rt.seq_lane[pos_q]
            f = np.where(nxt >= 0, first_on[np.maximum(nxt, 0)], -1)
            hit = (f >= 0) & (f != need)
            rows, fs = need[hit], f[hit]
            g_lead[rows] = rt.seq_s0[pos_q[hit]] - s[rows] + s_in[fs] - 0.5 * (f_len[rows] + f_len[fs])
            v_lead[rows] = v[fs]
            has_lead[rows] = True
        # Pedestrians on the same path keep their distance too.
        if p_rows.size:
            srt_p = p_rows[np.lexsort((s[p_rows], route[p_rows]))]
            same = route[srt_p[1:]] == route[srt_p[:-1]]
            back, front_p = srt_p[:-1][same], srt_p[1:][same]
            g_lead[back] = s[front_p] - s[back] - 0.5 * (f_len[back] + f_len[front_p])
            v_lead[back] = v[front_p]

        # ----- perception: any road user ahead in the driving corridor ------------------------
        cos_h, sin_h = np.cos(head), np.sin(head)
        if t % refresh == 0 and d_rows.size:
            pair_i, pair_j = _grid_pairs(d_rows, obstacles, scn, pos, cone_range + _PAIR_MARGIN_M)
            gx = pos[pair_j, 0] - pos[pair_i, 0]
            gy = pos[pair_j, 1] - pos[pair_i, 1]
            near = (gx * gx + gy * gy < (cone_range + _PAIR_MARGIN_M) ** 2) & (
                gx * cos_h[pair_i] + gy * sin_h[pair_i] > -_PAIR_MARGIN_M
            )
            cand_i, cand_j = pair_i[near], pair_j[near]
        if t % period == 0:
            cone_j = _perceive(cand_i, cand_j, pos, cos_h, sin_h, speed, length, width, vru, cone_range, nf)
        g_cone = np.full(nf, np.inf)
        v_cone = np.zeros(nf)
        seen = np.flatnonzero(cone_j >= 0)
        if seen.size:
            jj = cone_j[seen]
            ci, si = cos_h[seen], sin_h[seen]
            dx, dy = pos[jj, 0] - pos[seen, 0], pos[jj, 1] - pos[seen, 1]
            lon, lat = dx * ci + dy * si, -dx * si + dy * ci
            crel = ci * cos_h[jj] + si * sin_h[jj]
            srel = np.abs(sin_h[jj] * ci - cos_h[jj] * si)
            gap = lon - 0.5 * (length[jj] * np.abs(crel) + width[jj] * srel) - 0.5 * f_len[seen]
            corridor = 0.5 * f_wid[seen] + 0.5 * (length[jj] * srel + width[jj] * np.abs(crel)) + 0.5
            lat_pred = _predicted_lateral(
                lat, lon, sin_h[jj] * ci - cos_h[jj] * si, speed[jj], v[seen], vru[jj]
            )
            still = (gap > -0.5) & ((np.abs(lat) < corridor) | (np.abs(lat_pred) < corridor))
            cone_j[seen[~still]] = -1
            g_cone[seen[still]] = gap[still]
            v_cone[seen[still]] = np.maximum(speed[jj[still]] * crel[still], 0.0)

        # ----- junction controls --------------------------------------------------------------
        for _ in range(MAX_CONTROLS):
            passed = np.flatnonzero((ctrl_k < MAX_CONTROLS) & (s - 0.5 * f_len > cur.end))
            if passed.size == 0:
                break
            ctrl_k[passed] += 1
            cleared[passed] = False
            committed[passed] = False
            stop_timer[passed] = 0.0
            ready_since[passed] = -1
            was_stopped[passed] = False
            cur.update(passed, route, ctrl_k)
        kind, conn = cur.kind, cur.conn
        front = s + 0.5 * f_len
        dist = np.where(cur.valid, cur.start - front, np.inf)
        code = rt.sig_code[cur.sig, t]
        perm = rt.sig_perm[cur.sig, t]
        before = cur.valid & (dist > 0.0)
        approaching = before & (conn >= 0)
        inside = cur.valid & (conn >= 0) & ~before & (s - 0.5 * f_len < cur.end)
        crossed = np.flatnonzero(before_prev & ~before & cur.valid)
        if crossed.size:
            kk = np.minimum(ctrl_k[crossed], MAX_CONTROLS - 1)
            cross_step[crossed, kk] = t
            cross_code[crossed, kk] = np.where(kind[crossed] == CTRL_SIGNAL, code[crossed], 0)
            stopped_before[crossed, kk] = was_stopped[crossed]
        before_prev = before

        can_stop = dist > v * v / (2.0 * b_comf) + 0.5
        can_stop_hard = dist > v * v / (2.0 * 0.8 * max_decel)
        is_sig = before & (kind == CTRL_SIGNAL)
        committed |= is_sig & (code == 2) & ~can_stop
        stop_sig = is_sig & ~committed & ~ign_sig & (code <= 2)
        at_curb = before & ((kind == CTRL_PED_SIGNAL) | (kind == CTRL_PED_GAP))
        stop_ped = at_curb & (kind == CTRL_PED_SIGNAL) & (code != 3)
        waiting = np.flatnonzero(at_curb & ~stop_ped & (dist < _CURB_CHECK_M))
        if waiting.size and d_rows.size:
            stop_ped[waiting] = _traffic_near(waiting, d_rows, f_scn, pos, cos_h, sin_h, v)
        yielding = (
            before
            & ~committed
            & ((is_sig & perm & (code == 3)) | (kind == CTRL_YIELD))
            & (dist < _YIELD_RANGE_M)
        )
        sign = before & ((kind == CTRL_STOP) | (kind == CTRL_STOP_MINOR)) & ~ign_stop
        at_line = sign & (dist < _AT_LINE_M) & (v < _STOPPED_MPS)
        was_stopped |= at_line
        stop_timer[at_line] += DT
        ready = sign & ~cleared & (stop_timer >= stop_wait)
        ready_since[ready & (ready_since < 0)] = t
        check = yielding | ready
        blocked = np.zeros(nf, dtype=bool)
        if check.any():
            # Released at a stop sign or committed past a yield but not yet over the line: these
            # already claim their connector.
            claiming = inside | (approaching & (cleared | committed) & (dist < _CLAIM_RANGE_M))
            blocked = _blocked(
                rt,
                check,
                ready,
                kind,
                conn,
                claiming,
                approaching,
                dist,
                v,
                must_prev,
                ready_since,
                f_local,
                f_scn,
                gap_acc,
                nb,
            )
        cleared |= ready & ~blocked
        committed |= yielding & (~blocked & (dist < 2.0) | ~can_stop_hard)
        stop_yield = yielding & blocked & ~committed
        must_stop = stop_sig | stop_ped | (sign & ~cleared) | stop_yield
        must_prev = must_stop
        g_ctrl = np.where(must_stop, dist - _STOP_MARGIN_M, np.inf)
        if late_rows.size:
            # Late drivers ignore what is ahead until its gap falls below their reaction headway;
            # from then on (latched) they see it like everyone else.
            lr = late_rows
            nearest = np.minimum(np.minimum(g_lead[lr], g_cone[lr]), g_ctrl[lr])
            alert_step[lr[(alert_step[lr] < 0) & (nearest < late_s[lr] * v[lr] + min_gap[lr])]] = t
            blind = lr[alert_step[lr] < 0]
            g_lead[blind] = np.inf
            g_cone[blind] = np.inf
            g_ctrl[blind] = np.inf

        # ----- IDM ------------------------------------------------------------------------------
        v_des = np.where(np.isnan(v_abs), rt.vlim[idx] * v_factor, v_abs)
        v0 = np.maximum(np.minimum(v_des, rt.vallow[idx] * lat_scale), 0.1)
        inter = np.zeros(nf)
        dyn = v * headway
        for gap, v_obs in ((g_lead, v_lead), (g_cone, v_cone), (g_ctrl, 0.0)):
            s_star = min_gap + np.maximum(0.0, dyn + v * (v - v_obs) / (2.0 * sqrt_ab))
            ratio = np.where(np.isfinite(gap), s_star / np.maximum(gap, 0.1), 0.0)
            inter = np.maximum(inter, ratio * ratio)
        acc = np.minimum(np.maximum(a_max * (1.0 - (v / v0) ** bcfg.idm_delta - inter), -max_decel), a_max)
        braking = (t >= hb_start) & (t < hb_end) & (hb_start >= 0)
        acc = np.where(braking, -hb_decel, acc)

        # ----- lane changes (decided on the current position, applied from the next step) -----
        pending = np.flatnonzero((lc_route >= 0) & (lc_state == 0) & (t >= lc_step))
        if pending.size:
            q = idx[pending] - lc_ba[pending]
            in_block = (q >= 0) & (q < lc_bl[pending] - 2) & (lc_ba[pending] >= 0)
            room = (lc_bl[pending] - 2 - q) * spacing > v[pending] * lc_dur[pending] + _LC_ROOM_M
            late = (t > lc_deadline[pending]) | ~in_block | ~room
            lc_state[pending[late]] = 2
            cand, q = pending[~late], q[~late]
            if cand.size:
                go, s_b, idx_b, d0 = _try_lane_change(
                    rt,
                    cand,
                    q,
                    w[cand],
                    base_x[cand],
                    base_y[cand],
                    v,
                    lc_route,
                    lc_bb,
                    lc_cut,
                    f_len,
                    s_in,
                    srt_key,
                    srt_lane,
                    srt_agent,
                    first_on,
                    last_on,
                )
                if go.size:
                    route[go] = lc_route[go]
                    s[go] = s_b
                    idx[go] = idx_b
                    idx_hi[go] = rt.end[route[go]] - 2
                    route_end[go] = rt.route_end[route[go]] - 0.01
                    lc_d0[go] = d0
                    lc_t0[go] = t
                    # Slow vehicles take longer, keeping the lateral speed a fraction of the forward speed.
                    lc_dur[go] = np.maximum(
                        lc_dur[go],
                        np.minimum(
                            1.5 * np.abs(d0) / (_LC_LATERAL_RATIO * np.maximum(v[go], 1.0)),
                            _LC_MAX_DURATION_S,
                        ),
                    )
                    lc_state[go] = 1
                    lc_done_step[go] = t
                    ctrl_k[go] = 0
                    cur.update(go, route, ctrl_k)
                    cone_j[go] = -1
        lc_state[changing & (tau >= 1.0)] = 2

        # ----- integrate ----------------------------------------------------------------------
        v_new = np.maximum(v + acc * DT, 0.0)
        s = np.minimum(s + 0.5 * (v + v_new) * DT, route_end)
        v = v_new

    # Back to each scenario's own agent order.
    inverse = np.empty(n_all, dtype=np.int64)
    inverse[order] = np.arange(n_all)

    def per_agent(values: np.ndarray, fill: float) -> np.ndarray:
        full = np.full((n_all,) + values.shape[1:], fill, dtype=values.dtype)
        full[F] = values
        return full

    lc_all = per_agent(lc_done_step, -1)
    dur_all = per_agent(lc_dur, 0.0)
    cross_all = per_agent(cross_step, -1)
    code_all = per_agent(cross_code, 0)
    stopped_all = per_agent(stopped_before, False)
    alert_all = per_agent(alert_step, -1)
    out = []
    start = 0
    for b in range(nb):
        rows = inverse[start : start + counts[b]]
        start += counts[b]
        out.append(
            SimResult(
                xy=rec_xy[rows],
                heading=wrap_angle(rec_h[rows]),
                s=rec_s[rows],
                lc_step=lc_all[rows],
                lc_duration=dur_all[rows],
                cross_step=cross_all[rows],
                cross_code=code_all[rows],
                stopped_before=stopped_all[rows],
                off_lane=rec_off[rows],
                alert_step=alert_all[rows],
            )
        )
    return out


def _seat(rt: _Routes, route: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Route point index of every follower (``s[idx] <= s < s[idx + 1]``) and its upper bound.

    The flat search key only narrows the search; the two corrections make the result exact
    whatever the route's offset in the block.
    """
    lo, hi = rt.start[route], rt.end[route] - 2
    idx = np.clip(np.searchsorted(rt.key, route * ROUTE_KEY_M + s, side="right") - 1, lo, hi)
    idx = idx - ((s < rt.pts[idx, _S]) & (idx > lo))
    idx = idx + ((s >= rt.pts[idx + 1, _S]) & (idx < hi))
    return idx, hi


class _Controls:
    """Each follower's current junction control (stop line, exit, kind, connector, signal row).

    Refreshed only for followers whose control slot or route changed.
    """

    def __init__(self, rt: _Routes, route: np.ndarray, ctrl_k: np.ndarray) -> None:
        self.rt = rt
        n = route.shape[0]
        self.start = np.full(n, np.inf)
        self.end = np.full(n, np.inf)
        self.kind = np.zeros(n, dtype=np.int64)
        self.conn = np.full(n, -1, dtype=np.int64)
        self.sig = np.full(n, rt.no_signal, dtype=np.int64)
        self.valid = np.zeros(n, dtype=bool)
        self.update(np.arange(n), route, ctrl_k)

    def update(self, rows: np.ndarray, route: np.ndarray, ctrl_k: np.ndarray) -> None:
        if rows.size == 0:
            return
        rt = self.rt
        r, k = route[rows], ctrl_k[rows]
        kk = np.minimum(k, MAX_CONTROLS - 1)
        start = rt.c_s[r, kk]
        ok = (k < MAX_CONTROLS) & np.isfinite(start)
        self.valid[rows] = ok
        self.start[rows] = np.where(ok, start, np.inf)
        self.end[rows] = np.where(ok, rt.c_end[r, kk], np.inf)
        self.kind[rows] = np.where(ok, rt.c_kind[r, kk], 0)
        self.conn[rows] = np.where(ok, rt.c_conn[r, kk], -1)
        self.sig[rows] = np.where(ok & (rt.c_sig[r, kk] >= 0), rt.c_sig[r, kk], rt.no_signal)


def _grid_pairs(
    drivers: np.ndarray, members: np.ndarray, scn: np.ndarray, pos: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """(driver, member) pairs of the same scenario that may lie within ``radius`` of each other.

    Every such pair is returned (and some farther ones): agents are binned into square cells a
    little wider than ``radius`` and each driver is paired with the members of its own and the
    eight neighbouring cells of its scenario. A driver is never paired with itself. The caller
    applies the exact distance test, so the result does not depend on the binning.
    """
    if drivers.size == 0 or members.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    cell = np.floor(pos / (radius + _CELL_SLACK_M)).astype(np.int64) + _CELL_OFFSET
    key = (scn * _CELL_KEY + cell[:, 0]) * _CELL_KEY + cell[:, 1]
    order = np.argsort(key[members], kind="stable")
    m_sorted = members[order]
    k_sorted = key[members][order]
    query = (key[drivers][:, None] + _NEIGHBOUR_KEYS[None, :]).ravel()
    lo = np.searchsorted(k_sorted, query, side="left")
    reps = np.searchsorted(k_sorted, query, side="right") - lo
    pair_i = np.repeat(np.repeat(drivers, _NEIGHBOUR_KEYS.size), reps)
    within = np.arange(pair_i.shape[0]) - np.repeat(reps.cumsum() - reps, reps)
    pair_j = m_sorted[np.repeat(lo, reps) + within]
    keep = pair_j != pair_i
    return pair_i[keep], pair_j[keep]


def _predicted_lateral(
    lat: np.ndarray,
    lon: np.ndarray,
    sin_rel: np.ndarray,
    speed_j: np.ndarray,
    speed_i: np.ndarray,
    vru_j: np.ndarray,
) -> np.ndarray:
    """Lateral offset of a pedestrian or cyclist when the driver reaches it.

    At most ``_VRU_LOOKAHEAD_S`` ahead, so drivers slow for people about to step into their path; other road
    users keep their current offset.
    """
    reach = np.minimum(np.maximum(lon / np.maximum(speed_i, 1.0), 0.0), _VRU_LOOKAHEAD_S)
    return np.where(vru_j, lat + speed_j * sin_rel * reach, lat)


def _perceive(
    cand_i: np.ndarray,
    cand_j: np.ndarray,
    pos: np.ndarray,
    cos_h: np.ndarray,
    sin_h: np.ndarray,
    speed: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    vru: np.ndarray,
    cone_range: float,
    nf: int,
) -> np.ndarray:
    """(F,) nearest obstacle in each driver's corridor ahead (-1 none), over candidate pairs.

    An obstacle is a same-direction road user, a pedestrian or cyclist in any direction, or
    anything within the emergency range; the corridor is the driver's half width plus the
    obstacle's lateral half extent plus a margin.
    """
    out = np.full(nf, -1, dtype=np.int64)
    if cand_i.size == 0:
        return out
    px, py = pos[:, 0].copy(), pos[:, 1].copy()
    lon = (px[cand_j] - px[cand_i]) * cos_h[cand_i] + (py[cand_j] - py[cand_i]) * sin_h[cand_i]
    rough = np.flatnonzero((lon > 0.0) & (lon < cone_range + 10.0))
    if rough.size == 0:
        return out
    # Recomputing the few terms on the rough subset is cheaper than compressing them all.
    ii, jj, lon = cand_i[rough], cand_j[rough], lon[rough]
    ci, si = cos_h[ii], sin_h[ii]
    dx = px[jj] - px[ii]
    dy = py[jj] - py[ii]
    lat = -dx * si + dy * ci
    cj, sj = cos_h[jj], sin_h[jj]
    crel = ci * cj + si * sj
    srel = np.abs(sj * ci - cj * si)
    acrel = np.abs(crel)
    half_lon = 0.5 * (length[jj] * acrel + width[jj] * srel)
    half_lat = 0.5 * (length[jj] * srel + width[jj] * acrel)
    gap = lon - half_lon - 0.5 * length[ii]
    corridor = 0.5 * width[ii] + half_lat + 0.3
    lat_pred = _predicted_lateral(lat, lon, sj * ci - cj * si, speed[jj], speed[ii], vru[jj])
    inside = (np.abs(lat) < corridor) | (np.abs(lat_pred) < corridor)
    relevant = (
        (gap > -0.5)
        & (lon < cone_range)
        & inside
        & ((crel > _COS_SAME_DIRECTION) | vru[jj] | (lon < _EMERGENCY_RANGE_M))
    )
    ii, jj, gap = ii[relevant], jj[relevant], gap[relevant]
    if ii.size == 0:
        return out
    # Nearest per driver: sort by (driver, gap, obstacle) and keep each driver's first entry.
    pick = np.lexsort((jj, gap, ii))
    ii, jj = ii[pick], jj[pick]
    first = np.concatenate([[True], ii[1:] != ii[:-1]])
    out[ii[first]] = jj[first]
    return out


def _traffic_near(
    peds: np.ndarray,
    drivers: np.ndarray,
    scn: np.ndarray,
    pos: np.ndarray,
    cos_h: np.ndarray,
    sin_h: np.ndarray,
    v: np.ndarray,
) -> np.ndarray:
    """(k,) whether each waiting pedestrian sees a vehicle too close to start crossing.

    A vehicle of the same scenario blocks when it is within ``_PED_CLEAR_M`` or when it drives
    towards the pedestrian and would arrive within ``_PED_GAP_S``. ``drivers`` are sorted by
    scenario (followers are grouped by scenario), so each pedestrian meets its own scenario's
    drivers only.
    """
    d_scn = scn[drivers]
    lo = np.searchsorted(d_scn, scn[peds], side="left")
    reps = np.searchsorted(d_scn, scn[peds], side="right") - lo
    out = np.zeros(peds.shape[0], dtype=bool)
    if not reps.any():
        return out
    which = np.repeat(np.arange(peds.shape[0]), reps)
    within = np.arange(which.shape[0]) - np.repeat(reps.cumsum() - reps, reps)
    j = drivers[np.repeat(lo, reps) + within]
    p = peds[which]
    dx = pos[p, 0] - pos[j, 0]
    dy = pos[p, 1] - pos[j, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    toward = dx * cos_h[j] + dy * sin_h[j]
    speed = v[j]
    danger = (dist < _PED_CLEAR_M) | ((toward > 0.0) & (speed > 1.0) & (dist < speed * _PED_GAP_S))
    out[which[danger]] = True
    return out


def _blocked(
    rt: _Routes,
    check: np.ndarray,
    ready: np.ndarray,
    kind: np.ndarray,
    conn: np.ndarray,
    inside: np.ndarray,
    approaching: np.ndarray,
    dist: np.ndarray,
    v: np.ndarray,
    must_prev: np.ndarray,
    ready_since: np.ndarray,
    local: np.ndarray,
    scn: np.ndarray,
    gap_acc: np.ndarray,
    nb: int,
) -> np.ndarray:
    """Which yielding or stop-ready followers must keep waiting, judged per scenario connector.

    A waiting agent is blocked by a conflicting connector that is occupied, by a conflicting
    higher-priority connector whose next arrival is closer than its critical gap, and (all-way
    stops) by a conflicting connector holding an agent that became ready earlier.
    """
    cmax = rt.conflicts.shape[1]
    cell = scn * cmax + np.maximum(conn, 0)
    occupied = np.zeros(nb * cmax, dtype=bool)
    occupied[cell[inside]] = True
    tta = np.full(nb * cmax, np.inf)
    coming = approaching & ~must_prev & (dist < _TTA_RANGE_M)
    np.minimum.at(tta, cell[coming], (dist / np.maximum(v, 0.5))[coming])
    key = ready_since * (local.max(initial=0) + 1) + local
    first_key = np.full(nb * cmax, np.iinfo(np.int64).max)
    has_key = ready & (ready_since >= 0)
    np.minimum.at(first_key, cell[has_key], key[has_key])
    rows = np.flatnonzero(check & (conn >= 0))
    b = scn[rows]
    row = rt.conflicts[b, conn[rows]]  # (n, C)
    k_i = kind[rows]
    higher = np.where(
        (k_i == CTRL_STOP_MINOR)[:, None],
        rt.conn_major[b],
        np.where((k_i == CTRL_STOP)[:, None], False, ~rt.conn_left[b]),
    )
    close = tta.reshape(nb, cmax)[b] < gap_acc[rows][:, None]
    fcfs = (k_i == CTRL_STOP)[:, None] & (first_key.reshape(nb, cmax)[b] < key[rows][:, None])
    out = np.zeros(conn.shape[0], dtype=bool)
    out[rows] = (row & (occupied.reshape(nb, cmax)[b] | (higher & close) | fcfs)).any(axis=1)
    return out


def _try_lane_change(
    rt: _Routes,
    cand: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    base_x: np.ndarray,
    base_y: np.ndarray,
    v: np.ndarray,
    lc_route: np.ndarray,
    lc_bb: np.ndarray,
    lc_cut: np.ndarray,
    f_len: np.ndarray,
    s_in: np.ndarray,
    srt_key: np.ndarray,
    srt_lane: np.ndarray,
    srt_agent: np.ndarray,
    first_on: np.ndarray,
    last_on: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lane changes that find an acceptable gap now.

    The target route's road block matches the current one point by point, so the same point
    rank and fraction give the target position; the lateral offset to it decays over the
    lane change.

    Returns:
        ``(rows, s, idx, d0)``: followers that change, their arc length and point index on the
        target route, and their initial lateral offset from it (m, positive = left).
    """
    rb = lc_route[cand]
    idx_b = np.minimum(np.maximum(lc_bb[cand] + q, 0), rt.pts.shape[0] - 2)
    here, ahead = rt.pts[idx_b], rt.pts[idx_b + 1]
    s_b = here[:, _S] + w * (ahead[:, _S] - here[:, _S])
    bx = here[:, _X] + w * (ahead[:, _X] - here[:, _X])
    by = here[:, _Y] + w * (ahead[:, _Y] - here[:, _Y])
    th = here[:, _H] + w * wrap_angle(ahead[:, _H] - here[:, _H])
    lane_b = rt.lane[idx_b]
    lp_b = rt.lanepos[idx_b]
    sb_base = rt.lane_off[rb] + np.maximum(lp_b, 0)
    s_in_b = s_b - rt.seq_s0[sb_base]
    lead_gap, lag_gap, lag_v = _target_gaps(
        lane_b,
        s_in_b,
        f_len[cand],
        srt_key,
        srt_lane,
        srt_agent,
        s_in,
        f_len,
        v,
        first_on,
        last_on,
        lp_b,
        rt.nseq[rb],
        rt.seq_lane,
        rt.seq_s0,
        rt.seq_s1,
        sb_base,
    )
    need_lead = np.where(lc_cut[cand], 2.0, np.maximum(4.0, 0.6 * v[cand]))
    need_lag = np.where(lc_cut[cand], 1.5, np.maximum(4.0, 0.8 * lag_v))
    ok = (lane_b >= 0) & (lead_gap > need_lead) & (lag_gap > need_lag) & (v[cand] > _LC_MIN_SPEED)
    d0 = (base_x - bx) * -np.sin(th) + (base_y - by) * np.cos(th)
    return cand[ok], s_b[ok], idx_b[ok], d0[ok]


def _target_gaps(
    lane_b: np.ndarray,
    s_in_b: np.ndarray,
    own_length: np.ndarray,
    srt_key: np.ndarray,
    srt_lane: np.ndarray,
    srt_agent: np.ndarray,
    s_in: np.ndarray,
    length: np.ndarray,
    speed: np.ndarray,
    first_on: np.ndarray,
    last_on: np.ndarray,
    lanepos_b: np.ndarray,
    nseq_b: np.ndarray,
    seq_lane: np.ndarray,
    seq_s0: np.ndarray,
    seq_s1: np.ndarray,
    seq_base: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaps (m) to the leader and follower an agent would have on a target lane, and the follower's speed.

    Both are searched on the target lane piece first, then on the next piece (leader) and the
    previous piece (follower) of the target route.
    """
    n = srt_key.shape[0]
    if n == 0:
        inf = np.full(lane_b.shape, np.inf)
        return inf, inf.copy(), np.zeros(lane_b.shape)
    at = np.searchsorted(srt_key, lane_b * _LANE_KEY + s_in_b)
    lead = srt_agent[np.minimum(at, n - 1)]
    lead_ok = (at < n) & (lane_b >= 0) & (srt_lane[np.minimum(at, n - 1)] == lane_b)
    lag = srt_agent[np.maximum(at - 1, 0)]
    lag_ok = (at > 0) & (lane_b >= 0) & (srt_lane[np.maximum(at - 1, 0)] == lane_b)
    lead_gap = np.where(lead_ok, s_in[lead] - s_in_b - 0.5 * (own_length + length[lead]), np.inf)
    lag_gap = np.where(lag_ok, s_in_b - s_in[lag] - 0.5 * (own_length + length[lag]), np.inf)
    lag_v = np.where(lag_ok, speed[lag], 0.0)
    sentinel = seq_lane.shape[0] - 1
    here_len = seq_s1[seq_base] - seq_s0[seq_base]
    nxt_ok = ~lead_ok & (lane_b >= 0) & (lanepos_b + 1 < nseq_b)
    nxt_lane = seq_lane[np.where(nxt_ok, seq_base + 1, sentinel)]
    nxt = np.where(nxt_ok & (nxt_lane >= 0), first_on[np.maximum(nxt_lane, 0)], -1)
    ns = np.maximum(nxt, 0)
    lead_gap = np.where(nxt >= 0, (here_len - s_in_b) + s_in[ns] - 0.5 * (own_length + length[ns]), lead_gap)
    prev_ok = ~lag_ok & (lanepos_b >= 1) & (lane_b >= 0)
    prev_seq = np.where(prev_ok, seq_base - 1, sentinel)
    prev_lane = seq_lane[prev_seq]
    prev = np.where(prev_ok & (prev_lane >= 0), last_on[np.maximum(prev_lane, 0)], -1)
    ps = np.maximum(prev, 0)
    piece_len = seq_s1[prev_seq] - seq_s0[prev_seq]
    prev_gap = s_in_b + (piece_len - s_in[ps]) - 0.5 * (own_length + length[ps])
    lag_gap = np.where(prev >= 0, prev_gap, lag_gap)
    lag_v = np.where(prev >= 0, speed[ps], lag_v)
    return lead_gap, lag_gap, lag_v
