"""validate_scenario: every documented inconsistency is caught, real data passes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_path
from io_test_scenarios import full_scenario

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io import (
    Lane,
    Polyline,
    TrafficLight,
    read_database,
    scenario_differences,
    validate_scenario,
)


def _tracks(**changes):
    base = full_scenario()
    return replace(base, tracks=replace(base.tracks, **changes))


def _map(**changes):
    base = full_scenario()
    return replace(base, map=replace(base.map, **changes))


def test_full_scenario_is_valid():
    validate_scenario(full_scenario())


def test_nan_at_invalid_steps_is_allowed():
    base = full_scenario()
    position = base.tracks.position.copy()
    position[~base.tracks.valid] = np.nan
    validate_scenario(replace(base, tracks=replace(base.tracks, position=position)))


def _bad_cases():
    base = full_scenario()
    tr = base.tracks
    position_nan = tr.position.copy()
    position_nan[1, 5, 0] = np.nan
    size_negative = tr.size.copy()
    size_negative[0, 2, 1] = -1.0
    lane = base.map.lanes[0]
    return [
        ("empty id", replace(base, scenario_id=""), "scenario_id"),
        ("timestamps order", replace(base, timestamps=base.timestamps[::-1].copy()), "strictly increasing"),
        ("timestamps dtype", replace(base, timestamps=base.timestamps.astype(np.float32)), "float64"),
        ("current index", replace(base, current_time_index=12), "current_time_index"),
        ("duplicate ids", _tracks(ids=np.array(["101", "7", "ego", "7"])), "not unique"),
        ("position dtype", _tracks(position=tr.position.astype(np.float32)), "tracks.position has dtype"),
        ("position shape", _tracks(position=tr.position[:, :, :2].copy()), "tracks.position has shape"),
        ("valid dtype", _tracks(valid=tr.valid.astype(np.float64)), "tracks.valid has dtype"),
        ("non-finite", _tracks(position=position_nan), "track '7' has a non-finite position at valid step 5"),
        ("negative size", _tracks(size=size_negative), "negative box size"),
        ("sdc", replace(base, sdc_index=4), "sdc_index"),
        (
            "t2p range",
            replace(base, tracks_to_predict=np.array([0, 9]), tracks_to_predict_difficulty=np.array([0, 0])),
            "outside",
        ),
        (
            "t2p dup",
            replace(base, tracks_to_predict=np.array([1, 1]), tracks_to_predict_difficulty=np.array([0, 0])),
            "not unique",
        ),
        (
            "t2p difficulty",
            replace(base, tracks_to_predict_difficulty=np.array([0])),
            "tracks_to_predict_difficulty",
        ),
        ("t2p dtype", replace(base, tracks_to_predict=np.array([0, 1], dtype=np.int32)), "int64"),
        ("interest", replace(base, objects_of_interest=("nobody",)), "objects_of_interest"),
        (
            "map id dup",
            _map(road_lines=(*base.map.road_lines, Polyline("200", "UNKNOWN", np.zeros((1, 3))))),
            "'200' is used by both",
        ),
        (
            "polyline 2-D",
            _map(lanes=(replace(lane, polyline=lane.polyline[:, :2].copy()),)),
            "polyline has shape",
        ),
        ("empty lane", _map(lanes=(replace(lane, polyline=np.zeros((0, 3))),)), "at least 1"),
        (
            "lane extra",
            _map(lanes=(Lane("9", "LANE_FREEWAY", np.zeros((1, 3)), extra={"polyline": 1}),)),
            "extra holds keys",
        ),
        ("speed", _map(lanes=(replace(lane, speed_limit_mph=-3.0),)), "speed limit"),
        (
            "light states",
            replace(base, traffic_lights=(TrafficLight("200", np.zeros(3), np.array(["x"])),)),
            "states has shape",
        ),
        ("light dup", replace(base, traffic_lights=(base.traffic_lights[0],) * 2), "appears twice"),
        ("extra reserved", replace(base, extra_metadata={"tracks_to_predict": {}}), "already represents"),
        ("leftover track", replace(base, extra_metadata={"sd_tracks": {"ghost": {}}}), "ghost"),
    ]


@pytest.mark.parametrize(("name", "scenario", "fragment"), _bad_cases(), ids=[c[0] for c in _bad_cases()])
def test_inconsistencies_are_reported(name, scenario, fragment):
    with pytest.raises(ScenarioFormatError) as info:
        validate_scenario(scenario, source="file.pkl")
    assert "file.pkl" in str(info.value)
    assert fragment in str(info.value), str(info.value)


def test_default_source_is_the_scenario_id():
    with pytest.raises(ScenarioFormatError, match="scenario 'full0001'"):
        validate_scenario(replace(full_scenario(), current_time_index=-1))


def test_scenario_differences_finds_each_change():
    base = full_scenario()
    assert scenario_differences(base, full_scenario()) == []
    position = base.tracks.position.copy()
    position[0, 0, 0] += 1e-9
    diffs = scenario_differences(base, replace(base, tracks=replace(base.tracks, position=position)))
    assert len(diffs) == 1 and "tracks.position" in diffs[0]
    diffs = scenario_differences(base, replace(base, extra_metadata={**base.extra_metadata, "new": 1}))
    assert len(diffs) == 1 and "extra_metadata" in diffs[0]
    lanes = (replace(base.map.lanes[0], entry_lanes=("x",)), *base.map.lanes[1:])
    diffs = scenario_differences(base, replace(base, map=replace(base.map, lanes=lanes)))
    assert len(diffs) == 1 and "entry_lanes" in diffs[0]


def test_real_samples_validate():
    db = read_database(shared_path(), validate=False)
    assert len(db) == 23
    for scenario, path in zip(db, db.paths):
        validate_scenario(scenario, source=str(path))


# --------------------------------------------------------------------------------------------
# the fast map check: it may only pass maps the detailed walk passes


def _map_variants():
    base = full_scenario()
    lane, line, sign, poly = (
        base.map.lanes[0],
        base.map.road_lines[0],
        base.map.stop_signs[0],
        base.map.crosswalks[0],
    )
    neighbor = lane.left_neighbors[0]
    bad_point = lane.polyline.copy()
    bad_point[1, 2] = np.inf
    return base.map, [
        (
            "bad neighbour range",
            {"lanes": (replace(lane, left_neighbors=(replace(neighbor, self_end_index=-1),)),)},
        ),
        (
            "bad neighbour start",
            {"lanes": (replace(lane, right_neighbors=(replace(neighbor, neighbor_start_index=-2),)),)},
        ),
        (
            "bad boundary range",
            {
                "lanes": (
                    replace(lane, left_boundaries=(replace(lane.left_boundaries[0], lane_end_index=-5),)),
                )
            },
        ),
        ("int reference", {"lanes": (replace(lane, exit_lanes=(202,)),)}),
        ("inf speed", {"lanes": (replace(lane, speed_limit_mph=float("inf")),)}),
        ("non-finite polyline", {"lanes": (replace(lane, polyline=bad_point),)}),
        ("float32 polyline", {"road_lines": (replace(line, polyline=line.polyline.astype(np.float32)),)}),
        ("list polyline", {"road_lines": (replace(line, polyline=line.polyline.tolist()),)}),
        ("empty id", {"road_edges": (replace(base.map.road_edges[0], id=""),)}),
        ("int id", {"road_edges": (replace(base.map.road_edges[0], id=400),)}),
        ("duplicate across groups", {"crosswalks": (replace(poly, id="300"),)}),
        ("sign position shape", {"stop_signs": (replace(sign, position=np.zeros(2)),)}),
        ("sign position nan", {"stop_signs": (replace(sign, position=np.array([0.0, np.nan, 0.0])),)}),
        ("empty polygon", {"speed_bumps": (replace(poly, polygon=np.zeros((0, 3))),)}),
        ("extra not a dict", {"road_lines": (replace(line, extra=[1]),)}),
        ("reserved extra", {"crosswalks": (replace(poly, extra={"polygon": 1}),)}),
        ("lane is a polyline", {"lanes": (line,)}),
        ("other of another type", {"other": (sign,)}),
    ]


def test_fast_map_check_passes_valid_maps():
    from longcomp_bench.io.validate import _map_is_clean

    clean, _ = _map_variants()
    assert _map_is_clean(clean)
    assert _map_is_clean(replace(clean, lanes=(replace(clean.lanes[0], speed_limit_mph=float("nan")),)))


@pytest.mark.parametrize("index", range(len(_map_variants()[1])), ids=[v[0] for v in _map_variants()[1]])
def test_fast_map_check_declines_every_map_problem(index):
    from longcomp_bench.io.validate import _check_map, _map_is_clean

    clean, variants = _map_variants()
    broken = replace(clean, **variants[index][1])
    assert not _map_is_clean(broken)
    with pytest.raises(ScenarioFormatError):
        _check_map(broken, "file.pkl")


def test_values_at_invalid_steps_are_not_checked():
    base = full_scenario()
    invalid = ~base.tracks.valid
    size, heading = base.tracks.size.copy(), base.tracks.heading.copy()
    size[invalid] = -1.0  # as WOMD files hold at invalid steps
    heading[invalid] = np.inf
    validate_scenario(replace(base, tracks=replace(base.tracks, size=size, heading=heading)))
