"""Scenario <-> ScenarioNet SD dict conversion: round trips, every read variant, errors."""

from __future__ import annotations

import copy
import io
import pickle

import numpy as np
import pytest
from conftest import shared_path
from hypothesis import given, settings
from hypothesis import strategies as st
from io_test_scenarios import full_scenario, make_tracks

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io import (
    Scenario,
    assert_scenarios_equal,
    check_sd,
    read_database,
    scenario_differences,
    scenario_to_sd,
    sd_filename,
    sd_to_scenario,
)
from longcomp_bench.io.database import dumps_sd, load_sd
from longcomp_bench.io.scenarionet import (
    CURRENT_INDEX_FLAG_KEY,
    GROUP_MARKER_KEY,
    KMH_PER_MPH,
    SD_TRACKS_KEY,
    TIMESTAMPS_FLAG_KEY,
)

ALLOWED_MODULES = ("numpy", "builtins", "copyreg", "collections")


class _PlainUnpickler(pickle.Unpickler):
    """Refuses every class outside numpy and the standard containers."""

    def find_class(self, module: str, name: str) -> object:
        if module.split(".")[0] not in ALLOWED_MODULES:
            raise pickle.UnpicklingError(f"forbidden class {module}.{name}")
        return super().find_class(module, name)


def plain_loads(data: bytes):
    return _PlainUnpickler(io.BytesIO(data)).load()


def _walk_types(value, seen: set[str]) -> None:
    seen.add(type(value).__name__)
    if isinstance(value, dict):
        for k, v in value.items():
            assert isinstance(k, str)
            _walk_types(v, seen)
    elif isinstance(value, list):
        for v in value:
            _walk_types(v, seen)


def _roundtrip(scenario: Scenario, **kwargs) -> Scenario:
    return sd_to_scenario(plain_loads(dumps_sd(scenario_to_sd(scenario, **kwargs))), source="roundtrip")


def minimal_sd(steps: int = 5, **overrides) -> dict:
    """A small WOMD-style SD dict (float32, bool valid, (T,) sizes)."""
    f32 = np.float32
    sd = {
        "id": "abc",
        "version": "v1.2",
        "length": steps,
        "tracks": {
            "1": {
                "type": "VEHICLE",
                "state": {
                    "position": np.arange(steps * 3, dtype=f32).reshape(steps, 3),
                    "heading": np.zeros(steps, f32),
                    "velocity": np.ones((steps, 2), f32),
                    "length": np.full(steps, 4.5, f32),
                    "width": np.full(steps, 2.0, f32),
                    "height": np.full(steps, 1.5, f32),
                    "valid": np.ones(steps, bool),
                },
                "metadata": {"track_length": steps, "type": "VEHICLE", "object_id": "1", "dataset": "waymo"},
            },
        },
        "dynamic_map_states": {},
        "map_features": {
            "10": {"type": "LANE_SURFACE_STREET", "polyline": np.zeros((3, 3), f32), "entry_lanes": [11]},
            "11": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": np.zeros((2, 3), f32)},
        },
        "metadata": {
            "id": "abc",
            "scenario_id": "abc",
            "dataset": "waymo",
            "coordinate": "waymo",
            "metadrive_processed": False,
            "ts": np.arange(steps, dtype=f32) / 10,
            "sdc_id": "1",
            "current_time_index": 2,
        },
    }
    sd.update(overrides)
    return sd


# ------------------------------------------------------------------------------------------
# Scenario -> SD -> Scenario


def test_full_scenario_roundtrip_is_lossless():
    scenario = full_scenario()
    back = _roundtrip(scenario)
    assert_scenarios_equal(scenario, back)
    # Spot checks against the source values, independent of the comparison helper.
    assert back.tracks.ids.tolist() == ["101", "7", "ego", "0042"]
    assert back.tracks.object_types.tolist() == ["VEHICLE", "PEDESTRIAN", "CYCLIST", "UNSET"]
    np.testing.assert_array_equal(back.tracks.position, scenario.tracks.position)
    assert back.tracks.position.dtype == np.float64 and back.tracks.valid.dtype == np.bool_
    assert [lane.id for lane in back.map.lanes] == ["200", "201", "202", "lane-x"]
    assert np.isnan(back.map.lanes[1].speed_limit_mph)
    assert back.map.lanes[0].left_neighbors[0].boundaries[0].boundary_feature_id == "300"
    assert [e.id for e in back.map.road_edges] == ["400", "401"]
    assert [type(o).__name__ for o in back.map.other] == ["Polygon", "Polyline", "Polyline"]
    assert back.traffic_lights[0].states[4] == ""
    assert back.traffic_lights[1].extra == {"metadata": {"source": "hand"}, "sd_key": "signal-201"}
    assert back.tracks_to_predict.tolist() == [0, 1]
    assert back.tracks_to_predict_difficulty.tolist() == [2, 0]
    assert back.sdc_index == 2
    assert back.objects_of_interest == ("101", "ego")
    assert back.extra_metadata["nested"]["a"] == [1, 2.5, None, True]


