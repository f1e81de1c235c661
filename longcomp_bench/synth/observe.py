"""From simulated states to a WOMD-like ``Scenario``: what the SDC sees, tracker noise, metadata.

* Observation: a track is valid while its agent is within the SDC's sensor radius (per type)
  and not occluded (random dropouts); tracks never seen in the window are dropped.
* Noise, like a tracker's: white plus slowly drifting position error and AR(1) heading error,
  all scaled by how fast the object moves (parked cars are reported still, as in WOMD);
  velocity is the backward difference of the reported positions, as in WOMD.
* Metadata: ``tracks_to_predict`` chosen the WOMD way, ``objects_of_interest``, the SDC, and
  every planted long-tail event in ``extra_metadata["synth_events"]``.
"""

from __future__ import annotations

import hashlib
from typing import Any, Final

import numpy as np
from scipy.signal import lfilter

from longcomp_bench.core.geometry import last_valid_index, wrap_angle
from longcomp_bench.io.scenario import STEP_SECONDS, Scenario, Tracks, TrafficLight
from longcomp_bench.synth.agents import CYCLIST, PEDESTRIAN, TYPE_NAMES, VEHICLE, Population
from longcomp_bench.synth.config import SYNTH_DATASET, SelectionConfig, SynthConfig
from longcomp_bench.synth.maps import SynthMap
from longcomp_bench.synth.simulate import SimResult
from longcomp_bench.typing import Float64Array

_DRIFT_RHO: Final = 0.95
_HEADING_RHO: Final = 0.8
_MAX_DROPOUTS: Final = 3
_FULL_NOISE_SPEED: Final = 1.0  # m/s, speed from which the tracker noise is at full strength
_PEDESTRIAN_NOISE_FLOOR: Final = 1.0
_MOVING_DISPLACEMENT_M: Final = 2.0
_OOI_SAMPLE_STEPS: Final = 5  # subsampling of the future when looking for interacting pairs
_DIFFICULT_CV_ERROR_M: Final = 8.0  # constant-velocity error above which a focal track is level 2
_INTERACTION_HEADING_RAD: Final = float(np.radians(30.0))
_INTERACTION_SHARE: Final = 0.25  # an interacting pair comes within this fraction of the interaction radius


def scenario_id_for(seed: int, index: int) -> str:
    """A WOMD-like 16-hex-digit id, a pure function of ``(seed, index)``."""
    return hashlib.blake2b(f"longcomp-synth:{seed}:{index}".encode(), digest_size=8).hexdigest()


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], rho: float, sigma: float) -> Float64Array:
    """Stationary AR(1) noise along axis 1 with marginal standard deviation ``sigma``."""
    if sigma <= 0.0:
        return np.zeros(shape)
    white = rng.normal(0.0, sigma, shape)
    out = lfilter([np.sqrt(1.0 - rho * rho)], [1.0, -rho], white, axis=1)
    out[:, 0] = white[:, 0]  # start in the stationary distribution
    return out


