"""Long-tail events: each can be forced through its rate and shows up in the motion it claims."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as PolygonPath
from scipy.spatial import cKDTree
from synth_helpers import scenarios, wrap

from longcomp_bench.io.scenario import MPH_TO_MPS, Scenario
from longcomp_bench.synth import EVENT_TYPES, SynthConfig

JUNCTIONS = (0.5, 0.3, 0.2, 0.0, 0.0)  # layout weights: intersections and corridors only


def planted(
    kind: str, n: int = 16, layouts: tuple[float, ...] | None = None
) -> list[tuple[Scenario, dict, int]]:
    """(scenario, event, track row) of every observed event of ``kind`` in forced-rate scenarios."""
    out = []
    for s in scenarios(n, noise=False, events=((kind, 1.0),), layouts=layouts):
        for ev in s.extra_metadata["synth_events"]:
            if ev["type"] == kind and ev["start_step"] >= 0:
                assert 0 <= ev["start_step"] <= ev["end_step"] < s.num_steps
                out.append((s, ev, s.tracks.index_of(ev["track_ids"][0])))
    return out


def speed_of(s: Scenario, row: int) -> np.ndarray:
    return np.linalg.norm(s.tracks.velocity[row], axis=-1)


def test_events_are_rare_by_default() -> None:
    counts = {kind: 0 for kind in EVENT_TYPES}
    base = scenarios(24)
    for s in base:
        for ev in s.extra_metadata["synth_events"]:
            counts[ev["type"]] += 1
            assert set(ev) == {"type", "track_ids", "start_step", "end_step"}
            assert all(t in set(s.tracks.ids) for t in ev["track_ids"])
    assert sum(counts.values()) < 2 * len(base)
    assert SynthConfig().with_events(cut_in=0.0).events.cut_in == 0.0


def test_speeding() -> None:
    hits = planted("speeding")
    assert hits
    fast = 0
    for s, _, row in hits:
        tree = cKDTree(np.concatenate([lane.polyline[:, :2] for lane in s.map.lanes]))
        limits = np.concatenate([np.full(len(lane.polyline), lane.speed_limit_mph) for lane in s.map.lanes])
        valid = s.tracks.valid[row]
        _, nearest = tree.query(s.tracks.position[row, valid, :2])
        ratio = speed_of(s, row)[valid] / (limits[nearest] * MPH_TO_MPS)
        fast += int(ratio.max() > 1.15)
    assert fast >= 0.5 * len(hits), f"only {fast} of {len(hits)} speeders exceed the limit by 15 %"


def test_hard_braking_is_observed() -> None:
    hits = planted("hard_braking")
    assert hits
    assert any(
        np.diff(speed_of(s, row))[ev["start_step"] : ev["end_step"]].min() / 0.1 < -5.0 for s, ev, row in hits
    )


def test_u_turns_reverse_the_heading() -> None:
    hits = planted("u_turn", 24, layouts=(0.0, 0.0, 0.0, 1.0, 0.0))
    assert hits
    turned = 0
    for s, _, row in hits:
        h = s.tracks.heading[row][s.tracks.valid[row]]
        turned += int(np.abs(wrap(h - h[0])).max() > np.radians(150))
    assert turned >= 1


def test_cut_in_changes_lane_quickly() -> None:
    hits = planted("cut_in", 24)
    assert hits
    checked = 0
    for s, ev, row in hits:
        assert ev["end_step"] - ev["start_step"] <= 80
        valid = s.tracks.valid[row]
        a, b = max(ev["start_step"] - 1, 0), min(ev["end_step"] + 1, s.num_steps - 1)
        if not (valid[a] and valid[b]):
            continue
        # Afterwards the vehicle is about a lane width away from the lane it started in (and
        # that lane's successors), wherever the road bends.
        lanes = s.map.lanes
        by_id = s.map.lane_by_id()
        pts = np.concatenate([lane.polyline[:, :2] for lane in lanes])
        owner = np.repeat(np.arange(len(lanes)), [len(lane.polyline) for lane in lanes])
        start_lane = lanes[int(owner[cKDTree(pts).query(s.tracks.position[row, a, :2])[1]])]
        chain, frontier = [start_lane], [start_lane]
        for _ in range(4):
            frontier = [by_id[x] for lane in frontier for x in lane.exit_lanes]
            chain += frontier
        ahead = np.concatenate([lane.polyline[:, :2] for lane in chain])
        checked += 1
        assert cKDTree(ahead).query(s.tracks.position[row, b, :2])[0] > 2.0
    assert checked


def test_red_light_runners_cross_on_red() -> None:
    hits = planted("red_light_running", 32, layouts=JUNCTIONS)
    assert hits
    checked = 0
    for s, ev, row in hits:
        t = ev["start_step"]
        if not s.tracks.valid[row, t]:
            continue
        checked += 1
        p = s.tracks.position[row, t, :2]
        stop = np.array([light.stop_point[:2] for light in s.traffic_lights])
        k = int(np.argmin(np.linalg.norm(stop - p, axis=1)))
        assert np.linalg.norm(stop[k] - p) < 10.0
        states = {
            light.states[t]
            for light in s.traffic_lights
            if np.linalg.norm(light.stop_point[:2] - stop[k]) < 0.5
        }
        assert states & {"LANE_STATE_STOP", "LANE_STATE_ARROW_STOP"}
    assert checked


def test_stop_sign_runners_do_not_stop() -> None:
    hits = planted("stop_sign_running", 32, layouts=JUNCTIONS)
    assert hits
    checked = 0
    for s, ev, row in hits:
        t = ev["start_step"]
        if not s.tracks.valid[row, t]:
            continue
        checked += 1
        signs = np.array([sign.position[:2] for sign in s.map.stop_signs])
        assert np.linalg.norm(signs - s.tracks.position[row, t, :2], axis=1).min() < 20.0
        window = slice(max(t - 30, 0), t + 1)
        seen = s.tracks.valid[row, window]
        assert speed_of(s, row)[window][seen].min() > 0.5
    assert checked


def test_near_conflicts_are_planted_at_junctions() -> None:
    hits = planted("near_conflict", 32, layouts=JUNCTIONS)
    assert hits
    checked = 0
    for s, ev, row in hits:
        assert s.tracks.object_types[row] == "VEHICLE"
        t = ev["start_step"]
        if not s.tracks.valid[row, t]:
            continue
        # The event starts as the yielding vehicle enters the junction (a connector's start).
        entries = np.array([lane.polyline[0, :2] for lane in s.map.lanes if lane.interpolating])
        assert np.linalg.norm(entries - s.tracks.position[row, t, :2], axis=1).min() < 8.0
        checked += 1
    assert checked


def inside_any(polygons: list[np.ndarray], xy: np.ndarray) -> np.ndarray:
    out = np.zeros(xy.shape[0], dtype=bool)
    for poly in polygons:
        out |= PolygonPath(poly[:, :2]).contains_points(xy)
    return out


@pytest.mark.parametrize("kind", ["jaywalking", "erratic_pedestrian"])
def test_pedestrian_events(kind: str) -> None:
    hits = planted(kind, 24, layouts=(0.3, 0.3, 0.2, 0.2, 0.0))
    assert hits
    shown = 0
    for s, ev, row in hits:
        assert s.tracks.object_types[row] == "PEDESTRIAN"
        steps = np.arange(s.num_steps)
        valid = s.tracks.valid[row] & (steps >= ev["start_step"]) & (steps <= ev["end_step"])
        if valid.sum() < 20:
            continue  # mostly outside the SDC's view
        xy = s.tracks.position[row, valid, :2]
        if kind == "jaywalking":
            # On a lane, outside every crosswalk, at some observed step.
            lanes = [lane for lane in s.map.lanes if not lane.interpolating]
            tree = cKDTree(np.concatenate([lane.polyline[:, :2] for lane in lanes]))
            on_road = tree.query(xy)[0] < 1.5
            shown += int((on_road & ~inside_any([c.polygon for c in s.map.crosswalks], xy)).any())
        else:
            h = s.tracks.heading[row][valid]
            shown += int(np.abs(wrap(h[10:] - h[:-10])).max() > 1.0)
    assert shown >= 1, f"no observed {kind} shows its behaviour"


# ----- generator v2 manoeuvres ------------------------------------------------------------------
def planted_v2(
    kind: str, n: int = 16, layouts: tuple[float, ...] | None = None
) -> list[tuple[Scenario, dict, int]]:
    """(scenario, event, track row) of every v2 manoeuvre of ``kind`` observed at its start step,
    in noise-free v2 scenarios with that manoeuvre forced."""
    out = []
    for s in scenarios(n, noise=False, events=((kind, 1.0),), layouts=layouts, generator="v2"):
        for ev in s.extra_metadata["synth_events"]:
            row = s.tracks.index_of(ev["track_ids"][0])
            if ev["type"] == kind and ev["start_step"] >= 0 and s.tracks.valid[row, ev["start_step"]]:
                assert 0 <= ev["start_step"] <= ev["end_step"] < s.num_steps
                out.append((s, ev, row))
    return out


def window_accel(s: Scenario, ev: dict, row: int) -> np.ndarray:
    """dv/dt (m/s^2) over the event's steps, where both ends are valid."""
    speed = speed_of(s, row)
    ok = s.tracks.valid[row, 1:] & s.tracks.valid[row, :-1]
    window = slice(max(ev["start_step"] - 1, 0), ev["end_step"] + 1)
    return (np.diff(speed) / 0.1)[window][ok[window]]