def test_float32_output_rounds_to_float32():
    scenario = full_scenario()
    sd = scenario_to_sd(scenario, float_dtype=np.float32)
    assert sd["tracks"]["101"]["state"]["position"].dtype == np.float32
    assert sd["map_features"]["200"]["polyline"].dtype == np.float32
    assert sd["metadata"]["ts"].dtype == np.float32
    back = sd_to_scenario(sd)
    np.testing.assert_array_equal(back.tracks.position, scenario.tracks.position.astype(np.float32))
    # A second trip through float32 changes nothing.
    assert_scenarios_equal(back, sd_to_scenario(scenario_to_sd(back, float_dtype=np.float32)))


def test_sd_layout_follows_scenarionet_womd_converter():
    scenario = full_scenario(num_steps=12)
    sd = scenario_to_sd(scenario)
    assert list(sd) == [
        "id",
        "version",
        "length",
        "tracks",
        "dynamic_map_states",
        "map_features",
        "metadata",
        "converter",
    ]
    assert sd["length"] == 12 and sd["id"] == "full0001" and sd["version"] == "v1.2"
    track = sd["tracks"]["101"]
    assert set(track) == {"type", "state", "metadata"}
    assert track["state"]["length"].shape == (12,) and track["state"]["valid"].dtype == np.bool_
    assert track["state"]["position"].shape == (12, 3) and track["state"]["velocity"].shape == (12, 2)
    assert track["metadata"] == {
        "track_length": 12,
        "type": "VEHICLE",
        "object_id": "101",
        "dataset": "waymo",
    }
    # Leftover track fields are merged back in SD shape.
    assert sd["tracks"]["7"]["metadata"]["type"] == "human.pedestrian.adult"
    assert sd["tracks"]["7"]["metadata"]["original_id"] == "abc"
    assert sd["tracks"]["7"]["state"]["steering"].shape == (12,)
    lane = sd["map_features"]["200"]
    assert lane["entry_lanes"] == [201] and lane["exit_lanes"] == [202, "lane-x"]
    assert lane["speed_limit_mph"] == 25.0 and lane["speed_limit_kmh"] == 25.0 * KMH_PER_MPH
    assert lane["left_boundaries"][0] == {
        "lane_start_index": "0",
        "lane_end_index": "3",
        "boundary_type": "ROAD_LINE_BROKEN_SINGLE_WHITE",
        "boundary_feature_id": "300",
    }
    assert lane["left_neighbor"][0]["neighbor_end_index"] == "4"
    assert "speed_limit_mph" not in sd["map_features"]["201"]
    assert sd["map_features"]["202"]["speed_limit_kmh"] == 100
    stop = sd["map_features"]["500"]
    assert stop["type"] == "STOP_SIGN" and stop["lane"] == [200, "lane-x"]
    np.testing.assert_array_equal(stop["position"], scenario.map.stop_signs[0].position)
    # Ambiguous types carry the group marker, unambiguous ones do not.
    assert sd["map_features"]["401"][GROUP_MARKER_KEY] == "road_edge"
    assert sd["map_features"]["702"][GROUP_MARKER_KEY] == "other"
    assert GROUP_MARKER_KEY not in sd["map_features"]["301"]
    assert GROUP_MARKER_KEY not in sd["map_features"]["400"]
    light = sd["dynamic_map_states"]["200"]
    assert light["lane"] == 200 and light["type"] == "TRAFFIC_LIGHT"
    assert light["state"]["object_state"][:5] == ["LANE_STATE_STOP"] * 4 + [None]
    assert "signal-201" in sd["dynamic_map_states"]
    meta = sd["metadata"]
    for key in ("ts", "coordinate", "metadrive_processed", "object_summary", "number_summary"):
        assert key in meta
    assert meta["sdc_id"] == "ego" and meta["sdc_track_index"] == 2 and meta["current_time_index"] == 3
    assert meta["tracks_to_predict"] == {
        "101": {"track_index": 0, "track_id": "101", "difficulty": 2, "object_type": "VEHICLE"},
        "7": {"track_index": 1, "track_id": "7", "difficulty": 0, "object_type": "PEDESTRIAN"},
    }
    assert meta["objects_of_interest"] == ["101", "ego"]
    assert sd["converter"] == "hand"
    check_sd(sd)