def observe(
    smap: SynthMap,
    pop: Population,
    sim: SimResult,
    rng: np.random.Generator,
    config: SynthConfig,
    seed: int,
    index: int,
) -> Scenario:
    """Build the scenario the SDC would have logged."""
    scfg, sel = config.sensor, config.selection
    agents = pop.agents
    steps, cur, warm = config.num_steps, config.current_index, config.behavior.warmup_steps
    xy, heading = sim.xy, sim.heading
    sdc = agents.sdc

    # ----- which tracks are seen when ---------------------------------------------------------
    dist = np.hypot(*(xy - xy[sdc][None]).transpose(2, 0, 1))
    visible = dist < agents.sensor_range[:, None]
    n = xy.shape[0]
    n_drop = np.minimum(rng.poisson(scfg.dropouts_per_track, n), _MAX_DROPOUTS)
    starts = rng.integers(0, steps, (n, _MAX_DROPOUTS))
    lengths = rng.geometric(1.0 / max(scfg.dropout_steps, 1.0), (n, _MAX_DROPOUTS))
    t = np.arange(steps)
    active = np.arange(_MAX_DROPOUTS)[None, :] < n_drop[:, None]
    occluded = (active[..., None] & (t >= starts[..., None]) & (t < (starts + lengths)[..., None])).any(
        axis=1
    )
    visible &= ~occluded
    visible[sdc] = True
    seen = np.flatnonzero(visible.any(axis=1))
    if seen.size > config.traffic.max_agents:
        closest = np.argsort(np.where(visible[seen], dist[seen], np.inf).min(axis=1), kind="stable")
        seen = np.sort(seen[closest[: config.traffic.max_agents]])
        if sdc not in seen:
            seen[-1] = sdc
            seen = np.sort(seen)
    rows = seen
    valid = visible[rows]
    obj = agents.obj_type[rows]
    xy = xy[rows]
    heading = heading[rows]
    na = rows.shape[0]

    # ----- tracker noise ----------------------------------------------------------------------
    step_len = np.hypot(*np.diff(xy, axis=1).transpose(2, 0, 1))
    clean_speed = np.concatenate([step_len[:, :1], step_len], axis=1) / STEP_SECONDS
    # Trackers freeze parked cars but keep jittering pedestrians (WOMD standing pedestrians
    # show speeds of a few tenths of m/s).
    floor = np.where(obj == PEDESTRIAN, _PEDESTRIAN_NOISE_FLOOR, np.where(obj == CYCLIST, 0.3, 0.0))
    scale = np.maximum(np.minimum(np.maximum(clean_speed / _FULL_NOISE_SPEED, 0.0), 1.0), floor[:, None])
    vru = obj != VEHICLE
    type_scale = np.where(vru, scfg.pedestrian_noise_scale, 1.0)[:, None, None]
    white = (
        rng.normal(0.0, scfg.position_noise_m, (na, steps, 2))
        if scfg.position_noise_m > 0
        else np.zeros((na, steps, 2))
    )
    drift = np.stack([_ar1(rng, (na, steps), _DRIFT_RHO, scfg.position_drift_m) for _ in range(2)], axis=-1)
    xy_obs = xy + scale[..., None] * type_scale * (white + drift)
    h_sigma = np.where(
        obj == PEDESTRIAN,
        scfg.pedestrian_heading_noise_rad,
        np.where(obj == CYCLIST, 3.0 * scfg.heading_noise_rad, scfg.heading_noise_rad),
    )
    h_noise = _ar1(rng, (na, steps), _HEADING_RHO, 1.0) * h_sigma[:, None]
    h_scale = scale
    heading_obs = wrap_angle(heading + h_scale * h_noise)

    # Velocity: backward difference of reported positions; forward at the first valid step.
    vel = np.zeros((na, steps, 2))
    back = np.zeros((na, steps), dtype=bool)
    back[:, 1:] = valid[:, 1:] & valid[:, :-1]
    diff = np.zeros((na, steps, 2))
    diff[:, 1:] = (xy_obs[:, 1:] - xy_obs[:, :-1]) / STEP_SECONDS
    fwd = np.zeros((na, steps), dtype=bool)
    fwd[:, :-1] = valid[:, :-1] & valid[:, 1:] & ~back[:, :-1]
    vel[back] = diff[back]
    fwd_val = np.zeros((na, steps, 2))
    fwd_val[:, :-1] = diff[:, 1:]
    vel[fwd] = fwd_val[fwd]

    base_size = np.stack([agents.length[rows], agents.width[rows], agents.height[rows]], axis=-1)
    size = (
        base_size[:, None, :] + rng.normal(0.0, scfg.size_noise_m, (na, steps, 3)) * scale[..., None]
        if scfg.size_noise_m > 0
        else np.broadcast_to(base_size[:, None, :], (na, steps, 3)).copy()
    )
    size = np.maximum(size, 0.2)

    # ----- global frame -----------------------------------------------------------------------
    c, s = np.cos(smap.rotation), np.sin(smap.rotation)
    position = np.zeros((na, steps, 3))
    position[..., :2] = smap.to_global(xy_obs)
    position[..., 2] = smap.ground_z(xy_obs) + 0.5 * size[..., 2]
    velocity = np.stack([c * vel[..., 0] - s * vel[..., 1], s * vel[..., 0] + c * vel[..., 1]], axis=-1)
    heading_g = wrap_angle(heading_obs + smap.rotation)
    mask = valid[..., None]
    position = np.where(mask, position, 0.0)
    velocity = np.where(mask, velocity, 0.0)
    size = np.where(mask, size, 0.0)
    heading_g = np.where(valid, heading_g, 0.0)

    # ----- ids and order ----------------------------------------------------------------------
    order = rng.permutation(na)
    ids = np.sort(rng.choice(np.arange(1, 4096), size=na, replace=False))[rng.permutation(na)]
    sim_row = rows[order]  # simulated agent of each output track
    tracks = Tracks(
        ids=np.array([str(i) for i in ids]).astype(str),
        object_types=np.array([TYPE_NAMES[int(k)] for k in obj[order]]).astype(str),
        position=position[order],
        heading=heading_g[order],
        velocity=velocity[order],
        size=size[order],
        valid=valid[order],
    )
    row_of_sim = {int(r): k for k, r in enumerate(sim_row)}
    sdc_index = row_of_sim[int(sdc)]

    # ----- traffic lights -----------------------------------------------------------------------
    ids_by_kind = smap.feature_ids()
    features = smap.to_features(ids_by_kind)
    lane_ids = ids_by_kind["lane"]
    lights = []
    unknown = rng.random(len(smap.signals)) < scfg.signal_unknown_prob
    flicker = rng.random((len(smap.signals), steps)) < scfg.signal_flicker_prob
    for k, sig in enumerate(smap.signals):
        states = sig.raw[warm : warm + steps].astype(object)
        states[flicker[k]] = "LANE_STATE_UNKNOWN"
        if unknown[k]:
            states[:] = "LANE_STATE_UNKNOWN"
        stop = smap.to_global3(sig.stop_point[None])[0]
        lights.append(TrafficLight(lane_id=lane_ids[sig.lane], stop_point=stop, states=states.astype(str)))

    # ----- events, focal tracks, objects of interest -----------------------------------------------
    events = _events(pop, sim, row_of_sim, tracks.ids, warm, steps)
    event_rows = {k for ev in events for k in ev["track_rows"]}
    for ev in events:
        del ev["track_rows"]
    moving, pair_dist, pair_dh = _motion(tracks, cur)
    ttp, difficulty = _tracks_to_predict(tracks, cur, sel, event_rows, moving, pair_dist, rng)
    ooi = _objects_of_interest(tracks, moving, pair_dist, pair_dh, sel)
    extra: dict[str, Any] = {
        "source_file": f"longcomp-synth/seed={seed}/index={index}",
        "synth_seed": int(seed),
        "synth_index": int(index),
        "synth_layout": smap.layout,
        "synth_controls": [j.control for j in smap.junctions],
        "synth_events": events,
    }
    return Scenario(
        scenario_id=scenario_id_for(seed, index),
        dataset=SYNTH_DATASET,
        version=config.version,
        timestamps=np.arange(steps, dtype=np.float64) * STEP_SECONDS,
        current_time_index=cur,
        tracks=tracks,
        map=features,
        traffic_lights=tuple(lights),
        sdc_index=sdc_index,
        tracks_to_predict=ttp,
        tracks_to_predict_difficulty=difficulty,
        objects_of_interest=ooi,
        extra_metadata=extra,
    )