def test_v2_hard_brakes_fall_inside_the_prediction_horizon() -> None:
    hits = planted_v2("hard_braking")
    assert len(hits) >= 10
    cur = hits[0][0].current_time_index
    lo, hi = SynthConfig.preset("v2").events.event_window_s
    assert all(cur + round(lo * 10) <= ev["start_step"] <= cur + round(hi * 10) for _, ev, _ in hits)
    strong = sum(int(window_accel(s, ev, row).min(initial=0.0) < -5.0) for s, ev, row in hits)
    assert strong >= 0.7 * len(hits)


def test_queue_braking_is_late_and_hard() -> None:
    hits = planted_v2("queue_braking", n=24)
    assert len(hits) >= 4
    late = 0
    for s, ev, row in hits:
        at_alert = speed_of(s, row)[ev["start_step"]]
        late += int(at_alert > 10.0 and window_accel(s, ev, row).min(initial=0.0) < -5.0)
    assert late >= 0.6 * len(hits), f"{late} of {len(hits)} late brakers brake hard from speed"


def test_launches_pull_away_hard_from_a_stop() -> None:
    hits = planted_v2("launch")
    assert len(hits) >= 8
    launched = 0
    for s, ev, row in hits:
        speed = speed_of(s, row)
        assert speed[max(ev["start_step"] - 1, 0)] < 1.0, "a launcher waits until its launch step"
        launched += int(
            window_accel(s, ev, row).max(initial=0.0) > 3.0 and speed[ev["start_step"] :].max() > 8.0
        )
    assert launched >= 0.5 * len(hits), f"{launched} of {len(hits)} launchers pulled away hard"