def test_sd_holds_only_plain_values():
    sd = scenario_to_sd(full_scenario())
    seen: set[str] = set()
    _walk_types(sd, seen)
    assert seen <= {"dict", "list", "str", "int", "float", "bool", "NoneType", "ndarray"}
    data = dumps_sd(sd)
    assert b"longcomp_bench" not in data
    plain_loads(data)  # only numpy and builtins are referenced


def test_summaries_match_independent_computation():
    scenario = full_scenario(num_steps=12)
    sd = scenario_to_sd(scenario)
    summary = sd["metadata"]["object_summary"]
    tr = scenario.tracks
    for row, track_id in enumerate(tr.ids.tolist()):
        pts = tr.position[row][tr.valid[row]][:, :2]
        expected = sum(float(np.linalg.norm(pts[i + 1] - pts[i])) for i in range(len(pts) - 1))
        assert summary[track_id]["moving_distance"] == pytest.approx(expected, rel=1e-12)
        assert summary[track_id]["valid_length"] == int(tr.valid[row].sum())
        assert summary[track_id]["continuous_valid_length"] == int(tr.valid[row].sum())  # one run each
        assert summary[track_id]["track_length"] == 12
    numbers = sd["metadata"]["number_summary"]
    assert numbers["num_objects"] == 4
    assert numbers["object_types"] == sorted(["VEHICLE", "PEDESTRIAN", "CYCLIST", "UNSET"])
    assert numbers["num_objects_each_type"] == {"VEHICLE": 1, "PEDESTRIAN": 1, "CYCLIST": 1, "UNSET": 1}
    moving = sum(1 for v in summary.values() if v["moving_distance"] > 1.0)
    assert numbers["num_moving_objects"] == moving
    assert numbers["num_traffic_lights"] == 2
    assert numbers["num_traffic_light_each_step"] == {
        "LANE_STATE_STOP": 4,
        "LANE_STATE_GO": 4,
        "TRAFFIC_LIGHT_RED": 12,
    }
    assert numbers["num_map_features"] == len(sd["map_features"])
    line_z = np.concatenate(
        [
            np.asarray(f["polyline"])[:, 2]
            for f in sd["map_features"].values()
            if f["type"].startswith("ROAD_LINE_")
        ]
    )
    assert numbers["map_height_diff"] == float(line_z.max() - line_z.min())


def test_continuous_valid_length_stops_at_first_gap():
    tracks = make_tracks(8, ["1"], ["VEHICLE"])
    valid = np.array([[False, True, True, False, True, True, True, False]])
    scenario = Scenario("gap", "waymo", np.arange(8) * 0.1, 1, tracks=_with_valid(tracks, valid))
    summary = scenario_to_sd(scenario)["metadata"]["object_summary"]["1"]
    assert summary["valid_length"] == 5 and summary["continuous_valid_length"] == 2


def _with_valid(tracks, valid):
    from dataclasses import replace

    return replace(tracks, valid=valid)


@settings(max_examples=25, deadline=None)
@given(
    count=st.integers(0, 4),
    steps=st.integers(1, 6),
    seed=st.integers(0, 1000),
    float32=st.booleans(),
)
def test_random_tracks_roundtrip(count: int, steps: int, seed: int, float32: bool):
    ids = [str(1000 + i) for i in range(count)]
    tracks = make_tracks(steps, ids, ["VEHICLE"] * count, seed=seed)
    rng = np.random.default_rng(seed)
    tracks = _with_valid(tracks, rng.random((count, steps)) < 0.7)
    scenario = Scenario(f"r{seed}", "longcomp-synth", np.arange(steps) * 0.1, steps - 1, tracks=tracks)
    dtype = np.float32 if float32 else np.float64
    back = _roundtrip(scenario, float_dtype=dtype)
    if not float32:
        assert_scenarios_equal(scenario, back)
    else:
        np.testing.assert_array_equal(back.tracks.position, scenario.tracks.position.astype(np.float32))
        assert back.tracks.valid.tolist() == scenario.tracks.valid.tolist()


def test_sd_filename():
    assert sd_filename(full_scenario()) == "sd_waymo_v1.2_full0001.pkl"
    from dataclasses import replace

    with pytest.raises(ScenarioFormatError, match="file name"):
        sd_filename(replace(full_scenario(), scenario_id="a/b"))


def test_duplicate_map_ids_are_rejected_on_write():
    from dataclasses import replace

    scenario = full_scenario()
    lanes = scenario.map.lanes + (scenario.map.lanes[0],)
    with pytest.raises(ScenarioFormatError, match="200"):
        scenario_to_sd(replace(scenario, map=replace(scenario.map, lanes=lanes)))