def _events(
    pop: Population, sim: SimResult, row_of_sim: dict[int, int], ids: np.ndarray, warm: int, steps: int
) -> list[dict[str, Any]]:
    """Planted events whose agents are observed, with steps in the recorded window (-1: outside)."""
    out = []
    for ev in pop.agents.events:
        rows = [row_of_sim[a] for a in ev.agents if a in row_of_sim]
        if len(rows) != len(ev.agents):
            continue
        a = ev.agents[0]
        start, end = ev.start, ev.end
        if ev.kind == "cut_in":
            start = int(sim.lc_step[a])
            end = start + int(round(sim.lc_duration[a] / STEP_SECONDS)) if start >= 0 else -1
        elif ev.kind == "queue_braking":
            start = int(sim.alert_step[a])
            end = start + 40 if start >= 0 else -1
        elif ev.kind in ("red_light_running", "near_conflict", "fast_turn"):
            hit = sim.cross_step[a][sim.cross_step[a] >= 0]
            if ev.kind == "red_light_running":
                hit = sim.cross_step[a][(sim.cross_step[a] >= 0) & (sim.cross_code[a] == 1)]
            start = int(hit[0]) if hit.size else -1
            end = start + 30 if start >= 0 else -1
        elif ev.kind == "stop_sign_running":
            hit = sim.cross_step[a][(sim.cross_step[a] >= 0) & ~sim.stopped_before[a]]
            start = int(hit[0]) if hit.size else -1
            end = start + 20 if start >= 0 else -1
        elif ev.kind in ("u_turn", "jaywalking"):
            # U-turns: the steps off the lane graph; jaywalking: the steps on the roadway.
            if ev.kind == "u_turn":
                during = sim.off_lane[a]
            else:
                lo, hi = ev.s_range if ev.s_range is not None else (np.inf, -np.inf)
                during = (sim.s[a] >= lo) & (sim.s[a] <= hi)
            on = np.flatnonzero(during)
            start = int(on[0]) + warm if on.size else -1
            end = int(on[-1]) + warm if on.size else -1
        # Clip to the recorded window; an event entirely outside it keeps -1 steps.
        if start < 0 or end < warm or start >= warm + steps:
            rel_start = rel_end = -1
        else:
            rel_start = max(start - warm, 0)
            rel_end = min(max(end, start) - warm, steps - 1)
        out.append(
            {
                "type": ev.kind,
                "track_ids": [str(ids[r]) for r in rows],
                "start_step": int(rel_start),
                "end_step": int(rel_end),
                "track_rows": rows,
            }
        )
    return out


