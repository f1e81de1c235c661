"""The traffic simulation: a block of scenarios stepped together, vectorised over all agents.

Every agent state is an array of shape ``(B, A)`` (scenarios x padded agents); the only Python
loop runs over time steps. Route followers (vehicles, cyclists, walking pedestrians) move
along their routes with the Intelligent Driver Model (IDM) against three kinds of obstacle:

* the leader on the same lane sequence (found by sorting agents by lane and position),
* any road user ahead within a corridor (a "perception" check redone every few steps),
* a virtual stop line when a signal, stop sign, yield or walk signal says so.

Scripted agents (parked cars, standing or erratic pedestrians) follow precomputed states and
act only as obstacles. Padding agents and a scenario's neighbours in the block never
influence it: all cross-agent operations are per-scenario (padded pairs, per-scenario
connector tables) or keyed by global lane ids, which differ between scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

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
from longcomp_bench.synth.routes import MAX_CONTROLS
from longcomp_bench.typing import Float64Array

DT: Final = 0.1  # s, simulation step (WOMD rate)
_ROUTE_KEY: Final = 1.0e5  # m, separates routes in the flat search key (routes are < 1e5 m)
_LANE_KEY: Final = 1.0e4  # m, separates lanes in the sorted occupancy key (lanes are < 1e4 m)
_LOOKAHEAD_LANES: Final = 3
_STOP_MARGIN_M: Final = 0.3  # front bumper stops this far before a stop line
_STOPPED_MPS: Final = 0.3
_AT_LINE_M: Final = 3.0
_YIELD_RANGE_M: Final = 40.0
_TTA_RANGE_M: Final = 80.0
_EMERGENCY_RANGE_M: Final = 10.0
_COS_SAME_DIRECTION: Final = float(np.cos(np.radians(45.0)))
_PAIR_REFRESH_S: Final = 0.6  # s, period of the distance prefilter of perception pairs
_PAIR_MARGIN_M: Final = 25.0  # m, prefilter radius beyond the perception range (relative motion in 0.6 s)
_MAX_ADVANCE: Final = 12  # route points an agent can pass in one step (m/s * 0.1 s / spacing)
_X, _Y, _S, _SEG, _H = range(5)
_LC_MIN_SPEED: Final = 3.0  # m/s, no lane change below this speed
_LC_LATERAL_RATIO: Final = 0.3  # peak lateral speed of a lane change, as a fraction of the forward speed
_LC_MAX_DURATION_S: Final = 8.0
_CURB_CHECK_M: Final = 1.5  # m, a pedestrian this close to the curb looks for traffic
_PED_CLEAR_M: Final = 6.0  # m, a vehicle this close always keeps a pedestrian waiting
_PED_GAP_S: Final = 4.0  # s, time gap a pedestrian needs to cross in front of a vehicle


@dataclass
class SimResult:
    """Recorded states of one scenario's simulated agents over the recorded window.

    Attributes:
        xy: (A, T, 2) positions, local frame, m.
        heading: (A, T) headings, rad.
        lc_step: (A,) simulated step at which a lane change started (-1 none).
        cross_step: (A, K) simulated step at which the front crossed each junction entry (-1).
        cross_code: (A, K) light code at that moment (0 none, 1 red, 2 yellow, 3 green).
        stopped_before: (A, K) whether the agent had stopped at that stop sign.
        s: (A, T) arc length along the agent's route, m.
        off_lane: (A, T) whether the agent is on a route part outside the lane graph.
    """

    xy: Float64Array
    heading: Float64Array
    s: Float64Array
    lc_step: np.ndarray
    cross_step: np.ndarray
    cross_code: np.ndarray
    stopped_before: np.ndarray
    off_lane: np.ndarray


def _cat(rows: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(rows) if rows else np.zeros(0)


def simulate_block(pops: list[Population], config: SynthConfig) -> list[SimResult]:
    """Simulate several scenarios together.

    Agents of all scenarios live in flat arrays of shape ``(N,)`` (``N`` = all agents of the
    block); ``scn`` says which scenario each belongs to. Interactions never cross scenarios:
    perception works on per-scenario agent pairs, junction logic on per-scenario connector
    cells and car following on lane ids, which are distinct between scenarios.

    Args:
        pops: populated scenarios (their agents, routes, signal and connector tables).
        config: generator configuration (steps, warm-up, behaviour).

    Returns:
        One ``SimResult`` per scenario, covering the ``config.num_steps`` recorded steps.
    """
    bcfg = config.behavior
    warm, rec_steps = bcfg.warmup_steps, config.num_steps
    total_steps = warm + rec_steps
    nb = len(pops)
    counts = np.array([p.agents.num_agents for p in pops], dtype=np.int64)
    ag_off = np.concatenate([[0], np.cumsum(counts)])
    n_all = int(ag_off[-1])

    # ----- flat route tables with global offsets ----------------------------------------------
    pt_off = np.cumsum([0] + [p.routes.xy.shape[0] for p in pops])
    rt_off = np.cumsum([0] + [p.routes.num_routes for p in pops])
    seq_off = np.cumsum([0] + [p.routes.lane_seq.shape[0] for p in pops])
    sig_off = np.cumsum([0] + [p.signal_code.shape[0] for p in pops])
    lane_off_map = np.cumsum([0] + [int(p.routes.lane.max(initial=-1)) + 1 for p in pops])
    r_xy = np.concatenate([p.routes.xy for p in pops])
    r_s = np.concatenate([p.routes.s for p in pops])
    r_h = np.concatenate([p.routes.heading for p in pops])
    r_seg = np.concatenate([p.routes.seg_len for p in pops])
    r_lane = np.concatenate([np.where(p.routes.lane >= 0, p.routes.lane + lane_off_map[b], -1) for b, p in enumerate(pops)])
    r_lanepos = np.concatenate([p.routes.lanepos for p in pops])
    r_vlim = np.concatenate([p.routes.vlim for p in pops])
    r_vallow = np.concatenate([p.routes.vallow for p in pops])
    r_owner = np.concatenate([np.repeat(np.arange(p.routes.num_routes) + rt_off[b], np.diff(p.routes.offsets))
                              for b, p in enumerate(pops)])
    r_key = r_owner * _ROUTE_KEY + r_s
    r_start = np.concatenate([p.routes.offsets[:-1] + pt_off[b] for b, p in enumerate(pops)])
    r_end = np.concatenate([p.routes.offsets[1:] + pt_off[b] for b, p in enumerate(pops)])
    r_lane_off = np.concatenate([p.routes.lane_off[:-1] + seq_off[b] for b, p in enumerate(pops)])
    r_nseq = np.concatenate([np.diff(p.routes.lane_off) for p in pops])
    seq_lane = np.concatenate([p.routes.lane_seq + lane_off_map[b] for b, p in enumerate(pops)] + [[-1]])
    seq_s0 = np.concatenate([p.routes.lane_s0 for p in pops] + [[0.0]])
    seq_s1 = np.concatenate([p.routes.lane_s1 for p in pops] + [[0.0]])
    r_route_end = np.concatenate([p.routes.s[p.routes.offsets[1:] - 1] for p in pops])
    c_s = np.concatenate([p.routes.ctrl_s for p in pops])
    c_end = np.concatenate([p.routes.ctrl_end for p in pops])
    c_kind = np.concatenate([p.routes.ctrl_kind for p in pops])
    c_sig = np.concatenate([np.where(p.routes.ctrl_signal >= 0, p.routes.ctrl_signal + sig_off[b], -1)
                            for b, p in enumerate(pops)])
    c_conn = np.concatenate([p.routes.ctrl_conn for p in pops])
    sig_code = np.concatenate([p.signal_code for p in pops] + [np.full((1, total_steps), 3, dtype=np.int8)])
    sig_perm = np.concatenate([p.signal_permissive for p in pops] + [np.zeros((1, total_steps), dtype=bool)])
    no_signal = sig_code.shape[0] - 1
    cmax = max(max(p.conflicts.shape[0] for p in pops), 1)
    conflicts = np.zeros((nb, cmax, cmax), dtype=bool)
    conn_left = np.zeros((nb, cmax), dtype=bool)
    conn_major = np.zeros((nb, cmax), dtype=bool)
    for b, p in enumerate(pops):
        n = p.conflicts.shape[0]
        conflicts[b, :n, :n] = p.conflicts
        conn_left[b, :n] = p.conn_movement == LEFT
        conn_major[b, :n] = p.conn_major
    num_lanes = int(lane_off_map[-1]) + 1

    # ----- agent arrays (N,) --------------------------------------------------------------------
    ag = [p.agents for p in pops]
    scn = np.repeat(np.arange(nb), counts)
    local = np.arange(n_all) - ag_off[scn]
    obj = _cat([a.obj_type for a in ag])
    fol = _cat([a.follower for a in ag]).astype(bool)
    route = _cat([np.where(a.route >= 0, a.route + rt_off[b], -1) for b, a in enumerate(ag)]).astype(np.int64)
    s = _cat([a.s for a in ag])
    v = _cat([a.v for a in ag])
    length = _cat([a.length for a in ag])
    width = _cat([a.width for a in ag])
    a_max = _cat([a.a_max for a in ag])
    b_comf = _cat([a.b_comf for a in ag])
    headway = _cat([a.headway for a in ag])
    min_gap = _cat([a.min_gap for a in ag])
    lat_scale = _cat([a.lat_scale for a in ag])
    v_factor = _cat([a.v_factor for a in ag])
    v_abs = _cat([a.v_abs for a in ag])
    bias = _cat([a.bias_d for a in ag])
    lc_route = _cat([np.where(a.lc_route >= 0, a.lc_route + rt_off[b], -1) for b, a in enumerate(ag)]).astype(np.int64)
    lc_step = _cat([a.lc_step for a in ag]).astype(np.int64)
    lc_deadline = _cat([a.lc_deadline for a in ag]).astype(np.int64)
    lc_dur = _cat([a.lc_duration for a in ag])
    lc_cut = _cat([a.lc_cutin for a in ag]).astype(bool)
    lc_ba = _cat([np.where(a.lc_block_a >= 0, a.lc_block_a + pt_off[b], -1) for b, a in enumerate(ag)]).astype(np.int64)
    lc_bb = _cat([np.where(a.lc_block_b >= 0, a.lc_block_b + pt_off[b], -1) for b, a in enumerate(ag)]).astype(np.int64)
    lc_bl = _cat([a.lc_block_len for a in ag]).astype(np.int64)
    hb_start = _cat([a.hb_start for a in ag]).astype(np.int64)
    hb_end = _cat([a.hb_end for a in ag]).astype(np.int64)
    hb_decel = _cat([a.hb_decel for a in ag])
    ign_sig = _cat([a.ignore_signal for a in ag]).astype(bool)
    ign_stop = _cat([a.ignore_stop for a in ag]).astype(bool)
    gap_acc = _cat([a.gap_accept for a in ag])
    stop_wait = _cat([a.stop_wait for a in ag])
    scripted = ~fol
    scr_rows = np.flatnonzero(scripted)
    scr_xy = np.concatenate([a.scripted_xy[~a.follower] for a in ag]) if scr_rows.size else np.zeros((0, total_steps, 2))
    scr_h = np.concatenate([a.scripted_heading[~a.follower] for a in ag]) if scr_rows.size else np.zeros((0, total_steps))
    scr_v = np.zeros(scr_xy.shape[:2])
    if scr_rows.size and total_steps > 1:
        scr_v[:, 1:] = np.hypot(*np.moveaxis(np.diff(scr_xy, axis=1), -1, 0)) / DT
        scr_v[:, 0] = scr_v[:, 1]

    idm_delta = bcfg.idm_delta
    sqrt_ab = np.sqrt(a_max * b_comf)
    is_ped = obj == PEDESTRIAN
    drives = fol & ~is_ped  # vehicles and cyclists on routes
    vru = obj != VEHICLE
    rg = np.where(fol, route, 0)
    f_rows = np.flatnonzero(fol)
    p_rows = np.flatnonzero(fol & is_ped)
    d_rows = np.flatnonzero(drives)

    # Candidate perception pairs: every (driver, other agent) of the same scenario.
    # Parked cars sit outside every driving corridor, so they are never obstacles.
    parked = _cat([a.parked for a in ag]).astype(bool)
    pair_i, pair_j = _scenario_pairs(drives, scn, ag_off, counts)
    keep_pair = ~parked[pair_j]
    pair_i, pair_j = pair_i[keep_pair], pair_j[keep_pair]

    lc_state = np.zeros(n_all, dtype=np.int8)  # 0 none/pending, 1 changing, 2 done or cancelled
    lc_t0 = np.zeros(n_all, dtype=np.int64)
    lc_d0 = np.zeros(n_all)
    lc_done_step = np.full(n_all, -1, dtype=np.int64)
    ctrl_k = np.zeros(n_all, dtype=np.int64)
    cleared = np.zeros(n_all, dtype=bool)
    committed = np.zeros(n_all, dtype=bool)
    stop_timer = np.zeros(n_all)
    ready_since = np.full(n_all, -1, dtype=np.int64)
    must_prev = np.zeros(n_all, dtype=bool)
    was_stopped = np.zeros(n_all, dtype=bool)
    cone_j = np.full(n_all, -1, dtype=np.int64)
    cross_step = np.full((n_all, MAX_CONTROLS), -1, dtype=np.int64)
    cross_code = np.zeros((n_all, MAX_CONTROLS), dtype=np.int8)
    stopped_before = np.zeros((n_all, MAX_CONTROLS), dtype=bool)
    before_prev = np.zeros(n_all, dtype=bool)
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
    cand_i = cand_j = np.zeros(0, dtype=np.int64)
    spacing = config.map.point_spacing_m

    route_end = r_route_end[rg] - 0.01
    pts = np.column_stack([r_xy, r_s, r_seg, r_h])  # one gather fetches a point's whole row
    idx, idx_hi = _seat(r_key, r_s, r_start, r_end, rg, s)
    cur = _Controls(c_s, c_end, c_kind, c_conn, c_sig, rg, ctrl_k, no_signal)
    for t in range(total_steps):
        # ----- where is everyone --------------------------------------------------------------
        # The route point index only moves forward: advance it while the next point is passed
        # (a few iterations at most; agents that switched route were re-seated by searchsorted).
        moving = np.flatnonzero((s >= pts[idx + 1, _S]) & (idx < idx_hi))
        for _ in range(_MAX_ADVANCE):
            if moving.size == 0:
                break
            idx[moving] += 1
            moving = moving[(s[moving] >= pts[idx[moving] + 1, _S]) & (idx[moving] < idx_hi[moving])]
        here = pts[idx]
        ahead = pts[idx + 1]
        w = np.clip((s - here[:, _S]) / here[:, _SEG], 0.0, 1.0)
        theta = here[:, _H] + w * _wrap(ahead[:, _H] - here[:, _H])
        changing = lc_state == 1
        tau = np.clip((t - lc_t0) * DT / lc_dur, 0.0, 1.0)
        d_now = np.where(changing, lc_d0 * (1.0 - tau * tau * (3.0 - 2.0 * tau)), 0.0) + bias
        d_rate = np.where(changing & (tau < 1.0), -lc_d0 * 6.0 * tau * (1.0 - tau) / lc_dur, 0.0)
        cos_t, sin_t = np.cos(theta), np.sin(theta)
        base_x = here[:, _X] + w * (ahead[:, _X] - here[:, _X])
        base_y = here[:, _Y] + w * (ahead[:, _Y] - here[:, _Y])
        pos[:, 0] = base_x - d_now * sin_t
        pos[:, 1] = base_y + d_now * cos_t
        head[:] = theta
        lc_rows = np.flatnonzero(changing)
        if lc_rows.size:
            head[lc_rows] += np.arctan2(d_rate[lc_rows], np.maximum(v[lc_rows], 1.0))
        speed[:] = v
        if scr_rows.size:
            pos[scr_rows] = scr_xy[:, t]
            head[scr_rows] = scr_h[:, t]
            speed[scr_rows] = scr_v[:, t]
        lane_g = np.where(fol, r_lane[idx], -1)
        lanepos = r_lanepos[idx]
        seq_base = r_lane_off[rg] + np.maximum(lanepos, 0)
        s_in = s - seq_s0[seq_base]
        if t >= warm:
            rec_xy[:, t - warm] = pos
            rec_h[:, t - warm] = head
            rec_s[:, t - warm] = s
            rec_off[:, t - warm] = fol & (lane_g < 0)

        # ----- leaders along the lane graph (vehicles and cyclists) ---------------------------
        occupant = drives & (lane_g >= 0)
        occ = np.flatnonzero(occupant)
        occ_key = lane_g[occ] * _LANE_KEY + s_in[occ]
        order = np.argsort(occ_key, kind="stable")
        srt_agent = occ[order]
        srt_lane = lane_g[srt_agent]
        srt_key = occ_key[order]
        same_next = np.zeros(srt_agent.shape[0], dtype=bool)
        same_next[:-1] = srt_lane[1:] == srt_lane[:-1]
        leader = np.full(n_all, -1, dtype=np.int64)
        leader[srt_agent[:-1][same_next[:-1]]] = srt_agent[1:][same_next[:-1]]
        first_on = np.full(num_lanes, -1, dtype=np.int64)
        last_on = np.full(num_lanes, -1, dtype=np.int64)
        if srt_agent.size:
            is_first = np.ones(srt_agent.shape[0], dtype=bool)
            is_first[1:] = ~same_next[:-1]
            first_on[srt_lane[is_first]] = srt_agent[is_first]
            last_on[srt_lane[~same_next]] = srt_agent[~same_next]
        has_lead = occupant & (leader >= 0)
        ls = np.maximum(leader, 0)
        g_lead = np.where(has_lead, s_in[ls] - s_in - 0.5 * (length + length[ls]), np.inf)
        v_lead = np.where(has_lead, speed[ls], 0.0)
        nseq = r_nseq[rg]
        for q in range(1, _LOOKAHEAD_LANES + 1):
            need = drives & ~has_lead & (lanepos >= 0) & (lanepos + q < nseq)
            if not need.any():
                break
            pos_q = np.where(need, seq_base + q, seq_lane.shape[0] - 1)
            nxt = seq_lane[pos_q]
            f = np.where(need & (nxt >= 0), first_on[np.maximum(nxt, 0)], -1)
            hit = need & (f >= 0) & (f != np.arange(n_all))
            fs = np.maximum(f, 0)
            gap_q = seq_s0[pos_q] - s + s_in[fs] - 0.5 * (length + length[fs])
            g_lead = np.where(hit, gap_q, g_lead)
            v_lead = np.where(hit, speed[fs], v_lead)
            has_lead = has_lead | hit

        # Pedestrians on the same path keep their distance too (sorted by route and position).
        if p_rows.size:
            order_p = np.lexsort((s[p_rows], rg[p_rows]))
            srt_p = p_rows[order_p]
            same = rg[srt_p[1:]] == rg[srt_p[:-1]]
            back, front_p = srt_p[:-1][same], srt_p[1:][same]
            g_lead[back] = s[front_p] - s[back] - 0.5 * (length[back] + length[front_p])
            v_lead[back] = speed[front_p]

        # ----- perception: any road user ahead in the driving corridor ------------------------
        if t % refresh == 0 and pair_i.size:
            gx = pos[pair_j, 0] - pos[pair_i, 0]
            gy = pos[pair_j, 1] - pos[pair_i, 1]
            near = gx * gx + gy * gy < (cone_range + _PAIR_MARGIN_M) ** 2
            near &= gx * np.cos(head[pair_i]) + gy * np.sin(head[pair_i]) > -_PAIR_MARGIN_M
            cand_i, cand_j = pair_i[near], pair_j[near]
        ci, si_ = np.cos(head), np.sin(head)
        if t % period == 0:
            cone_j = _perceive(cand_i, cand_j, pos, head, ci, si_, length, width, vru, cone_range, n_all)
        has_cone = drives & (cone_j >= 0)
        jj = np.maximum(cone_j, 0)
        ddx, ddy = pos[jj, 0] - pos[:, 0], pos[jj, 1] - pos[:, 1]
        lon1 = ddx * ci + ddy * si_
        lat1 = -ddx * si_ + ddy * ci
        crel1 = np.cos(head[jj] - head)
        srel1 = np.abs(np.sin(head[jj] - head))
        g_cone = lon1 - 0.5 * (length[jj] * np.abs(crel1) + width[jj] * srel1) - 0.5 * length
        still = has_cone & (g_cone > -0.5) & (
            np.abs(lat1) < 0.5 * width + 0.5 * (length[jj] * srel1 + width[jj] * np.abs(crel1)) + 0.5)
        cone_j = np.where(still, cone_j, -1)
        g_cone = np.where(still, g_cone, np.inf)
        v_cone = np.where(still, np.maximum(speed[jj] * crel1, 0.0), 0.0)

        # ----- junction controls --------------------------------------------------------------
        for _ in range(MAX_CONTROLS):
            passed = fol & (ctrl_k < MAX_CONTROLS) & (s - 0.5 * length > cur.end)
            if not passed.any():
                break
            ctrl_k = ctrl_k + passed
            cleared &= ~passed
            committed &= ~passed
            stop_timer = np.where(passed, 0.0, stop_timer)
            ready_since = np.where(passed, -1, ready_since)
            was_stopped &= ~passed
            cur.update(np.flatnonzero(passed), rg, ctrl_k)
        has_ctrl = fol & cur.valid
        kind = cur.kind
        front = s + 0.5 * length
        dist = np.where(has_ctrl, cur.start - front, np.inf)
        conn = cur.conn
        code = sig_code[cur.sig, t]
        perm = sig_perm[cur.sig, t]
        before = has_ctrl & (dist > 0.0)
        approaching = before & (conn >= 0)
        inside = has_ctrl & (conn >= 0) & ~before & (s - 0.5 * length < cur.end)
        crossed = np.flatnonzero(before_prev & ~before & has_ctrl)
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
            stop_ped[waiting] = _traffic_near(waiting, d_rows, scn, pos, head, speed)
        yielding = before & ~committed & ((is_sig & perm & (code == 3)) | (kind == CTRL_YIELD)) & (dist < _YIELD_RANGE_M)
        sign = before & ((kind == CTRL_STOP) | (kind == CTRL_STOP_MINOR)) & ~ign_stop
        at_line = sign & (dist < _AT_LINE_M) & (v < _STOPPED_MPS)
        was_stopped |= at_line
        stop_timer = np.where(at_line, stop_timer + DT, stop_timer)
        ready = sign & ~cleared & (stop_timer >= stop_wait)
        ready_since = np.where(ready & (ready_since < 0), t, ready_since)
        check = yielding | ready
        if check.any():
            blocked = _blocked(check, ready, kind, conn, inside, approaching, dist, speed, must_prev, ready_since,
                               local, scn, gap_acc, conflicts, conn_left, conn_major, cmax, nb)
        else:
            blocked = np.zeros(n_all, dtype=bool)
        cleared |= ready & ~blocked
        committed |= yielding & ~blocked & (dist < 2.0)
        committed |= yielding & ~can_stop_hard
        stop_yield = yielding & blocked & ~committed
        must_stop = stop_sig | stop_ped | (sign & ~cleared) | stop_yield
        must_prev = must_stop
        g_ctrl = np.where(must_stop, dist - _STOP_MARGIN_M, np.inf)

        # ----- IDM ------------------------------------------------------------------------------
        vallow = r_vallow[idx] * lat_scale
        v_des = np.where(np.isnan(v_abs), r_vlim[idx] * v_factor, v_abs)
        v0 = np.maximum(np.minimum(v_des, vallow), 0.1)
        inter = np.zeros(n_all)
        for gap, v_obs in ((g_lead, v_lead), (g_cone, v_cone), (g_ctrl, 0.0)):
            s_star = min_gap + np.maximum(0.0, v * headway + v * (v - v_obs) / (2.0 * sqrt_ab))
            ratio = s_star / np.maximum(gap, 0.1)
            inter = np.maximum(inter, np.where(np.isfinite(gap), ratio * ratio, 0.0))
        acc = a_max * (1.0 - (v / v0) ** idm_delta - inter)
        acc = np.clip(acc, -max_decel, a_max)
        braking = (t >= hb_start) & (t < hb_end) & (hb_start >= 0)
        acc = np.where(braking, -hb_decel, acc)

        # ----- lane changes (decided on the current position, applied from the next step) -----
        pending = fol & (lc_route >= 0) & (lc_state == 0) & (t >= lc_step)
        if pending.any():
            q = idx - lc_ba
            in_block = (q >= 0) & (q < lc_bl - 2) & (lc_ba >= 0)
            late = (t > lc_deadline) | ~in_block | ((lc_bl - 2 - q) * spacing < v * lc_dur + 15.0)
            lc_state = np.where(pending & late, 2, lc_state)
            cand = np.flatnonzero(pending & ~late)
            if cand.size:
                rb = lc_route[cand]
                idx_b = np.clip(lc_bb[cand] + q[cand], 0, r_s.shape[0] - 2)
                wc = w[cand]
                s_b = r_s[idx_b] + wc * (r_s[idx_b + 1] - r_s[idx_b])
                base_b = r_xy[idx_b] + wc[:, None] * (r_xy[idx_b + 1] - r_xy[idx_b])
                th_b = r_h[idx_b] + wc * _wrap(r_h[idx_b + 1] - r_h[idx_b])
                lane_b = r_lane[idx_b]
                lp_b = r_lanepos[idx_b]
                sb_base = r_lane_off[rb] + np.maximum(lp_b, 0)
                s_in_b = s_b - seq_s0[sb_base]
                lead_gap, lag_gap, lag_v = _target_gaps(lane_b, s_in_b, length[cand], srt_key, srt_lane, srt_agent,
                                                        s_in, length, speed, first_on, last_on, lp_b, r_nseq[rb],
                                                        seq_lane, seq_s0, seq_s1, sb_base)
                need_lead = np.where(lc_cut[cand], 2.0, np.maximum(4.0, 0.6 * v[cand]))
                need_lag = np.where(lc_cut[cand], 1.5, np.maximum(4.0, 0.8 * lag_v))
                go_sel = (lane_b >= 0) & (lead_gap > need_lead) & (lag_gap > need_lag) & (v[cand] > _LC_MIN_SPEED)
                if go_sel.any():
                    go = cand[go_sel]
                    nx, ny = -np.sin(th_b[go_sel]), np.cos(th_b[go_sel])
                    lc_d0[go] = (base_x[go] - base_b[go_sel, 0]) * nx + (base_y[go] - base_b[go_sel, 1]) * ny
                    route[go] = lc_route[go]
                    rg[go] = route[go]
                    s[go] = s_b[go_sel]
                    idx[go] = idx_b[go_sel]
                    idx_hi[go] = r_end[rg[go]] - 2
                    route_end[go] = r_route_end[rg[go]] - 0.01
                    lc_t0[go] = t
                    # Slow vehicles take longer, keeping the lateral speed a fraction of the forward speed.
                    lc_dur[go] = np.maximum(lc_dur[go], np.minimum(
                        1.5 * np.abs(lc_d0[go]) / (_LC_LATERAL_RATIO * np.maximum(v[go], 1.0)), _LC_MAX_DURATION_S))
                    lc_state[go] = 1
                    lc_done_step[go] = t
                    ctrl_k[go] = 0
                    cur.update(go, rg, ctrl_k)
                    cone_j[go] = -1
        lc_state = np.where(changing & (tau >= 1.0), 2, lc_state)

        # ----- integrate ----------------------------------------------------------------------
        v_new = np.maximum(v + acc * DT, 0.0)
        s[f_rows] = np.minimum(s + 0.5 * (v + v_new) * DT, route_end)[f_rows]
        v = np.where(fol, v_new, 0.0)

    out = []
    for b in range(nb):
        sl = slice(int(ag_off[b]), int(ag_off[b + 1]))
        out.append(SimResult(
            xy=rec_xy[sl], heading=_wrap(rec_h[sl]), s=rec_s[sl], lc_step=lc_done_step[sl],
            cross_step=cross_step[sl], cross_code=cross_code[sl], stopped_before=stopped_before[sl],
            off_lane=rec_off[sl],
        ))
    return out


def _traffic_near(peds: np.ndarray, drivers: np.ndarray, scn: np.ndarray, pos: np.ndarray, head: np.ndarray,
                  speed: np.ndarray) -> np.ndarray:
    """(k,) whether each waiting pedestrian sees a vehicle too close to start crossing.

    A vehicle of the same scenario blocks when it is within ``_PED_CLEAR_M`` or when it drives
    towards the pedestrian and would arrive within ``_PED_GAP_S``.
    """
    dx = pos[peds, None, 0] - pos[None, drivers, 0]
    dy = pos[peds, None, 1] - pos[None, drivers, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    toward = dx * np.cos(head[drivers])[None] + dy * np.sin(head[drivers])[None]
    v = speed[drivers][None]
    danger = (dist < _PED_CLEAR_M) | ((toward > 0.0) & (v > 1.0) & (dist < v * _PED_GAP_S))
    return (danger & (scn[peds, None] == scn[None, drivers])).any(axis=1)


def _seat(r_key: np.ndarray, r_s: np.ndarray, r_start: np.ndarray, r_end: np.ndarray, rg: np.ndarray,
          s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Route point index of every agent (``r_s[idx] <= s < r_s[idx + 1]``) and its upper bound.

    The flat search key only narrows the search; the two corrections make the result exact
    whatever the route's offset in the block.
    """
    lo, hi = r_start[rg], r_end[rg] - 2
    idx = np.clip(np.searchsorted(r_key, rg * _ROUTE_KEY + s, side="right") - 1, lo, hi)
    idx = idx - ((s < r_s[idx]) & (idx > lo))
    idx = idx + ((s >= r_s[idx + 1]) & (idx < hi))
    return idx, hi