def test_unpicklable_extra_is_rejected_on_write():
    from dataclasses import replace

    scenario = replace(full_scenario(), extra_metadata={"bad": object()})
    with pytest.raises(ScenarioFormatError, match="metadata.bad"):
        scenario_to_sd(scenario)


# ------------------------------------------------------------------------------------------
# SD variants on read


def test_womd_style_sd_reads():
    scenario = sd_to_scenario(minimal_sd(), source="x.pkl")
    assert scenario.scenario_id == "abc" and scenario.num_steps == 5 and scenario.current_time_index == 2
    assert scenario.sdc_index == 0
    assert scenario.tracks.size[0, 0].tolist() == [4.5, 2.0, 1.5]
    assert scenario.timestamps.dtype == np.float64
    assert scenario.map.lanes[0].entry_lanes == ("11",)
    assert CURRENT_INDEX_FLAG_KEY not in scenario.extra_metadata
    assert scenario.extra_metadata == {}  # coordinate and metadrive_processed equal the writer's defaults


def test_nuscenes_style_variants_read_the_same():
    base = sd_to_scenario(minimal_sd())
    sd = minimal_sd()
    state = sd["tracks"]["1"]["state"]
    for key in ("length", "width", "height"):
        state[key] = state[key].astype(np.float64).reshape(-1, 1)  # (T, 1)
    state["valid"] = state["valid"].astype(np.float64)  # 0/1 floats
    state["position"] = state["position"].astype(np.float64)
    sd["map_features"]["10"]["polyline"] = [tuple(p) for p in np.zeros((3, 3)).tolist()]  # list of tuples
    sd["map_features"]["11"]["polyline"] = [[0.0, 0.0], [0.0, 0.0]]  # 2-D list
    sd["map_features"]["10"]["entry_lanes"] = ["11"]  # str references
    variant = sd_to_scenario(sd)
    assert not scenario_differences(base, variant)


def test_two_d_polylines_and_positions_are_padded_with_zero_z():
    sd = minimal_sd()
    sd["map_features"]["11"]["polyline"] = np.array([[1.0, 2.0], [3.0, 4.0]])
    sd["map_features"]["12"] = {"type": "CROSSWALK", "polygon": [[0, 0], [1, 0], [1, 1]]}
    sd["tracks"]["1"]["state"]["position"] = np.ones((5, 2))
    scenario = sd_to_scenario(sd)
    np.testing.assert_array_equal(scenario.map.road_lines[0].polyline, [[1, 2, 0], [3, 4, 0]])
    np.testing.assert_array_equal(scenario.map.crosswalks[0].polygon[:, 2], 0.0)
    np.testing.assert_array_equal(scenario.tracks.position[0, :, 2], 0.0)


def test_mixed_size_shapes_across_tracks():
    sd = minimal_sd()
    second = copy.deepcopy(sd["tracks"]["1"])
    second["state"]["length"] = second["state"]["length"].reshape(-1, 1)
    second["metadata"]["object_id"] = "2"
    sd["tracks"]["2"] = second
    scenario = sd_to_scenario(sd)
    np.testing.assert_array_equal(scenario.tracks.size[:, :, 0], 4.5)


@pytest.mark.parametrize(
    ("steps", "dataset", "expected", "rule"),
    [
        (91, "nuscenes", 10, "womd_91_step_window"),
        (81, "nuscenes", 20, "nuscenes_81_step_window"),
        (81, "waymo", 10, "default_1s_history"),
        (199, "nuscenes", 10, "default_1s_history"),
        (5, "nuscenes", 4, "default_1s_history"),
    ],
)
def test_missing_current_time_index_default(steps, dataset, expected, rule):
    sd = minimal_sd(steps)
    del sd["metadata"]["current_time_index"]
    sd["metadata"]["dataset"] = dataset
    scenario = sd_to_scenario(sd)
    assert scenario.current_time_index == expected
    assert scenario.extra_metadata[CURRENT_INDEX_FLAG_KEY] == rule
    # The choice is written out, so the second read uses it and keeps the flag.
    again = sd_to_scenario(scenario_to_sd(scenario))
    assert again.current_time_index == expected and again.extra_metadata[CURRENT_INDEX_FLAG_KEY] == rule


def test_missing_ts_is_inferred_from_sample_rate():
    sd = minimal_sd()
    del sd["metadata"]["ts"]
    sd["metadata"]["sample_rate"] = 0.5
    scenario = sd_to_scenario(sd)
    np.testing.assert_allclose(scenario.timestamps, np.arange(5) * 0.5)
    assert scenario.extra_metadata[TIMESTAMPS_FLAG_KEY] is True


