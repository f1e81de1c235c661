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
        off_lane_steps: (A, T) whether the agent is on a route part outside the lane graph.
    """

    xy: Float64Array
    heading: Float64Array
    lc_step: np.ndarray
    cross_step: np.ndarray
    cross_code: np.ndarray
    stopped_before: np.ndarray
    off_lane: np.ndarray


def _pad(rows: list[np.ndarray], width: int, fill: float | int | bool) -> np.ndarray:
    out = np.full((len(rows), width) + rows[0].shape[1:], fill, dtype=rows[0].dtype)
    for b, row in enumerate(rows):
        out[b, : row.shape[0]] = row
    return out


def simulate_block(pops: list[Population], config: SynthConfig) -> list[SimResult]:
    """Simulate several scenarios together.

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
    counts = np.array([p.agents.num_agents for p in pops])
    amax = int(counts.max())
    fcount = np.array([int(p.agents.follower.sum()) for p in pops])
    fmax = max(int(fcount.max()), 1)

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
    r_lane_off = np.concatenate([p.routes.lane_off[:-1] + seq_off[b] for b, p in enumerate(pops)] + [[seq_off[-1]]])
    r_nseq = np.concatenate([np.diff(p.routes.lane_off) for p in pops])
    seq_lane = np.concatenate([p.routes.lane_seq + lane_off_map[b] for b, p in enumerate(pops)])
    seq_s0 = np.concatenate([p.routes.lane_s0 for p in pops])
    seq_lane = np.concatenate([seq_lane, [-1]])
    seq_s0 = np.concatenate([seq_s0, [0.0]])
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

    # ----- agent arrays (B, A) ----------------------------------------------------------------
    ag = [p.agents for p in pops]
    exists = _pad([np.ones(a.num_agents, dtype=bool) for a in ag], amax, False)
    obj = _pad([a.obj_type for a in ag], amax, 0)
    fol = _pad([a.follower for a in ag], amax, False)
    route = _pad([np.where(a.route >= 0, a.route + rt_off[b], -1) for b, a in enumerate(ag)], amax, -1)
    s = _pad([a.s for a in ag], amax, 0.0)
    v = _pad([a.v for a in ag], amax, 0.0)
    length = _pad([a.length for a in ag], amax, 1.0)
    width = _pad([a.width for a in ag], amax, 1.0)
    a_max = _pad([a.a_max for a in ag], amax, 1.0)
    b_comf = _pad([a.b_comf for a in ag], amax, 1.0)
    headway = _pad([a.headway for a in ag], amax, 1.0)
    min_gap = _pad([a.min_gap for a in ag], amax, 1.0)
    lat_scale = _pad([a.lat_scale for a in ag], amax, 1.0)
    v_factor = _pad([a.v_factor for a in ag], amax, 1.0)
    v_abs = _pad([a.v_abs for a in ag], amax, np.nan)
    bias = _pad([a.bias_d for a in ag], amax, 0.0)
    lc_route = _pad([np.where(a.lc_route >= 0, a.lc_route + rt_off[b], -1) for b, a in enumerate(ag)], amax, -1)
    lc_step = _pad([a.lc_step for a in ag], amax, -1)
    lc_deadline = _pad([a.lc_deadline for a in ag], amax, -1)
    lc_dur = _pad([a.lc_duration for a in ag], amax, 4.0)
    lc_cut = _pad([a.lc_cutin for a in ag], amax, False)
    lc_ba = _pad([np.where(a.lc_block_a >= 0, a.lc_block_a + pt_off[b], -1) for b, a in enumerate(ag)], amax, -1)
    lc_bb = _pad([np.where(a.lc_block_b >= 0, a.lc_block_b + pt_off[b], -1) for b, a in enumerate(ag)], amax, -1)
    lc_bl = _pad([a.lc_block_len for a in ag], amax, 0)
    hb_start = _pad([a.hb_start for a in ag], amax, -1)
    hb_end = _pad([a.hb_end for a in ag], amax, -1)
    hb_decel = _pad([a.hb_decel for a in ag], amax, 0.0)
    ign_sig = _pad([a.ignore_signal for a in ag], amax, False)
    ign_stop = _pad([a.ignore_stop for a in ag], amax, False)
    gap_acc = _pad([a.gap_accept for a in ag], amax, 4.0)
    stop_wait = _pad([a.stop_wait for a in ag], amax, 1.0)
    scr_xy = _pad([a.scripted_xy for a in ag], amax, 0.0)  # (B, A, S, 2)
    scr_h = _pad([a.scripted_heading for a in ag], amax, 0.0)
    scr_v = np.zeros(scr_xy.shape[:3])
    scr_v[:, :, 1:] = np.hypot(*np.moveaxis(np.diff(scr_xy, axis=2), -1, 0)) / DT
    scr_v[:, :, 0] = scr_v[:, :, 1] if total_steps > 1 else 0.0

    idm_delta = bcfg.idm_delta
    sqrt_ab = np.sqrt(a_max * b_comf)
    is_ped = obj == PEDESTRIAN
    drives = fol & exists & ~is_ped  # vehicles and cyclists on routes
    vru = exists & (obj != VEHICLE)
    local_index = np.broadcast_to(np.arange(amax), (nb, amax))
    scen = np.broadcast_to(np.arange(nb)[:, None], (nb, amax))
    rg = np.where(fol, route, 0)

    d_lat = np.zeros((nb, amax))
    lc_state = np.zeros((nb, amax), dtype=np.int8)  # 0 none/pending, 1 changing, 2 done or cancelled
    lc_t0 = np.zeros((nb, amax), dtype=np.int64)
    lc_d0 = np.zeros((nb, amax))
    lc_done_step = np.full((nb, amax), -1, dtype=np.int64)
    ctrl_k = np.zeros((nb, amax), dtype=np.int64)
    cleared = np.zeros((nb, amax), dtype=bool)
    committed = np.zeros((nb, amax), dtype=bool)
    stop_timer = np.zeros((nb, amax))
    ready_since = np.full((nb, amax), -1, dtype=np.int64)
    must_prev = np.zeros((nb, amax), dtype=bool)
    was_stopped = np.zeros((nb, amax), dtype=bool)
    cone_j = np.full((nb, fmax), -1, dtype=np.int64)
    cross_step = np.full((nb, amax, MAX_CONTROLS), -1, dtype=np.int64)
    cross_code = np.zeros((nb, amax, MAX_CONTROLS), dtype=np.int8)
    stopped_before = np.zeros((nb, amax, MAX_CONTROLS), dtype=bool)
    before_prev = np.zeros((nb, amax), dtype=bool)
    rec_xy = np.zeros((nb, amax, rec_steps, 2))
    rec_h = np.zeros((nb, amax, rec_steps))
    rec_off = np.zeros((nb, amax, rec_steps), dtype=bool)
    period = bcfg.perception_period_steps
    cone_range = bcfg.cone_range_m
    max_decel = bcfg.max_decel

    for t in range(total_steps):
        # ----- where is everyone --------------------------------------------------------------
        idx = np.searchsorted(r_key, rg * _ROUTE_KEY + s, side="right") - 1
        lo, hi = r_start[rg], r_end[rg] - 2
        idx = np.clip(idx, lo, hi)
        idx = idx - ((s < r_s[idx]) & (idx > lo))
        idx = idx + ((s >= r_s[idx + 1]) & (idx < hi))
        w = np.clip((s - r_s[idx]) / r_seg[idx], 0.0, 1.0)
        base = r_xy[idx] + w[..., None] * (r_xy[idx + 1] - r_xy[idx])
        theta = r_h[idx] + w * _wrap(r_h[idx + 1] - r_h[idx])
        tau = np.clip((t - lc_t0) * DT / lc_dur, 0.0, 1.0)
        changing = lc_state == 1
        d_now = np.where(changing, lc_d0 * (1.0 - tau * tau * (3.0 - 2.0 * tau)), 0.0) + bias
        d_rate = np.where(changing & (tau < 1.0), -lc_d0 * 6.0 * tau * (1.0 - tau) / lc_dur, 0.0)
        normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        pos_f = base + d_now[..., None] * normal
        head_f = theta + np.arctan2(d_rate, np.maximum(v, 1.0))
        pos = np.where(fol[..., None], pos_f, scr_xy[:, :, t])
        head = np.where(fol, head_f, scr_h[:, :, t])
        speed = np.where(fol, v, scr_v[:, :, t])
        lane_g = np.where(fol, r_lane[idx], -1)
        lanepos = r_lanepos[idx]
        seq_base = r_lane_off[rg] + np.maximum(lanepos, 0)
        s_in = s - seq_s0[seq_base]
        if t >= warm:
            rec_xy[:, :, t - warm] = pos
            rec_h[:, :, t - warm] = head
            rec_off[:, :, t - warm] = fol & (lane_g < 0)

        # ----- leaders along the lane graph (vehicles and cyclists) ---------------------------
        occupant = drives & (lane_g >= 0)
        flat_occ = np.flatnonzero(occupant.ravel())
        occ_lane = lane_g.ravel()[flat_occ]
        occ_s = s_in.ravel()[flat_occ]
        order = np.lexsort((occ_s, occ_lane))
        srt_agent = flat_occ[order]
        srt_lane = occ_lane[order]
        srt_s = occ_s[order]
        srt_key = srt_lane * _LANE_KEY + srt_s
        same_next = np.zeros(srt_agent.shape[0], dtype=bool)
        same_next[:-1] = srt_lane[1:] == srt_lane[:-1]
        leader = np.full(nb * amax, -1, dtype=np.int64)
        leader[srt_agent[:-1][same_next[:-1]]] = srt_agent[1:][same_next[:-1]]
        first_on = np.full(num_lanes, -1, dtype=np.int64)
        last_on = np.full(num_lanes, -1, dtype=np.int64)
        if srt_agent.size:
            is_first = np.ones(srt_agent.shape[0], dtype=bool)
            is_first[1:] = ~same_next[:-1]
            first_on[srt_lane[is_first]] = srt_agent[is_first]
            last_on[srt_lane[~same_next]] = srt_agent[~same_next]
        leader = leader.reshape(nb, amax)
        flat_len = length.ravel()
        flat_s_in = s_in.ravel()
        flat_v = speed.ravel()
        has_lead = occupant & (leader >= 0)
        lead_safe = np.maximum(leader, 0)
        g_lead = np.where(has_lead, flat_s_in[lead_safe] - s_in - 0.5 * (length + flat_len[lead_safe]), np.inf)
        v_lead = np.where(has_lead, flat_v[lead_safe], 0.0)
        nseq = r_nseq[rg]
        for q in range(1, _LOOKAHEAD_LANES + 1):
            need = fol & drives & ~has_lead & (lanepos >= 0) & (lanepos + q < nseq)
            if not need.any():
                break
            pos_q = np.where(need, seq_base + q, seq_lane.shape[0] - 1)
            nxt = seq_lane[pos_q]
            f = np.where(need & (nxt >= 0), first_on[np.maximum(nxt, 0)], -1)
            hit = need & (f >= 0) & (f != (scen * amax + local_index))
            fs = np.maximum(f, 0)
            gap_q = seq_s0[pos_q] - s + flat_s_in[fs] - 0.5 * (length + flat_len[fs])
            g_lead = np.where(hit, gap_q, g_lead)
            v_lead = np.where(hit, flat_v[fs], v_lead)
            has_lead = has_lead | hit

        # ----- perception: any road user ahead in the driving corridor ------------------------
        pi = pos[:, :fmax]
        hi_ = head[:, :fmax]
        ci, si_ = np.cos(hi_), np.sin(hi_)
        if t % period == 0:
            dx = pos[:, None, :, 0] - pi[:, :, None, 0]
            dy = pos[:, None, :, 1] - pi[:, :, None, 1]
            lon = dx * ci[..., None] + dy * si_[..., None]
            lat = -dx * si_[..., None] + dy * ci[..., None]
            cj, sj = np.cos(head), np.sin(head)
            crel = ci[..., None] * cj[:, None, :] + si_[..., None] * sj[:, None, :]
            srel = np.abs(sj[:, None, :] * ci[..., None] - cj[:, None, :] * si_[..., None])
            acrel = np.abs(crel)
            half_lon = 0.5 * (length[:, None, :] * acrel + width[:, None, :] * srel)
            half_lat = 0.5 * (length[:, None, :] * srel + width[:, None, :] * acrel)
            corridor = 0.5 * width[:, :fmax, None] + half_lat + 0.3
            gap_c = lon - half_lon - 0.5 * length[:, :fmax, None]
            relevant = (
                exists[:, None, :] & drives[:, :fmax, None] & (gap_c > -0.5) & (lon < cone_range)
                & (np.abs(lat) < corridor) & ((crel > _COS_SAME_DIRECTION) | vru[:, None, :] | (lon < _EMERGENCY_RANGE_M))
            )
            relevant &= local_index[:, None, :] != local_index[:, :fmax, None]
            gap_c = np.where(relevant, gap_c, np.inf)
            best = np.argmin(gap_c, axis=2)
            cone_j = np.where(np.take_along_axis(gap_c, best[..., None], axis=2)[..., 0] < np.inf, best, -1)
        has_cone = cone_j >= 0
        jj = np.maximum(cone_j, 0)
        pj = np.take_along_axis(pos, jj[..., None], axis=1)
        hj = np.take_along_axis(head, jj, axis=1)
        ddx, ddy = pj[..., 0] - pi[..., 0], pj[..., 1] - pi[..., 1]
        lon1 = ddx * ci + ddy * si_
        lat1 = -ddx * si_ + ddy * ci
        crel1 = np.cos(hj - hi_)
        srel1 = np.abs(np.sin(hj - hi_))
        lj, wj = np.take_along_axis(length, jj, axis=1), np.take_along_axis(width, jj, axis=1)
        g_cone_f = lon1 - 0.5 * (lj * np.abs(crel1) + wj * srel1) - 0.5 * length[:, :fmax]
        still = has_cone & (g_cone_f > -0.5) & (np.abs(lat1) < 0.5 * width[:, :fmax] + 0.5 * (lj * srel1 + wj * np.abs(crel1)) + 0.5)
        cone_j = np.where(still, cone_j, -1)
        g_cone = np.full((nb, amax), np.inf)
        v_cone = np.zeros((nb, amax))
        g_cone[:, :fmax] = np.where(still, g_cone_f, np.inf)
        v_cone[:, :fmax] = np.where(still, np.maximum(np.take_along_axis(speed, jj, axis=1) * crel1, 0.0), 0.0)

        # ----- junction controls --------------------------------------------------------------
        for _ in range(MAX_CONTROLS):
            kk = np.minimum(ctrl_k, MAX_CONTROLS - 1)
            passed = fol & (ctrl_k < MAX_CONTROLS) & (s - 0.5 * length > c_end[rg, kk])
            if not passed.any():
                break
            ctrl_k = ctrl_k + passed
            cleared &= ~passed
            committed &= ~passed
            stop_timer = np.where(passed, 0.0, stop_timer)
            ready_since = np.where(passed, -1, ready_since)
            was_stopped &= ~passed
        kk = np.minimum(ctrl_k, MAX_CONTROLS - 1)
        has_ctrl = fol & exists & (ctrl_k < MAX_CONTROLS) & np.isfinite(c_s[rg, kk])
        kind = np.where(has_ctrl, c_kind[rg, kk], 0)
        front = s + 0.5 * length
        dist = np.where(has_ctrl, c_s[rg, kk] - front, np.inf)
        conn = np.where(has_ctrl, c_conn[rg, kk], -1)
        sig = np.where(has_ctrl & (c_sig[rg, kk] >= 0), c_sig[rg, kk], no_signal)
        code = sig_code[sig, t]
        perm = sig_perm[sig, t]
        before = has_ctrl & (dist > 0.0)
        approaching = before & (conn >= 0)
        inside = has_ctrl & (conn >= 0) & ~before & (s - 0.5 * length < c_end[rg, kk])
        # Record crossings of the stop line (for event bookkeeping).
        crossed = before_prev & ~before & has_ctrl
        if crossed.any():
            bi, ai = np.nonzero(crossed)
            cross_step[bi, ai, kk[bi, ai]] = t
            cross_code[bi, ai, kk[bi, ai]] = np.where(kind[bi, ai] == CTRL_SIGNAL, code[bi, ai], 0)
            stopped_before[bi, ai, kk[bi, ai]] = was_stopped[bi, ai]
        before_prev = before

        can_stop = dist > v * v / (2.0 * b_comf) + 0.5
        can_stop_hard = dist > v * v / (2.0 * 0.8 * max_decel)
        is_sig = before & (kind == CTRL_SIGNAL)
        committed |= is_sig & (code == 2) & ~can_stop
        stop_sig = is_sig & ~committed & ~ign_sig & (code <= 2)
        stop_ped = before & (kind == CTRL_PED_SIGNAL) & (code != 3)
        yielding = before & ~committed & ((is_sig & perm & (code == 3)) | (kind == CTRL_YIELD)) & (dist < _YIELD_RANGE_M)
        sign = before & ((kind == CTRL_STOP) | (kind == CTRL_STOP_MINOR)) & ~ign_stop
        at_line = sign & (dist < _AT_LINE_M) & (v < _STOPPED_MPS)
        was_stopped |= at_line
        stop_timer = np.where(at_line, stop_timer + DT, stop_timer)
        ready = sign & ~cleared & (stop_timer >= stop_wait)
        ready_since = np.where(ready & (ready_since < 0), t, ready_since)

        check = yielding | ready
        blocked = np.zeros((nb, amax), dtype=bool)
        if check.any():
            blocked = _blocked(check, ready, kind, conn, inside, approaching, dist, speed, must_prev, ready_since,
                               local_index, gap_acc, conflicts, conn_left, conn_major, cmax, amax)
        cleared |= ready & ~blocked
        committed |= yielding & ~blocked & (dist < 2.0)
        committed |= yielding & ~can_stop_hard
        stop_yield = yielding & blocked & ~committed
        must_stop = stop_sig | stop_ped | (sign & ~cleared) | stop_yield
        must_prev = must_stop
        g_ctrl = np.where(must_stop, dist - _STOP_MARGIN_M, np.inf)

        # ----- IDM ------------------------------------------------------------------------------
        vlim = r_vlim[idx]
        vallow = r_vallow[idx] * lat_scale
        v_des = np.where(np.isnan(v_abs), vlim * v_factor, v_abs)
        v0 = np.maximum(np.minimum(v_des, vallow), 0.1)
        inter = np.zeros((nb, amax))
        for gap, v_obs in ((g_lead, v_lead), (g_cone, v_cone), (g_ctrl, 0.0)):
            finite = np.isfinite(gap)
            s_star = min_gap + np.maximum(0.0, v * headway + v * (v - v_obs) / (2.0 * sqrt_ab))
            inter = np.maximum(inter, np.where(finite, (s_star / np.maximum(gap, 0.1)) ** 2, 0.0))
        acc = a_max * (1.0 - (v / v0) ** idm_delta - inter)
        acc = np.clip(acc, -max_decel, a_max)
        braking = (t >= hb_start) & (t < hb_end) & (hb_start >= 0)
        acc = np.where(braking, -hb_decel, acc)

        # ----- lane changes (decided on the current position, applied from the next step) -----
        pending = fol & (lc_route >= 0) & (lc_state == 0) & (t >= lc_step)
        if pending.any():
            q = idx - lc_ba
            in_block = (q >= 0) & (q < lc_bl - 2) & (lc_ba >= 0)
            late = (t > lc_deadline) | (pending & ~in_block)
            cancel = pending & late
            lc_state = np.where(cancel, 2, lc_state)
            cand = pending & ~late
            margin_ok = (lc_bl - 2 - q) * 0.5 > v * lc_dur + 15.0
            cand &= margin_ok
            if cand.any():
                idx_b = np.clip(lc_bb + q, 0, r_s.shape[0] - 2)
                s_b = r_s[idx_b] + w * (r_s[idx_b + 1] - r_s[idx_b])
                base_b = r_xy[idx_b] + w[..., None] * (r_xy[idx_b + 1] - r_xy[idx_b])
                th_b = r_h[idx_b] + w * _wrap(r_h[idx_b + 1] - r_h[idx_b])
                lane_b = r_lane[idx_b]
                rb = np.maximum(lc_route, 0)
                s_in_b = s_b - seq_s0[r_lane_off[rb] + np.maximum(r_lanepos[idx_b], 0)]
                lead_gap, lag_gap, lag_v = _target_gaps(lane_b, s_in_b, length, srt_key, srt_lane, srt_agent,
                                                        flat_s_in, flat_len, flat_v, last_on, r_lanepos[idx_b],
                                                        seq_lane, r_lane_off[rb], r_nseq[rb])
                need_lead = np.where(lc_cut, 2.0, np.maximum(4.0, 0.6 * v))
                need_lag = np.where(lc_cut, 1.5, np.maximum(4.0, 0.8 * lag_v))
                go = cand & (lane_b >= 0) & (lead_gap > need_lead) & (lag_gap > need_lag)
                if go.any():
                    nb_ = np.stack([-np.sin(th_b), np.cos(th_b)], axis=-1)
                    d0 = ((base - base_b) * nb_).sum(axis=-1)
                    route = np.where(go, lc_route, route)
                    rg = np.where(fol, route, 0)
                    s = np.where(go, s_b, s)
                    lc_d0 = np.where(go, d0, lc_d0)
                    lc_t0 = np.where(go, t, lc_t0)
                    lc_state = np.where(go, 1, lc_state)
                    lc_done_step = np.where(go, t, lc_done_step)
                    ctrl_k = np.where(go, 0, ctrl_k)
                    cone_j[go[:, :fmax]] = -1
        lc_state = np.where(changing & (tau >= 1.0), 2, lc_state)

        # ----- integrate ----------------------------------------------------------------------
        v_new = np.maximum(v + acc * DT, 0.0)
        ds = 0.5 * (v + v_new) * DT
        s = np.where(fol, np.minimum(s + ds, r_route_end[rg] - 0.01), s)
        v = np.where(fol, v_new, 0.0)
        if t == total_steps - 1:
            break

    out = []
    for b, p in enumerate(pops):
        n = int(counts[b])
        out.append(SimResult(
            xy=rec_xy[b, :n], heading=_wrap(rec_h[b, :n]), lc_step=lc_done_step[b, :n],
            cross_step=cross_step[b, :n], cross_code=cross_code[b, :n], stopped_before=stopped_before[b, :n],
            off_lane=rec_off[b, :n],
        ))
        del p
    return out


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _blocked(check: np.ndarray, ready: np.ndarray, kind: np.ndarray, conn: np.ndarray, inside: np.ndarray,
             approaching: np.ndarray, dist: np.ndarray, speed: np.ndarray, must_prev: np.ndarray,
             ready_since: np.ndarray, local_index: np.ndarray, gap_acc: np.ndarray, conflicts: np.ndarray,
             conn_left: np.ndarray, conn_major: np.ndarray, cmax: int, amax: int) -> np.ndarray:
    """Which yielding or stop-ready agents must keep waiting, judged per scenario connector.

    A waiting agent is blocked by a conflicting connector that is occupied, by a conflicting
    higher-priority connector whose next arrival is closer than its critical gap, and (all-way
    stops) by a conflicting connector holding an agent that became ready earlier.
    """
    nb = conn.shape[0]
    flat = lambda c: np.arange(nb)[:, None] * cmax + np.maximum(c, 0)  # noqa: E731
    occupied = np.zeros(nb * cmax, dtype=bool)
    occupied[flat(conn)[inside]] = True
    tta = np.full(nb * cmax, np.inf)
    coming = approaching & ~must_prev & (dist < _TTA_RANGE_M)
    np.minimum.at(tta, flat(conn)[coming], (dist / np.maximum(speed, 0.5))[coming])
    key = ready_since * (amax + 1) + local_index
    first_key = np.full(nb * cmax, np.iinfo(np.int64).max)
    has_key = ready & (ready_since >= 0)
    np.minimum.at(first_key, flat(conn)[has_key], key[has_key])
    bi, ai = np.nonzero(check & (conn >= 0))
    c = conn[bi, ai]
    row = conflicts[bi, c]  # (n, C)
    occ = occupied.reshape(nb, cmax)[bi]
    arrive = tta.reshape(nb, cmax)[bi]
    k_i = kind[bi, ai]
    higher = np.where((k_i == CTRL_STOP_MINOR)[:, None], conn_major[bi],
                      np.where((k_i == CTRL_STOP)[:, None], False, ~conn_left[bi]))
    close = arrive < gap_acc[bi, ai][:, None]
    fcfs = (k_i == CTRL_STOP)[:, None] & (first_key.reshape(nb, cmax)[bi] < key[bi, ai][:, None])
    block = (row & (occ | (higher & close) | fcfs)).any(axis=1)
    out = np.zeros((nb, amax), dtype=bool)
    out[bi, ai] = block
    return out


