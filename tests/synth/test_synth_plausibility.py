"""Physical plausibility of generated motion: bounded acceleration, headings along the motion,
vehicles inside lanes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from synth_helpers import event_rows, scenarios, wrap

from longcomp_bench.io.scenario import Scenario

DT = 0.1


def second_difference_accel(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(A, T-2) |acceleration| from positions over three consecutive valid steps, and that mask."""
    p = s.tracks.position[..., :2]
    v = s.tracks.valid
    ok = v[:, 2:] & v[:, 1:-1] & v[:, :-2]
    acc = np.linalg.norm(p[:, 2:] - 2 * p[:, 1:-1] + p[:, :-2], axis=-1) / DT**2
    return acc, ok


def test_no_teleporting_in_exact_states() -> None:
    # Exact (noise-free) states: |a| < 10 m/s^2 everywhere, except for erratic pedestrians, the
    # only event allowed to move abruptly (hard braking is planted below 10 m/s^2).
    worst = 0.0
    for s in scenarios(32, noise=False):
        acc, ok = second_difference_accel(s)
        flagged = event_rows(s, ("erratic_pedestrian",))
        keep = np.ones(s.tracks.num_tracks, dtype=bool)
        keep[list(flagged)] = False
        values = acc[keep][ok[keep]]
        if values.size:
            worst = max(worst, float(values.max()))
    assert worst < 10.0, f"largest acceleration {worst:.2f} m/s^2"


def test_hard_braking_is_the_flagged_exception_and_stays_under_ten() -> None:
    seen = False
    for s in scenarios(12, noise=False, events=(("hard_braking", 1.0),)):
        for ev in s.extra_metadata["synth_events"]:
            if ev["type"] != "hard_braking" or ev["start_step"] < 0:
                continue
            row = s.tracks.index_of(ev["track_ids"][0])
            speed = np.linalg.norm(s.tracks.velocity[row], axis=-1)
            valid = s.tracks.valid[row]
            a = np.diff(speed) / DT
            window = slice(ev["start_step"] + 1, ev["end_step"])
            ok = (valid[1:] & valid[:-1])[window] & (speed[1:][window] > 0.5)
            if ok.sum() >= 3:
                seen = True
                assert a[window][ok].min() < -5.0, "the planted hard brake shows in the data"
                assert np.abs(a[window][ok]).max() < 10.0
    assert seen


def test_headings_follow_velocity() -> None:
    for noise, limit_deg, share in ((False, 3.0, 0.995), (True, 15.0, 0.99)):
        diffs = []
        for s in scenarios(24, noise=noise):
            tr = s.tracks
            speed = np.linalg.norm(tr.velocity, axis=-1)
            moving = tr.valid & (speed > 3.0) & (tr.object_types != "PEDESTRIAN")[:, None]
            moving[:, 0] = False
            vel_dir = np.arctan2(tr.velocity[..., 1], tr.velocity[..., 0])
            diffs.append(np.abs(wrap(tr.heading - vel_dir))[moving])
        d = np.degrees(np.concatenate(diffs))
        assert d.size > 1000
        assert np.mean(d < limit_deg) > share, (
            f"noise={noise}: {np.quantile(d, 0.99):.1f} deg at the 99th percentile"
        )


def test_moving_vehicles_stay_within_lane_bounds() -> None:
    inside, total = 0, 0
    for s in scenarios(24, noise=False):
        lanes = [lane for lane in s.map.lanes if lane.lane_type != "LANE_BIKE_LANE"]
        pts = np.concatenate([lane.polyline[:, :2] for lane in lanes])
        tree = cKDTree(pts)
        # Points past a dead-end lane are off the mapped area (vehicles leaving the map).
        ends = np.array([lane.polyline[-1, :2] for lane in lanes if not lane.exit_lanes])
        ends = cKDTree(ends) if len(ends) else None
        skip = event_rows(s, ("u_turn",))
        tr = s.tracks
        speed = np.linalg.norm(tr.velocity, axis=-1)
        rows = [r for r in range(tr.num_tracks) if tr.object_types[r] == "VEHICLE" and r not in skip]
        for r in rows:
            mask = tr.valid[r] & (speed[r] > 1.0)
            if not mask.any():
                continue
            xy = tr.position[r, mask, :2]
            dist, _ = tree.query(xy)
            if ends is not None:
                dist_end, _ = ends.query(xy)
                on_map = dist_end > np.maximum(dist, 1.0) + 0.5
                xy, dist = xy[on_map | (dist < 2.6)], dist[on_map | (dist < 2.6)]
            inside += int((dist < 2.6).sum())
            total += dist.size
    assert total > 1000
    assert inside / total > 0.995, (
        f"{total - inside} of {total} moving-vehicle positions are outside every lane"
    )


def test_parked_vehicles_do_not_move_and_pedestrians_walk() -> None:
    for s in scenarios(12):
        tr = s.tracks
        speed = np.linalg.norm(tr.velocity, axis=-1)
        ped = tr.object_types == "PEDESTRIAN"
        if ped.any():
            assert np.quantile(speed[ped][tr.valid[ped]], 0.99) < 4.0
        veh = tr.object_types == "VEHICLE"
        assert np.quantile(speed[veh][tr.valid[veh]], 0.999) < 40.0


@pytest.mark.parametrize("generator", ["v1", "v2"])
def test_motion_stays_physically_bounded(generator: str) -> None:
    # Exact states of both generators, v2's manoeuvres included (hard brakes, late braking into
    # queues, launches, fast turns, U-turns): |a| under 10 m/s^2 (erratic pedestrians aside),
    # vehicles under 40 m/s, and, above 3 m/s, lateral acceleration (yaw rate x speed) under
    # 8 m/s^2 (about the grip of a car's tyres) and yaw rate under 2 rad/s.
    worst = {"accel": 0.0, "speed": 0.0, "lateral": 0.0, "yaw": 0.0}
    for s in scenarios(32, noise=False, generator=generator):
        tr = s.tracks
        acc, ok = second_difference_accel(s)
        keep = np.ones(tr.num_tracks, dtype=bool)
        keep[list(event_rows(s, ("erratic_pedestrian",)))] = False
        if (ok & keep[:, None]).any():
            worst["accel"] = max(worst["accel"], float(acc[ok & keep[:, None]].max()))
        speed = np.linalg.norm(tr.velocity, axis=-1)
        vehicle = tr.object_types == "VEHICLE"
        worst["speed"] = max(worst["speed"], float(speed[vehicle][tr.valid[vehicle]].max()))
        yaw = np.abs(wrap(np.diff(tr.heading, axis=1))) / DT
        fast = tr.valid[:, 1:] & tr.valid[:, :-1] & (speed[:, 1:] > 3.0) & vehicle[:, None]
        if fast.any():
            worst["yaw"] = max(worst["yaw"], float(yaw[fast].max()))
            worst["lateral"] = max(worst["lateral"], float((yaw * speed[:, 1:])[fast].max()))
    assert worst["accel"] < 10.0 and worst["speed"] < 40.0, worst
    assert worst["lateral"] < 8.0 and worst["yaw"] < 2.0, worst