def _motion(tracks: Tracks, cur: int) -> tuple[np.ndarray, Float64Array, Float64Array]:
    """Motion and closest approaches of the tracks after the current step.

    (A,) whether each track moves more than ``_MOVING_DISPLACEMENT_M`` from its current position, (A, A) the
    smallest distance of each track to each moving track from now on, and (A, A) their absolute heading
    difference at that closest approach (rad).

    Columns of tracks that do not move hold ``inf`` distances and zero heading differences:
    only moving partners count.
    """
    valid = tracks.valid
    xy = tracks.position[..., :2]
    rel = xy - xy[:, cur][:, None]
    disp = np.where(valid, np.sqrt((rel * rel).sum(axis=-1)), 0.0).max(axis=1)
    moving = disp > _MOVING_DISPLACEMENT_M
    n = valid.shape[0]
    d = np.full((n, n), np.inf)
    dh = np.zeros((n, n))
    cols = np.flatnonzero(moving)
    if cols.size:
        steps = np.arange(cur, xy.shape[1], _OOI_SAMPLE_STEPS)
        p = xy[:, steps]
        ok = valid[:, steps]
        q, ok_q = p[cols], ok[cols]
        dx = p[:, None, :, 0] - q[None, :, :, 0]
        dy = p[:, None, :, 1] - q[None, :, :, 1]
        dist = np.where(ok[:, None, :] & ok_q[None, :, :], np.sqrt(dx * dx + dy * dy), np.inf)
        at = np.argmin(dist, axis=2)
        d[:, cols] = np.take_along_axis(dist, at[..., None], axis=2)[..., 0]
        h = tracks.heading[:, steps]
        rows = np.arange(n)[:, None]
        dh[:, cols] = np.abs(wrap_angle(h[rows, at] - h[cols[None, :], at]))
    np.fill_diagonal(d, np.inf)
    return moving, d, dh