def test_tracks_to_predict_dict_maps_to_rows():
    sd = minimal_sd()
    second = copy.deepcopy(sd["tracks"]["1"])
    second["metadata"]["object_id"] = "9"
    sd["tracks"]["9"] = second
    sd["metadata"]["tracks_to_predict"] = {
        "9": {"track_index": 1, "track_id": "9", "difficulty": 2, "object_type": "VEHICLE"},
        "1": {"track_index": 0, "track_id": "1", "difficulty": 1, "object_type": "VEHICLE"},
    }
    scenario = sd_to_scenario(sd)
    assert scenario.tracks_to_predict.tolist() == [1, 0]
    assert scenario.tracks_to_predict_difficulty.tolist() == [2, 1]


def test_unknown_fields_survive_sd_scenario_sd():
    sd = minimal_sd()
    sd["map_features"]["10"]["width"] = np.ones((3, 2), np.float32)
    sd["map_features"]["10"]["polygon"] = [[0.0, 0.0], [1.0, 1.0]]
    sd["map_features"]["11"]["colour"] = "white"
    sd["metadata"]["map"] = "boston-seaport"
    sd["metadata"]["scenario_token"] = "tok"
    sd["tracks"]["1"]["metadata"]["original_id"] = "inst-1"
    sd["tracks"]["1"]["state"]["throttle_brake"] = np.zeros((5, 1))
    sd["dynamic_map_states"] = {
        "10": {
            "type": "TRAFFIC_LIGHT",
            "lane": 10,
            "stop_point": np.zeros(3, np.float32),
            "state": {"object_state": ["LANE_STATE_GO", None, None, 4, "LANE_STATE_STOP"]},
            "metadata": {
                "track_length": 5,
                "type": "TRAFFIC_LIGHT",
                "object_id": "10",
                "dataset": "waymo",
                "camera": "front",
            },
        },
    }
    sd["extra_top"] = {"k": 1}
    out = scenario_to_sd(sd_to_scenario(sd))
    np.testing.assert_array_equal(out["map_features"]["10"]["width"], sd["map_features"]["10"]["width"])
    assert out["map_features"]["10"]["polygon"] == [[0.0, 0.0], [1.0, 1.0]]
    assert out["map_features"]["11"]["colour"] == "white"
    assert out["metadata"]["map"] == "boston-seaport" and out["metadata"]["scenario_token"] == "tok"
    assert out["tracks"]["1"]["metadata"]["original_id"] == "inst-1"
    assert out["tracks"]["1"]["state"]["throttle_brake"].shape == (5, 1)
    light = out["dynamic_map_states"]["10"]
    assert light["state"]["object_state"] == [
        "LANE_STATE_GO",
        None,
        None,
        "LANE_STATE_STOP",
        "LANE_STATE_STOP",
    ]
    assert light["metadata"]["camera"] == "front"
    assert out["extra_top"] == {"k": 1}


def test_derived_kmh_is_not_kept_but_a_lone_kmh_is():
    sd = minimal_sd()
    sd["map_features"]["10"].update(speed_limit_mph=40.0, speed_limit_kmh=40.0 * KMH_PER_MPH)
    sd["map_features"]["12"] = {
        "type": "LANE_SURFACE_UNSTRUCTURE",
        "polyline": np.zeros((2, 3)),
        "speed_limit_kmh": 100,
    }
    scenario = sd_to_scenario(sd)
    lane, connector = scenario.map.lanes
    assert lane.speed_limit_mph == 40.0 and "speed_limit_kmh" not in lane.extra
    assert np.isnan(connector.speed_limit_mph) and connector.extra == {"speed_limit_kmh": 100}


# ------------------------------------------------------------------------------------------
# errors


def _expect(sd, *fragments):
    with pytest.raises(ScenarioFormatError) as info:
        sd_to_scenario(sd, source="bad.pkl")
    for fragment in ("bad.pkl", *fragments):
        assert fragment in str(info.value)


def test_error_not_a_dict():
    _expect([1, 2], "expected a scenario dict")


def test_error_missing_tracks():
    sd = minimal_sd()
    del sd["tracks"]
    _expect(sd, "tracks", "missing")


def test_error_missing_metadata():
    """Without ``metadata`` a scenario would read as dataset '' and yield no focal agent, silently."""
    sd = minimal_sd()
    del sd["metadata"]
    _expect(sd, "metadata", "missing")