class _Controls:
    """Each agent's current junction control (stop line, exit, kind, connector, signal row),
    refreshed only for agents whose control slot or route changed."""

    def __init__(self, c_s: np.ndarray, c_end: np.ndarray, c_kind: np.ndarray, c_conn: np.ndarray,
                 c_sig: np.ndarray, rg: np.ndarray, ctrl_k: np.ndarray, no_signal: int) -> None:
        self.tables = (c_s, c_end, c_kind, c_conn, c_sig)
        self.no_signal = no_signal
        n = rg.shape[0]
        self.start = np.full(n, np.inf)
        self.end = np.full(n, np.inf)
        self.kind = np.zeros(n, dtype=np.int64)
        self.conn = np.full(n, -1, dtype=np.int64)
        self.sig = np.full(n, no_signal, dtype=np.int64)
        self.valid = np.zeros(n, dtype=bool)
        self.update(np.arange(n), rg, ctrl_k)

    def update(self, rows: np.ndarray, rg: np.ndarray, ctrl_k: np.ndarray) -> None:
        if rows.size == 0:
            return
        c_s, c_end, c_kind, c_conn, c_sig = self.tables
        r, k = rg[rows], ctrl_k[rows]
        ok = k < MAX_CONTROLS
        kk = np.minimum(k, MAX_CONTROLS - 1)
        start = c_s[r, kk]
        ok &= np.isfinite(start)
        self.valid[rows] = ok
        self.start[rows] = np.where(ok, start, np.inf)
        self.end[rows] = np.where(ok, c_end[r, kk], np.inf)
        self.kind[rows] = np.where(ok, c_kind[r, kk], 0)
        self.conn[rows] = np.where(ok, c_conn[r, kk], -1)
        self.sig[rows] = np.where(ok & (c_sig[r, kk] >= 0), c_sig[r, kk], self.no_signal)