def peak_lateral_accel(s: Scenario, row: int, a: int, b: int) -> float:
    """Largest |yaw rate| x speed (m/s^2) of a track between steps ``a`` and ``b``."""
    valid, speed = s.tracks.valid[row], speed_of(s, row)
    ok = (valid[1:] & valid[:-1])[a:b]
    lateral = (np.abs(wrap(np.diff(s.tracks.heading[row]))) / 0.1 * speed[1:])[a:b]
    return float(lateral[ok].max(initial=0.0))


def test_fast_turns_turn_at_speed() -> None:
    hits = planted_v2("fast_turn", n=48, layouts=JUNCTIONS)
    assert len(hits) >= 4
    fast = 0
    for s, ev, row in hits:
        a, b = max(ev["start_step"] - 10, 0), min(ev["start_step"] + 30, s.num_steps - 1)
        steps = np.flatnonzero(s.tracks.valid[row, a : b + 1]) + a
        turned = abs(wrap(s.tracks.heading[row, steps[-1]] - s.tracks.heading[row, steps[0]])) > np.radians(
            30
        )
        # Ordinary drivers corner at up to about 2-2.5 m/s^2 (99th percentile of v1 vehicles).
        fast += int(turned and peak_lateral_accel(s, row, a, b) > 3.5)
    assert fast >= 0.6 * len(hits), f"{fast} of {len(hits)} fast turners cornered hard"


def test_fast_cyclists_ride_fast() -> None:
    hits = planted_v2("fast_cyclist")
    assert len(hits) >= 4
    assert all(s.tracks.object_types[row] == "CYCLIST" for s, _, row in hits)
    fast = sum(int(speed_of(s, row)[s.tracks.valid[row]].max() > 7.5) for s, _, row in hits)
    assert fast >= 0.6 * len(hits)
    assert max(speed_of(s, row)[s.tracks.valid[row]].max() for s, _, row in hits) < 12.0
