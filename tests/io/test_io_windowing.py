"""Cutting long logs into 91-step windows."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from io_test_scenarios import full_scenario, make_tracks

from longcomp_bench.errors import ConfigError
from longcomp_bench.io import (
    Scenario,
    TrafficLight,
    assert_scenarios_equal,
    derive_tracks_to_predict,
    read_database,
    validate_scenario,
    window_scenario,
    window_starts,
    write_database,
)
from longcomp_bench.io.scenarionet import CURRENT_INDEX_FLAG_KEY, SD_TRACKS_KEY
from longcomp_bench.io.windowing import WINDOW_KEY


def long_log(steps: int = 199) -> Scenario:
    """A 20 s log: track i valid from step i; track "late" only in the last 30 steps."""
    base = full_scenario(num_steps=steps, scenario_id="log1")
    tr = base.tracks
    late_valid = np.zeros((1, steps), dtype=bool)
    late_valid[0, steps - 30 :] = True
    tracks = replace(
        tr,
        ids=np.append(tr.ids, "late"),
        object_types=np.append(tr.object_types, "VEHICLE"),
        position=np.concatenate([tr.position, tr.position[:1]]),
        heading=np.concatenate([tr.heading, tr.heading[:1]]),
        velocity=np.concatenate([tr.velocity, tr.velocity[:1]]),
        size=np.concatenate([tr.size, tr.size[:1]]),
        valid=np.concatenate([tr.valid, late_valid]),
    )
    lights = (
        TrafficLight("200", np.zeros(3), np.array(["LANE_STATE_GO"] * 100 + [""] * (steps - 100))),
        TrafficLight("201", np.ones(3), np.array([""] * 150 + ["LANE_STATE_STOP"] * (steps - 150))),
    )
    return replace(
        base,
        tracks=tracks,
        traffic_lights=lights,
        current_time_index=0,
        extra_metadata={**base.extra_metadata, CURRENT_INDEX_FLAG_KEY: "default_1s_history"},
    )


def test_window_starts():
    assert window_starts(199) == [0, 91]
    assert window_starts(199, stride=10) == list(range(0, 109, 10))
    assert window_starts(91) == [0] and window_starts(90) == []
    with pytest.raises(ConfigError):
        window_starts(199, stride=0)


def test_windows_slice_everything():
    log = long_log()
    windows = window_scenario(log, stride=54)
    assert [w.scenario_id for w in windows] == ["log1_w000", "log1_w054", "log1_w108"]
    for w, start in zip(windows, (0, 54, 108)):
        validate_scenario(w)
        assert w.num_steps == 91 and w.current_time_index == 10 and w.num_future_steps == 80
        np.testing.assert_allclose(w.timestamps, log.timestamps[start : start + 91] - log.timestamps[start])
        assert w.extra_metadata[WINDOW_KEY] == {
            "source_id": "log1",
            "start": start,
            "source_num_steps": 199,
            "time_offset_s": float(log.timestamps[start]),
            "tracks_to_predict": "source",
        }
        assert CURRENT_INDEX_FLAG_KEY not in w.extra_metadata
        for row, track_id in enumerate(w.tracks.ids.tolist()):
            src = log.tracks.index_of(track_id)
            np.testing.assert_array_equal(
                w.tracks.position[row], log.tracks.position[src, start : start + 91]
            )
            np.testing.assert_array_equal(w.tracks.valid[row], log.tracks.valid[src, start : start + 91])
        assert w.map is log.map
        assert w.tracks.ids[w.sdc_index] == "ego"
        steering = w.extra_metadata[SD_TRACKS_KEY]["7"]["state"]["steering"]
        np.testing.assert_array_equal(
            steering, log.extra_metadata[SD_TRACKS_KEY]["7"]["state"]["steering"][start : start + 91]
        )
    # "late" is valid only in steps 169..198: absent from the first two windows.
    assert "late" not in windows[0].tracks.ids and "late" in windows[2].tracks.ids
    # Lights without any state in a window are dropped; the others are sliced.
    assert [light.lane_id for light in windows[0].traffic_lights] == ["200"]
    assert [light.lane_id for light in windows[2].traffic_lights] == ["201"]
    np.testing.assert_array_equal(windows[1].traffic_lights[0].states, log.traffic_lights[0].states[54:145])


def test_tracks_to_predict_kept_when_usable():
    log = long_log()
    (window,) = window_scenario(log, stride=500)
    # Source rows 0 ("101") and 1 ("7") are valid at step 10 and after: kept with difficulty.
    assert window.tracks.ids[window.tracks_to_predict].tolist() == ["101", "7"]
    assert window.tracks_to_predict_difficulty.tolist() == [2, 0]


def test_tracks_to_predict_dropped_when_unusable_and_derived_when_none():
    log = long_log()
    valid = log.tracks.valid.copy()
    valid[0, :] = False
    valid[0, 150:] = True  # "101" not observed at the first window's current step
    log = replace(
        log,
        tracks=replace(log.tracks, valid=valid),
        tracks_to_predict=np.array([0], dtype=np.int64),
        tracks_to_predict_difficulty=np.array([1], dtype=np.int64),
    )
    first = window_scenario(log)[0]
    assert first.extra_metadata[WINDOW_KEY]["tracks_to_predict"] == "derived"
    chosen = first.tracks.ids[first.tracks_to_predict].tolist()
    # Candidates: focal types valid at step 10 and at every later step: "7" (pedestrian), "ego"
    # (cyclist); "0042" is UNSET and "101" is not valid at step 10. "ego" is an object of interest.
    assert chosen == ["ego", "7"]
    assert first.tracks_to_predict_difficulty.tolist() == [0, 0]


def test_derive_orders_by_interest_then_distance():
    steps = 20
    tracks = make_tracks(steps, ["a", "b", "c", "d"], ["VEHICLE"] * 4)
    tracks = replace(tracks, valid=np.ones((4, steps), dtype=bool))
    speeds = np.array([1.0, 3.0, 2.0, 0.0])
    xy = speeds[:, None] * np.arange(steps)[None, :]
    position = np.stack([xy, np.zeros_like(xy), np.zeros_like(xy)], axis=-1)
    tracks = replace(tracks, position=position)
    scenario = Scenario("d", "waymo", np.arange(steps) * 0.1, 5, tracks=tracks, objects_of_interest=("d",))
    rows = derive_tracks_to_predict(scenario)
    assert tracks.ids[rows].tolist() == ["d", "b", "c", "a"]
    assert derive_tracks_to_predict(scenario, max_tracks=2).tolist() == rows[:2].tolist()


def test_short_scenarios_pass_through():
    short = full_scenario(num_steps=81)
    assert window_scenario(short) == [short]
    exact = full_scenario(num_steps=91)
    assert window_scenario(exact)[0] is exact


def test_bad_configuration():
    with pytest.raises(ConfigError):
        window_scenario(long_log(), history=0)
    with pytest.raises(ConfigError):
        window_scenario(long_log(), history=92)


def test_windows_write_and_read_back(tmp_path: Path):
    windows = window_scenario(long_log(), stride=30)
    db = read_database(write_database(windows, tmp_path / "w", progress=False))
    assert db.scenario_ids == [w.scenario_id for w in windows]
    for w, back in zip(windows, db):
        assert_scenarios_equal(w, back)


def test_real_overpass_log_windows(tmp_path: Path):
    db = read_database(shared_path("scenarionet", "overpass"))
    log = db[0]
    windows = window_scenario(log)
    assert [w.scenario_id for w in windows] == ["eb4b91b10ca94ff2_w000", "eb4b91b10ca94ff2_w091"]
    for w, start in zip(windows, (0, 91)):
        validate_scenario(w)
        assert w.num_steps == 91 and w.current_time_index == 10
        assert 0 < w.tracks_to_predict.size <= 8  # the 20 s log has none: derived
        assert w.tracks.valid[w.tracks_to_predict, 10].all()
        # Every kept track is valid somewhere in the window; every dropped one nowhere.
        kept = set(w.tracks.ids.tolist())
        for row, track_id in enumerate(log.tracks.ids.tolist()):
            in_window = log.tracks.valid[row, start : start + 91].any()
            assert (track_id in kept) == bool(in_window or row == log.sdc_index)
        assert w.tracks.ids[w.sdc_index] == "51"
        assert all(len(light.states) == 91 for light in w.traffic_lights)
    out = read_database(write_database(windows, tmp_path / "w", progress=False))
    for w, back in zip(windows, out):
        assert_scenarios_equal(w, back)