def test_error_missing_metadata_names_the_file_in_a_database(tmp_path):
    from longcomp_bench.io.database import read_database, write_database

    root = write_database([full_scenario(scenario_id="nometa")], tmp_path / "db", progress=False)
    path = next(root.glob("sd_*.pkl"))
    sd = pickle.loads(path.read_bytes())
    del sd["metadata"]
    path.write_bytes(pickle.dumps(sd))
    with pytest.raises(ScenarioFormatError, match=rf"{path.name}.*metadata.*missing"):
        read_database(root)[0]


def test_error_wrong_position_shape_names_track_and_field():
    sd = minimal_sd()
    sd["tracks"]["1"]["state"]["position"] = np.zeros((4, 3))
    _expect(sd, "tracks['1'].state.position", "(4, 3)")


def test_error_bad_valid_values():
    sd = minimal_sd()
    sd["tracks"]["1"]["state"]["valid"] = np.full(5, 2.0)
    _expect(sd, "tracks['1'].state.valid")


def test_error_missing_heading():
    sd = minimal_sd()
    del sd["tracks"]["1"]["state"]["heading"]
    _expect(sd, "tracks['1'].state.heading", "missing")


def test_error_ts_length():
    sd = minimal_sd()
    sd["metadata"]["ts"] = np.zeros(3)
    _expect(sd, "metadata.ts")


def test_error_sdc_not_in_tracks():
    sd = minimal_sd()
    sd["metadata"]["sdc_id"] = "nope"
    _expect(sd, "metadata.sdc_id", "nope")


def test_error_tracks_to_predict_unknown_track():
    sd = minimal_sd()
    sd["metadata"]["tracks_to_predict"] = {"5": {"track_id": "5", "difficulty": 0}}
    _expect(sd, "metadata.tracks_to_predict['5']")


def test_error_polyline_shape():
    sd = minimal_sd()
    sd["map_features"]["10"]["polyline"] = np.zeros((3, 4))
    _expect(sd, "map_features['10'].polyline", "(3, 4)")


def test_error_feature_without_geometry():
    sd = minimal_sd()
    sd["map_features"]["13"] = {"type": "MYSTERY"}
    _expect(sd, "map_features['13']", "neither polyline nor polygon")


def test_error_light_states_length():
    sd = minimal_sd()
    sd["dynamic_map_states"] = {
        "10": {"lane": 10, "stop_point": np.zeros(3), "state": {"object_state": [None]}}
    }
    _expect(sd, "dynamic_map_states['10'].state.object_state", "expected 5 entries")


def test_error_non_numeric_boundary_index():
    sd = minimal_sd()
    sd["map_features"]["10"]["left_boundaries"] = [
        {
            "lane_start_index": "x",
            "lane_end_index": "1",
            "boundary_type": "UNKNOWN",
            "boundary_feature_id": "11",
        }
    ]
    _expect(sd, "map_features['10'].left_boundaries[0].lane_start_index")


def test_check_sd_rejects_what_metadrive_rejects():
    sd = scenario_to_sd(full_scenario())
    bad = copy.deepcopy(sd)
    del bad["metadata"]["coordinate"]
    with pytest.raises(ScenarioFormatError, match="metadata.coordinate"):
        check_sd(bad)
    bad = copy.deepcopy(sd)
    bad["tracks"]["101"]["state"]["heading"] = np.zeros(3)
    with pytest.raises(ScenarioFormatError, match="heading"):
        check_sd(bad)
    bad = copy.deepcopy(sd)
    bad["map_features"][5] = {"type": "LANE_FREEWAY", "polyline": np.zeros((1, 3))}
    with pytest.raises(ScenarioFormatError, match="not a str"):
        check_sd(bad)
    bad = copy.deepcopy(sd)
    bad["metadata"]["thing"] = {1, 2}
    with pytest.raises(ScenarioFormatError, match="set"):
        check_sd(bad)


# ------------------------------------------------------------------------------------------
# real samples


def _real_files():
    root = shared_path()
    return [p for p in sorted(root.rglob("*.pkl")) if not p.name.startswith("dataset_")]


def test_real_files_roundtrip_lossless():
    files = _real_files()
    assert len(files) == 23
    for path in files:
        raw = load_sd(path)
        first = sd_to_scenario(raw, source=str(path))
        sd = scenario_to_sd(first)
        check_sd(sd, str(path))
        second = sd_to_scenario(plain_loads(dumps_sd(sd)), source=str(path))
        diffs = scenario_differences(first, second)
        assert not diffs, (path.name, diffs[:5])
        # Every raw field of every map feature and metadata key is still there.
        for fid, feature in raw["map_features"].items():
            assert set(feature) <= set(sd["map_features"][str(fid)]), (path.name, fid)
        assert set(raw["metadata"]) <= set(sd["metadata"]), path.name
        for track_id, track in raw["tracks"].items():
            assert track["metadata"].items() <= sd["tracks"][track_id]["metadata"].items()