def _scenario_pairs(drives: np.ndarray, scn: np.ndarray, ag_off: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (driver i, other agent j) pairs within each scenario, grouped by i."""
    rows = np.flatnonzero(drives)
    reps = counts[scn[rows]]
    pair_i = np.repeat(rows, reps)
    start = ag_off[scn[rows]]
    offs = np.arange(pair_i.shape[0]) - np.repeat(np.cumsum(reps) - reps, reps)
    pair_j = np.repeat(start, reps) + offs
    keep = pair_j != pair_i
    return pair_i[keep], pair_j[keep]


def _perceive(cand_i: np.ndarray, cand_j: np.ndarray, pos: np.ndarray, head: np.ndarray, cos_h: np.ndarray,
              sin_h: np.ndarray, length: np.ndarray, width: np.ndarray, vru: np.ndarray, cone_range: float,
              n_all: int) -> np.ndarray:
    """(N,) nearest obstacle in each driver's corridor ahead (-1 none), over candidate pairs.

    An obstacle is a same-direction road user, a pedestrian or cyclist in any direction, or
    anything within the emergency range; the corridor is the driver's half width plus the
    obstacle's lateral half extent plus a margin.
    """
    out = np.full(n_all, -1, dtype=np.int64)
    if cand_i.size == 0:
        return out
    ci, si = cos_h[cand_i], sin_h[cand_i]
    dx = pos[cand_j, 0] - pos[cand_i, 0]
    dy = pos[cand_j, 1] - pos[cand_i, 1]
    lon = dx * ci + dy * si
    rough = (lon > 0.0) & (lon < cone_range + 10.0)
    ii, jj, lon, ci, si, dx, dy = cand_i[rough], cand_j[rough], lon[rough], ci[rough], si[rough], dx[rough], dy[rough]
    if ii.size == 0:
        return out
    lat = -dx * si + dy * ci
    cj, sj = cos_h[jj], sin_h[jj]
    crel = ci * cj + si * sj
    srel = np.abs(sj * ci - cj * si)
    acrel = np.abs(crel)
    half_lon = 0.5 * (length[jj] * acrel + width[jj] * srel)
    half_lat = 0.5 * (length[jj] * srel + width[jj] * acrel)
    gap = lon - half_lon - 0.5 * length[ii]
    relevant = (gap > -0.5) & (lon < cone_range) & (np.abs(lat) < 0.5 * width[ii] + half_lat + 0.3) & (
        (crel > _COS_SAME_DIRECTION) | vru[jj] | (lon < _EMERGENCY_RANGE_M))
    ii, jj, gap = ii[relevant], jj[relevant], gap[relevant]
    if ii.size == 0:
        return out
    # Nearest per driver: sort by (driver, gap, j) and keep each driver's first entry.
    order = np.lexsort((jj, gap, ii))
    ii, jj = ii[order], jj[order]
    first = np.ones(ii.shape[0], dtype=bool)
    first[1:] = ii[1:] != ii[:-1]
    out[ii[first]] = jj[first]
    return out


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _blocked(check: np.ndarray, ready: np.ndarray, kind: np.ndarray, conn: np.ndarray, inside: np.ndarray,
             approaching: np.ndarray, dist: np.ndarray, speed: np.ndarray, must_prev: np.ndarray,
             ready_since: np.ndarray, local: np.ndarray, scn: np.ndarray, gap_acc: np.ndarray,
             conflicts: np.ndarray, conn_left: np.ndarray, conn_major: np.ndarray, cmax: int, nb: int) -> np.ndarray:
    """Which yielding or stop-ready agents must keep waiting, judged per scenario connector.

    A waiting agent is blocked by a conflicting connector that is occupied, by a conflicting
    higher-priority connector whose next arrival is closer than its critical gap, and (all-way
    stops) by a conflicting connector holding an agent that became ready earlier.
    """
    cell = scn * cmax + np.maximum(conn, 0)
    occupied = np.zeros(nb * cmax, dtype=bool)
    occupied[cell[inside]] = True
    tta = np.full(nb * cmax, np.inf)
    coming = approaching & ~must_prev & (dist < _TTA_RANGE_M)
    np.minimum.at(tta, cell[coming], (dist / np.maximum(speed, 0.5))[coming])
    key = ready_since * (local.max(initial=0) + 1) + local
    first_key = np.full(nb * cmax, np.iinfo(np.int64).max)
    has_key = ready & (ready_since >= 0)
    np.minimum.at(first_key, cell[has_key], key[has_key])
    rows = np.flatnonzero(check & (conn >= 0))
    b = scn[rows]
    row = conflicts[b, conn[rows]]  # (n, C)
    occ = occupied.reshape(nb, cmax)[b]
    arrive = tta.reshape(nb, cmax)[b]
    k_i = kind[rows]
    higher = np.where((k_i == CTRL_STOP_MINOR)[:, None], conn_major[b],
                      np.where((k_i == CTRL_STOP)[:, None], False, ~conn_left[b]))
    close = arrive < gap_acc[rows][:, None]
    fcfs = (k_i == CTRL_STOP)[:, None] & (first_key.reshape(nb, cmax)[b] < key[rows][:, None])
    out = np.zeros(conn.shape[0], dtype=bool)
    out[rows] = (row & (occ | (higher & close) | fcfs)).any(axis=1)
    return out


def _target_gaps(lane_b: np.ndarray, s_in_b: np.ndarray, own_length: np.ndarray, srt_key: np.ndarray,
                 srt_lane: np.ndarray, srt_agent: np.ndarray, s_in: np.ndarray, length: np.ndarray,
                 speed: np.ndarray, first_on: np.ndarray, last_on: np.ndarray, lanepos_b: np.ndarray,
                 nseq_b: np.ndarray, seq_lane: np.ndarray, seq_s0: np.ndarray, seq_s1: np.ndarray,
                 seq_base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    nxt_seq = np.where(nxt_ok, seq_base + 1, sentinel)
    nxt_lane = seq_lane[nxt_seq]
    nxt = np.where(nxt_ok & (nxt_lane >= 0), first_on[np.maximum(nxt_lane, 0)], -1)
    ns = np.maximum(nxt, 0)
    lead_gap = np.where(nxt >= 0, (here_len - s_in_b) + s_in[ns] - 0.5 * (own_length + length[ns]), lead_gap)
    prev_ok = ~lag_ok & (lanepos_b >= 1) & (lane_b >= 0)
    prev_seq = np.where(prev_ok, seq_base - 1, sentinel)
    prev_lane = seq_lane[prev_seq]
    prev = np.where(prev_ok & (prev_lane >= 0), last_on[np.maximum(prev_lane, 0)], -1)
    has_prev = prev >= 0
    ps = np.maximum(prev, 0)
    piece_len = seq_s1[prev_seq] - seq_s0[prev_seq]
    prev_gap = s_in_b + (piece_len - s_in[ps]) - 0.5 * (own_length + length[ps])
    lag_gap = np.where(has_prev, prev_gap, lag_gap)
    lag_v = np.where(has_prev, speed[ps], lag_v)
    return lead_gap, lag_gap, lag_v