def _tracks_to_predict(
    tracks: Tracks,
    cur: int,
    sel: SelectionConfig,
    event_rows: set[int],
    moving: np.ndarray,
    pair_dist: Float64Array,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``max_tracks_to_predict`` focal rows, chosen the WOMD way.

    Candidates are pedestrians, cyclists and vehicles valid at the current step with enough
    valid history and future. They are drawn without replacement (Gumbel top-k) with weights
    favouring moving agents, agents near another moving agent, vulnerable road users, agents
    named by a long-tail event and (v2) agents whose future a constant-velocity forecast misses.
    """
    valid = tracks.valid
    focal_type = np.isin(tracks.object_types, ("VEHICLE", "PEDESTRIAN", "CYCLIST"))
    cand = (
        focal_type
        & valid[:, cur]
        & (valid[:, : cur + 1].sum(axis=1) >= sel.min_history_valid)
        & (valid[:, cur + 1 :].sum(axis=1) >= sel.min_future_valid)
    )
    interacting = pair_dist.min(axis=1) < sel.interaction_radius_m
    weight = np.ones(valid.shape[0])
    weight *= np.where(moving, sel.moving_weight, 1.0)
    weight *= np.where(interacting, sel.interacting_weight, 1.0)
    weight *= np.where(tracks.object_types != "VEHICLE", sel.vulnerable_weight, 1.0)
    weight *= np.where(np.isin(np.arange(valid.shape[0]), list(event_rows)), sel.event_weight, 1.0)
    if sel.manoeuvre_weight > 0:
        miss = _constant_velocity_miss(tracks, np.arange(valid.shape[0]), cur)
        weight *= 1.0 + sel.manoeuvre_weight * np.minimum(miss / sel.manoeuvre_scale_m, 1.0)
    gumbel = -np.log(-np.log(rng.uniform(1e-12, 1.0, valid.shape[0])))
    key = np.where(cand, np.log(weight) + gumbel, -np.inf)
    k = min(sel.max_tracks_to_predict, int(cand.sum()))
    chosen = np.sort(np.argsort(-key, kind="stable")[:k]).astype(np.int64)
    # WOMD-like difficulty level: 2 when a constant-velocity forecast misses the last valid
    # future position by more than _DIFFICULT_CV_ERROR_M, else 1.
    err = _constant_velocity_miss(tracks, chosen, cur)
    difficulty = np.where(err > _DIFFICULT_CV_ERROR_M, 2, 1).astype(np.int64)
    return chosen, difficulty


def _constant_velocity_miss(tracks: Tracks, rows: np.ndarray, cur: int) -> Float64Array:
    """(k,) miss of a constant-velocity forecast from the current step, metres.

    Measured at the last valid position of each track in ``rows``.
    """
    valid = tracks.valid
    xy = tracks.position[rows, :, :2]
    # A track without a valid step (its miss is never used) is measured at the last step.
    last = last_valid_index(valid[rows], missing=valid.shape[1] - 1)
    horizon = (last - cur) * STEP_SECONDS
    guess = xy[:, cur] + tracks.velocity[rows, cur] * horizon[:, None]
    miss = guess - xy[np.arange(rows.shape[0]), last]
    return np.sqrt((miss * miss).sum(axis=-1))


def _objects_of_interest(
    tracks: Tracks, moving: np.ndarray, pair_dist: Float64Array, pair_dh: Float64Array, sel: SelectionConfig
) -> tuple[str, ...]:
    """An interacting pair (as WOMD names one).

    The two moving tracks that come closest, within a quarter of the interaction radius, while heading in
    clearly different directions (crossing, merging, turning across; followers in a queue do not count).

    Empty when there is none.
    """
    d = np.where(moving[:, None] & (pair_dh > _INTERACTION_HEADING_RAD), pair_dist, np.inf)
    if not np.isfinite(d).any():
        return ()
    a, b = np.unravel_index(int(np.argmin(d)), d.shape)
    if d[a, b] >= _INTERACTION_SHARE * sel.interaction_radius_m:
        return ()
    return tuple(sorted((str(tracks.ids[a]), str(tracks.ids[b]))))