def test_real_overpass_facts():
    path = shared_path("scenarionet", "overpass", "sd_waymo_v1.2_eb4b91b10ca94ff2.pkl")
    raw = load_sd(path)
    scenario = sd_to_scenario(raw, source=str(path))
    assert scenario.num_steps == 199 and scenario.tracks.num_tracks == 45
    assert set(scenario.tracks.object_types.tolist()) == {"VEHICLE"}
    assert scenario.tracks.ids.tolist() == list(raw["tracks"])  # order preserved
    assert scenario.tracks.ids[scenario.sdc_index] == "51" and scenario.sdc_index == 44
    assert scenario.current_time_index == 0 and scenario.tracks_to_predict.size == 0
    assert scenario.objects_of_interest == ("11", "17")
    assert len(scenario.traffic_lights) == 14
    kinds = [f["type"] for f in raw["map_features"].values()]
    counts = scenario.map.counts()
    assert counts["lane"] == sum(k.startswith("LANE_") for k in kinds)
    assert counts["road_line"] == sum(k.startswith("ROAD_LINE_") for k in kinds)
    assert counts["road_edge"] == sum(k.startswith("ROAD_EDGE_") for k in kinds)
    assert counts["stop_sign"] == kinds.count("STOP_SIGN") == 1
    assert counts["crosswalk"] == kinds.count("CROSSWALK")
    assert sum(counts.values()) == len(kinds) == 209
    lane = scenario.map.lane_by_id()["144"]
    assert lane.speed_limit_mph == 40.0 and lane.exit_lanes == ("277",) and "width" in lane.extra
    # float32 storage read exactly.
    first_id = next(iter(raw["tracks"]))
    np.testing.assert_array_equal(scenario.tracks.position[0], raw["tracks"][first_id]["state"]["position"])
    states = [s for light in raw["dynamic_map_states"].values() for s in light["state"]["object_state"]]
    ours = [s for light in scenario.traffic_lights for s in light.states.tolist()]
    assert ours == [s or "" for s in states]


def test_real_nuscenes_variants():
    path = shared_path("scenarionet", "nuscenes_0", "sd_nuscenes_v1.0-mini_scene-0061.pkl")
    raw = load_sd(path)
    scenario = sd_to_scenario(raw, source=str(path))
    assert scenario.dataset == "nuscenes" and scenario.num_steps == 191
    assert scenario.current_time_index == 10
    assert scenario.extra_metadata[CURRENT_INDEX_FLAG_KEY] == "default_1s_history"
    assert (
        scenario.extra_metadata["sample_rate"] == 0.1
        and scenario.extra_metadata["map"] == "singapore-onenorth"
    )
    assert scenario.tracks.ids[scenario.sdc_index] == "ego"
    ego = raw["tracks"]["ego"]["state"]
    np.testing.assert_array_equal(scenario.tracks.size[scenario.sdc_index, :, 0], ego["length"][:, 0])
    np.testing.assert_array_equal(scenario.tracks.valid[scenario.sdc_index], ego["valid"] == 1)
    assert (
        scenario.extra_metadata[SD_TRACKS_KEY]["ego"]["metadata"]["type"]
        == raw["tracks"]["ego"]["metadata"]["type"]
    )
    # 2-D road lines padded with z = 0.
    assert all(
        line.polyline.shape[1] == 3 and not line.polyline[:, 2].any() for line in scenario.map.road_lines
    )


def test_real_unitraj_window_defaults():
    folder = shared_path("unitraj_nuscenes", "nuscenes_7")
    db = read_database(folder)
    for scenario in db:
        assert scenario.num_steps == 81 and scenario.current_time_index == 20
        focal = scenario.tracks_to_predict
        assert focal.size == 1
        raw_t2p = db.summary(scenario.scenario_id)["tracks_to_predict"]
        (entry,) = raw_t2p.values()
        assert scenario.tracks.ids[focal[0]] == entry["track_id"] and focal[0] == entry["track_index"]
        assert scenario.tracks.valid[focal[0], 20]  # the focal agent is observed "now"
        sidewalks = [o for o in scenario.map.other if o.kind == "ROAD_EDGE_SIDEWALK"]
        assert sidewalks and all(isinstance(o.polygon, np.ndarray) for o in sidewalks)