def _target_gaps(lane_b: np.ndarray, s_in_b: np.ndarray, length: np.ndarray, srt_key: np.ndarray,
                 srt_lane: np.ndarray, srt_agent: np.ndarray, flat_s_in: np.ndarray, flat_len: np.ndarray,
                 flat_v: np.ndarray, last_on: np.ndarray, lanepos_b: np.ndarray, seq_lane: np.ndarray,
                 seq_base: np.ndarray, nseq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaps to the leader and the follower an agent would have on a target lane, m, and the follower's speed."""
    n = srt_key.shape[0]
    query = lane_b * _LANE_KEY + s_in_b
    at = np.searchsorted(srt_key, query) if n else np.zeros(lane_b.shape, dtype=np.int64)
    lead_ok = (at < n) & (lane_b >= 0)
    lead = srt_agent[np.minimum(at, max(n - 1, 0))] if n else np.zeros(lane_b.shape, dtype=np.int64)
    lead_ok &= srt_lane[np.minimum(at, max(n - 1, 0))] == lane_b if n else False
    lag_ok = (at > 0) & (lane_b >= 0)
    lag = srt_agent[np.maximum(at - 1, 0)] if n else np.zeros(lane_b.shape, dtype=np.int64)
    lag_ok &= srt_lane[np.maximum(at - 1, 0)] == lane_b if n else False
    lead_gap = np.where(lead_ok, flat_s_in[lead] - s_in_b - 0.5 * (length + flat_len[lead]), np.inf)
    lag_gap = np.where(lag_ok, s_in_b - flat_s_in[lag] - 0.5 * (length + flat_len[lag]), np.inf)
    lag_v = np.where(lag_ok, flat_v[lag], 0.0)
    # No follower on this lane piece: the last agent on the previous piece of the target route.
    prev_ok = ~lag_ok & (lanepos_b >= 1) & (lane_b >= 0)
    prev_lane = seq_lane[np.where(prev_ok, seq_base + lanepos_b - 1, seq_lane.shape[0] - 1)]
    prev = np.where(prev_ok & (prev_lane >= 0), last_on[np.maximum(prev_lane, 0)], -1)
    has_prev = prev >= 0
    ps = np.maximum(prev, 0)
    # Distance from the previous piece's last agent to the start of this piece is unknown here
    # without that piece's length; its own s_in and the piece length bound it from below.
    prev_gap = s_in_b - 0.5 * (length + flat_len[ps]) + 0.0 * flat_s_in[ps]
    lag_gap = np.where(has_prev, np.minimum(lag_gap, prev_gap + 5.0), lag_gap)
    lag_v = np.where(has_prev, flat_v[ps], lag_v)
    del nseq
    return lead_gap, lag_gap, lag_v