def test_lane_references_are_int_only_for_canonical_decimals():
    from dataclasses import replace

    scenario = full_scenario()
    lane = replace(scenario.map.lanes[1], entry_lanes=("007", "0", "12", "x1", "99999999999999999999"))
    lanes = (scenario.map.lanes[0], lane, *scenario.map.lanes[2:])
    sd = scenario_to_sd(replace(scenario, map=replace(scenario.map, lanes=lanes)))
    assert sd["map_features"]["201"]["entry_lanes"] == ["007", 0, 12, "x1", "99999999999999999999"]
    back = sd_to_scenario(sd)
    assert back.map.lanes[1].entry_lanes == lane.entry_lanes


# --------------------------------------------------------------------------------------------
# the reader's fast path for boundaries and neighbours, and the vectorized map height


_INDEX_SPELLINGS = st.one_of(
    st.integers(-3, 300),
    st.integers(-3, 300).map(str),
    st.integers(0, 99).map(lambda i: f" {i}\t"),
    st.sampled_from(["+4", "1_0", "x", "", "2.0", None, True, 2.0, 2.5, np.int64(4)]),
)


def _boundary_entries():
    entry = st.fixed_dictionaries(
        {"lane_start_index": _INDEX_SPELLINGS, "lane_end_index": _INDEX_SPELLINGS},
        optional={
            "boundary_type": st.sampled_from(["UNKNOWN", "ROAD_LINE_SOLID_SINGLE_WHITE", 3]),
            "boundary_feature_id": st.sampled_from(["11", 12, None]),
            "extra_key": st.just(1),
        },
    )
    return st.one_of(entry, st.sampled_from([None, "not a dict", 5]))


def _neighbor_entries():
    return st.one_of(
        st.fixed_dictionaries(
            {
                "feature_id": st.sampled_from(["7", 8]),
                "self_start_index": _INDEX_SPELLINGS,
                "self_end_index": _INDEX_SPELLINGS,
                "neighbor_start_index": _INDEX_SPELLINGS,
                "neighbor_end_index": _INDEX_SPELLINGS,
            },
            optional={
                "boundaries": st.one_of(
                    st.none(), st.lists(_boundary_entries(), max_size=3), st.tuples(_boundary_entries())
                )
            },
        ),
        st.just("not a dict"),
    )


def _slow(parse, entries):
    """The field-naming parse alone: the result, or the error message."""
    try:
        return tuple(parse(e, "src", f"map_features['10'].k[{i}]") for i, e in enumerate(entries))
    except ScenarioFormatError as exc:
        return str(exc)


def _fast(fast, parse, entries):
    from longcomp_bench.io.scenarionet import _parse_entries

    try:
        return _parse_entries(entries, fast, parse, "src", "10", "k")
    except ScenarioFormatError as exc:
        return str(exc)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(_boundary_entries(), min_size=1, max_size=4),
    st.lists(_neighbor_entries(), min_size=1, max_size=3),
)
def test_fast_entry_parsing_equals_the_field_naming_parse(boundaries, neighbors):
    from longcomp_bench.io.scenarionet import _boundary, _fast_boundary, _fast_neighbor, _neighbor

    assert _fast(_fast_boundary, _boundary, boundaries) == _slow(_boundary, boundaries)
    assert _fast(_fast_neighbor, _neighbor, neighbors) == _slow(_neighbor, neighbors)


def _height_reference(map_sd: dict) -> float:
    """MetaDrive's loop over road lines, as the writer computed it before it was vectorized."""
    import math

    top, bottom = -math.inf, math.inf
    for feature in map_sd.values():
        if not str(feature["type"]).startswith("ROAD_LINE_") or "polyline" not in feature:
            continue
        z = np.asarray(feature["polyline"])[..., -1]
        if z.size:
            top, bottom = max(top, float(z.max())), min(bottom, float(z.min()))
        if top - bottom > 10.0:
            break
    return float(top - bottom)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["ROAD_LINE_SOLID_SINGLE_WHITE", "LANE_FREEWAY", "ROAD_EDGE_BOUNDARY"]),
            st.lists(st.floats(-30, 30, width=32), max_size=5),
            st.booleans(),
        ),
        max_size=8,
    ),
    st.booleans(),
)
def test_map_height_matches_metadrives_scan(lines, with_nan):
    from longcomp_bench.io.scenarionet import _map_height_diff

    map_sd = {}
    for i, (kind, zs, as_float32) in enumerate(lines):
        points = np.zeros((len(zs), 3), dtype=np.float32 if as_float32 else np.float64)
        points[:, 2] = zs
        map_sd[str(i)] = {"type": kind, "polyline": points}
    if with_nan and map_sd:
        next(iter(map_sd.values()))["polyline"] = np.array([[0.0, 0.0, np.nan], [0.0, 0.0, 3.0]])
    got, want = _map_height_diff(map_sd), _height_reference(map_sd)
    assert got == want or (np.isnan(got) and np.isnan(want))
