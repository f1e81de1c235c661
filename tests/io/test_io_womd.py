"""WOMD decoding: the real sample, hand-built protos, odd wire encodings, and the .proto text."""

from __future__ import annotations

import collections
import dataclasses
import pickle
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from hypothesis import given, settings
from hypothesis import strategies as st
from womd_test_protos import make_scenario_proto, reference_decode

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io import womd
from longcomp_bench.io.scenario import (
    LANE_TYPES,
    ROAD_EDGE_TYPES,
    ROAD_LINE_TYPES,
    SIGNAL_STATES,
    BoundarySegment,
    Lane,
    LaneNeighbor,
    Polygon,
    Polyline,
    Scenario,
    StopSign,
    TrafficLight,
)
from longcomp_bench.io.tfrecord import write_records
from longcomp_bench.io.validate import scenario_differences, validate_scenario
from longcomp_bench.io.womd import (
    decode_scenario,
    parse_scenario_proto,
    proto_to_scenario,
    read_womd_tfrecord,
)
from longcomp_bench.io.womd_proto import (
    OBJECT_STATE_CLASS,
    OFFICIAL,
    SCENARIO_CLASS,
    SIGNAL_STATE_CLASS,
)
from longcomp_bench.io.womd_wire import decode_flat, decode_run

PROTO_TEXT = Path(__file__).resolve().parents[2] / "longcomp_bench" / "io" / "womd_scenario.proto"


def assert_matches_reference(scenario: Scenario, ref: dict) -> None:
    """Every decoded field equals the slow field-by-field reading of the same message."""
    assert scenario.scenario_id == ref["scenario_id"]
    np.testing.assert_array_equal(scenario.timestamps, ref["timestamps"])
    tr = scenario.tracks
    assert tr.ids.tolist() == ref["ids"]
    assert tr.object_types.tolist() == ref["types"]
    for name in ("position", "size", "heading", "velocity", "valid"):
        got = getattr(tr, name)
        assert got.dtype == (np.bool_ if name == "valid" else np.float64), name
        np.testing.assert_array_equal(got, ref[name], err_msg=name)
    assert scenario.sdc_index == ref["sdc"]
    assert scenario.tracks_to_predict.tolist() == ref["ttp"]
    assert scenario.tracks_to_predict_difficulty.tolist() == ref["difficulty"]
    assert list(scenario.objects_of_interest) == ref["ooi"]

    def boundary(b: object) -> tuple:
        return (b.lane_start_index, b.lane_end_index, b.boundary_type, b.boundary_feature_id)

    def neighbor(n: object) -> tuple:
        return (
            n.feature_id,
            n.self_start_index,
            n.self_end_index,
            n.neighbor_start_index,
            n.neighbor_end_index,
            tuple(boundary(b) for b in n.boundaries),
        )

    assert len(scenario.map.lanes) == len(ref["lanes"])
    for lane, want in zip(scenario.map.lanes, ref["lanes"]):
        assert (lane.id, lane.lane_type, lane.entry_lanes, lane.exit_lanes, lane.interpolating) == (
            want["id"],
            want["type"],
            want["entry"],
            want["exit"],
            want["interpolating"],
        )
        np.testing.assert_array_equal(lane.polyline, want["polyline"])
        if want["speed"] is None:
            assert np.isnan(lane.speed_limit_mph)
        else:
            assert lane.speed_limit_mph == want["speed"]
        for side in ("left", "right"):
            assert tuple(neighbor(n) for n in getattr(lane, f"{side}_neighbors")) == want[f"{side}_neighbors"]
            assert (
                tuple(boundary(b) for b in getattr(lane, f"{side}_boundaries")) == want[f"{side}_boundaries"]
            )
    for got_lines, want_lines in (
        (scenario.map.road_lines, ref["lines"]),
        (scenario.map.road_edges, ref["edges"]),
    ):
        assert [(x.id, x.kind) for x in got_lines] == [(w[0], w[1]) for w in want_lines]
        for x, w in zip(got_lines, want_lines):
            np.testing.assert_array_equal(x.polyline, w[2])
    assert [(s.id, s.lanes) for s in scenario.map.stop_signs] == [(w[0], w[2]) for w in ref["signs"]]
    for s, w in zip(scenario.map.stop_signs, ref["signs"]):
        np.testing.assert_array_equal(s.position, w[1])
    polygons = [*scenario.map.crosswalks, *scenario.map.speed_bumps, *scenario.map.driveways]
    want_polygons = sorted(ref["polygons"], key=lambda w: ["CROSSWALK", "SPEED_BUMP", "DRIVEWAY"].index(w[1]))
    assert [(p.id, p.kind) for p in polygons] == [(w[0], w[1]) for w in want_polygons]
    for p, w in zip(polygons, want_polygons):
        np.testing.assert_array_equal(p.polygon, w[2])

    assert [light.lane_id for light in scenario.traffic_lights] == list(ref["lights"])
    for light in scenario.traffic_lights:
        want = ref["lights"][light.lane_id]
        assert light.states.tolist() == want["states"]
        np.testing.assert_array_equal(light.stop_point, want["stop"])


# --------------------------------------------------------------------------------------------
# the real sample


@pytest.fixture(scope="module")
def real_payload() -> bytes:
    from longcomp_bench.io.tfrecord import iter_records

    path = shared_path("womd_raw", "motion_data_one_scenario.tfrecord")
    return next(iter(iter_records(path)))


def test_real_sample_counts(womd_tfrecord: Path) -> None:
    scenarios = list(read_womd_tfrecord(womd_tfrecord))
    assert len(scenarios) == 1
    s = scenarios[0]
    validate_scenario(s)
    assert s.scenario_id == "637f20cafde22ff8"
    assert (s.dataset, s.version) == ("waymo", "v1.2")
    assert s.num_steps == 91 and s.current_time_index == 10
    assert s.tracks.num_tracks == 83
    assert collections.Counter(s.tracks.object_types.tolist()) == {
        "VEHICLE": 70,
        "PEDESTRIAN": 10,
        "CYCLIST": 3,
    }
    assert s.sdc_index == 82
    assert s.tracks_to_predict.tolist() == [72, 43, 42]
    assert s.tracks_to_predict_difficulty.tolist() == [1, 1, 2]
    assert s.objects_of_interest == ()
    counts = s.map.counts()
    assert (
        counts["lane"],
        counts["road_line"],
        counts["road_edge"],
        counts["stop_sign"],
        counts["crosswalk"],
        counts["speed_bump"],
    ) == (199, 59, 28, 8, 4, 3)
    assert s.traffic_lights and all(light.states.shape == (91,) for light in s.traffic_lights)
    assert s.extra_metadata["source_file"] == womd_tfrecord.name
    # Positions keep float64 precision: some coordinates are kilometres from the origin.
    assert s.tracks.position.dtype == np.float64 and np.abs(s.tracks.position[s.tracks.valid]).max() > 1000


def test_real_sample_matches_field_by_field_reading(real_payload: bytes) -> None:
    msg = SCENARIO_CLASS.FromString(real_payload)
    assert_matches_reference(decode_scenario(real_payload), reference_decode(msg))


def test_real_sample_type_strings_follow_scenarionet(real_payload: bytes) -> None:
    overpass = shared_path("scenarionet", "overpass")
    sd_files = sorted(overpass.glob("*.pkl"))
    with open(sd_files[0], "rb") as fh:
        sd = pickle.load(fh)
    theirs = {f["type"] for f in sd["map_features"].values()}
    their_tracks = {t["type"] for t in sd["tracks"].values()}
    their_states = {s for light in sd["dynamic_map_states"].values() for s in light["state"]["object_state"]}

    s = decode_scenario(real_payload)
    ours = {lane.lane_type for lane in s.map.lanes} | {x.kind for x in (*s.map.road_lines, *s.map.road_edges)}
    ours |= {"STOP_SIGN"} if s.map.stop_signs else set()
    ours |= {p.kind for p in (*s.map.crosswalks, *s.map.speed_bumps)}
    # Both files are real WOMD scenes; the kinds they share must be spelled identically.
    shared = ours & theirs
    assert {
        "LANE_SURFACE_STREET",
        "ROAD_LINE_SOLID_SINGLE_WHITE",
        "ROAD_LINE_BROKEN_SINGLE_WHITE",
        "ROAD_LINE_SOLID_SINGLE_YELLOW",
        "ROAD_EDGE_BOUNDARY",
        "ROAD_EDGE_MEDIAN",
        "CROSSWALK",
        "SPEED_BUMP",
        "STOP_SIGN",
    } <= shared
    vocabulary = (
        set(LANE_TYPES)
        | set(ROAD_LINE_TYPES)
        | set(ROAD_EDGE_TYPES)
        | {"STOP_SIGN", "CROSSWALK", "SPEED_BUMP", "DRIVEWAY"}
    )
    assert ours <= vocabulary and theirs <= vocabulary
    assert their_tracks <= set(s.tracks.object_types.tolist())
    ours_states = {str(v) for light in s.traffic_lights for v in light.states}
    assert ours_states <= set(SIGNAL_STATES) | {""}
    assert {v for v in their_states if v is not None} <= set(SIGNAL_STATES)


def test_message_api_gives_the_same_scenario(real_payload: bytes) -> None:
    msg = parse_scenario_proto(real_payload)
    assert msg.tracks[0].states[0].HasField("valid")
    assert scenario_differences(proto_to_scenario(msg, "x"), decode_scenario(real_payload, "x")) == []


# --------------------------------------------------------------------------------------------
# hand-built protos


@pytest.mark.parametrize("seed", [0, 1])
def test_hand_built_proto_matches_reference(seed: int) -> None:
    msg = make_scenario_proto("abc", seed, num_tracks=5, steps=11)
    payload = msg.SerializeToString()
    scenario = decode_scenario(payload, "file.tfrecord")
    validate_scenario(scenario)
    assert_matches_reference(scenario, reference_decode(msg))
    lane2 = scenario.map.lane_by_id()["2"]
    assert np.isnan(lane2.speed_limit_mph) and lane2.interpolating
    assert scenario.map.lane_by_id()["11"].polyline.shape == (1, 3)
    # Lane 1 is listed twice at step 0: the later entry wins, as in ScenarioNet's converter.
    light1 = scenario.traffic_lights[0]
    assert light1.lane_id == "1" and light1.states[0] == "LANE_STATE_ARROW_STOP"
    assert light1.stop_point.tolist() == [20.0, 20.0, 0.5]
    light2 = scenario.traffic_lights[1]
    assert light2.states[1] == "" and light2.states[2] == "LANE_STATE_ARROW_GO"


def test_unset_fields_take_documented_defaults() -> None:
    msg = make_scenario_proto("abc", 0, num_tracks=2, steps=3)
    msg.ClearField("sdc_track_index")
    msg.ClearField("tracks_to_predict")
    dup = msg.tracks_to_predict.add()
    dup.track_index = 1
    again = msg.tracks_to_predict.add()
    again.track_index = 1
    again.difficulty = 2
    scenario = decode_scenario(msg.SerializeToString())
    assert scenario.sdc_index == -1
    # Duplicates collapse to the first entry (ScenarioNet keys tracks_to_predict by track id).
    assert scenario.tracks_to_predict.tolist() == [1]
    assert scenario.tracks_to_predict_difficulty.tolist() == [0]


def test_driveway_and_unknown_map_kind() -> None:
    msg = make_scenario_proto("abc", 0, num_tracks=3, steps=2)
    empty = msg.map_features.add()
    empty.id = 99  # no feature data: a kind this schema does not know looks like this
    scenario = decode_scenario(msg.SerializeToString())
    assert [d.id for d in scenario.map.driveways] == ["8"]
    assert "99" not in {f.id for f in (*scenario.map.lanes, *scenario.map.crosswalks)}


def test_lidar_and_camera_fields_are_skipped() -> None:
    msg = make_scenario_proto("abc", 0, num_tracks=2, steps=3)
    payload = msg.SerializeToString()
    blob = b"\x0a\x03abc"  # some nested content
    lidar = bytes([12 << 3 | 2, len(blob)]) + blob
    camera = bytes([13 << 3 | 2, 0])
    with_sensors = payload + lidar + camera + lidar
    assert scenario_differences(decode_scenario(with_sensors), decode_scenario(payload)) == []


def test_read_womd_tfrecord_streams_records(tmp_path: Path) -> None:
    path = tmp_path / "validation.tfrecord-00000-of-00150"
    protos = [make_scenario_proto(f"s{i}", i, num_tracks=3, steps=5) for i in range(3)]
    write_records(path, [m.SerializeToString() for m in protos])
    scenarios = list(read_womd_tfrecord(path, version="v1.1"))
    assert [s.scenario_id for s in scenarios] == ["s0", "s1", "s2"]
    assert {s.version for s in scenarios} == {"v1.1"}
    assert {s.extra_metadata["source_file"] for s in scenarios} == {path.name}


def test_malformed_records_raise_scenario_format_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioFormatError, match="not a valid Scenario proto"):
        decode_scenario(b"\x2a\x10abc")  # scenario_id announces 16 bytes, has 3
    with pytest.raises(ScenarioFormatError, match="not a WOMD Scenario"):
        decode_scenario(b"\x0a\x00")  # a tf.Example-like record: field 1 length-delimited
    msg = make_scenario_proto("abc", 0, num_tracks=2, steps=3)
    msg.tracks[1].states.add()
    with pytest.raises(
        ScenarioFormatError, match=r"track '101' has 4 states, expected one per timestamp \(3\)"
    ):
        decode_scenario(msg.SerializeToString())
    msg = make_scenario_proto("abc", 0, num_tracks=2, steps=3)
    msg.tracks_to_predict.add().track_index = 7
    with pytest.raises(ScenarioFormatError, match="tracks_to_predict indices"):
        decode_scenario(msg.SerializeToString())
    bad_state = make_scenario_proto("abc", 0, num_tracks=3, steps=1)
    payload = bad_state.SerializeToString()
    path = tmp_path / "bad.tfrecord"
    write_records(path, [payload, b"\x2a\x10abc"])
    with pytest.raises(ScenarioFormatError, match=r"bad.tfrecord: record 1"):
        list(read_womd_tfrecord(path))


# --------------------------------------------------------------------------------------------
# the column decoder against the protobuf runtime, on arbitrary encodings


def _varint(value: int) -> bytes:
    value &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _encode(entries: list[tuple[int, int, object]]) -> bytes:
    out = bytearray()
    for field, wire_type, value in entries:
        out += _varint(field << 3 | wire_type)
        if wire_type == 0:
            out += _varint(int(value))
        elif wire_type == 1:
            out += struct.pack("<d", value)
        elif wire_type == 5:
            out += struct.pack("<f", value)
        else:
            out += _varint(len(value)) + value
    return bytes(out)


_STATE_LAYOUT = {2: 1, 3: 1, 4: 1, 5: 5, 6: 5, 7: 5, 8: 5, 9: 5, 10: 5, 11: 0}


@st.composite
def _entry(draw: st.DrawFn) -> tuple[int, int, object]:
    field = draw(st.sampled_from([2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 11, 1, 15, 20, 300]))
    expected = _STATE_LAYOUT.get(field)
    wire_type = (
        expected if expected is not None and draw(st.integers(0, 5)) else draw(st.sampled_from([0, 1, 2, 5]))
    )
    if wire_type == 0:
        value: object = draw(st.integers(0, 2**64 - 1) | st.integers(0, 3))
    elif wire_type == 1:
        value = draw(st.floats(allow_nan=False))
    elif wire_type == 5:
        value = draw(st.floats(width=32, allow_nan=False))
    else:
        value = draw(st.binary(max_size=12))
    return field, wire_type, value


@st.composite
def _state_messages(draw: st.DrawFn) -> list[bytes]:
    layouts = draw(st.lists(st.lists(_entry(), max_size=12), min_size=1, max_size=4))
    messages = []
    for _ in range(draw(st.integers(1, 30))):
        layout = draw(st.sampled_from(layouts))
        # Same layout, new values where the wire type allows it: exercises the grouped fast path.
        messages.append(
            _encode([(f, w, draw(st.floats(allow_nan=False)) if w == 1 else v) for f, w, v in layout])
        )
    return messages


@settings(max_examples=60, deadline=None)
@given(_state_messages())
def test_column_decoder_agrees_with_runtime(messages: list[bytes]) -> None:
    fields = {2: "f8", 3: "f8", 4: "f8", 5: "f4", 6: "f4", 7: "f4", 8: "f4", 9: "f4", 10: "f4", 11: "varint"}
    cols = decode_flat(messages, fields, OBJECT_STATE_CLASS, "state")
    for row, data in enumerate(messages):
        ref = OBJECT_STATE_CLASS.FromString(data)
        for number, kind in fields.items():
            name = OBJECT_STATE_CLASS.DESCRIPTOR.fields_by_number[number].name
            assert bool(cols.present[number][row]) == ref.HasField(name), (row, name)
            got = cols.values[number][row]
            if kind == "varint":
                assert (int(got) != 0) == getattr(ref, name), (row, name)
            elif kind == "f4":
                assert np.float32(got).tobytes() == np.float32(getattr(ref, name)).tobytes(), (row, name)
            else:
                assert np.float64(got).tobytes() == np.float64(getattr(ref, name)).tobytes(), (row, name)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(-(2**63), 2**63 - 1), st.integers(0, 12), st.booleans(), st.booleans()),
        min_size=1,
        max_size=20,
    )
)
def test_signal_decoder_handles_long_varints_and_submessages(
    items: list[tuple[int, int, bool, bool]],
) -> None:
    parts = []
    for lane, state, with_stop, twice in items:
        entries: list[tuple[int, int, object]] = [(1, 0, lane), (2, 0, state)]
        if with_stop:
            point = OFFICIAL["MapPoint"](x=float(lane % 7), y=1.5, z=-2.0).SerializeToString()
            entries.append((3, 2, point))
            if twice:
                entries.append((3, 2, point))  # protobuf merges a repeated submessage
        parts.append(_encode(entries))
    cols = decode_flat(parts, {1: "varint", 2: "varint", 3: "message"}, SIGNAL_STATE_CLASS, "signal")
    for row, data in enumerate(parts):
        ref = SIGNAL_STATE_CLASS.FromString(data)
        assert int(cols.values[1][row]) == ref.lane
        code = int(cols.values[2][row])
        assert (code if 0 <= code < len(SIGNAL_STATES) else 0) == ref.state
        assert cols.values[3][row] == (
            ref.stop_point.SerializeToString() if ref.HasField("stop_point") else b""
        )


def test_column_decoder_reports_malformed_elements() -> None:
    good = _encode([(2, 1, 1.0), (11, 0, 1)])
    with pytest.raises(ScenarioFormatError, match=r"track state 1: malformed protobuf"):
        decode_flat([good, good[:-3]], {2: "f8", 11: "varint"}, OBJECT_STATE_CLASS, "track state")


# --------------------------------------------------------------------------------------------
# the documented .proto and the runtime descriptors


def _proto_text_fields() -> dict[str, dict[str, tuple[str, str, int]]]:
    """message -> field name -> (label, type, number), parsed from womd_scenario.proto."""
    text = re.sub(r"//[^\n]*", "", PROTO_TEXT.read_text(encoding="utf-8"))
    out: dict[str, dict[str, tuple[str, str, int]]] = {}
    for name, body in re.findall(r"^message (\w+) \{(.*?)^\}", text, flags=re.S | re.M):
        body = re.sub(r"enum \w+ \{.*?\}", "", body, flags=re.S)
        fields = {}
        for label, ftype, fname, number in re.findall(
            r"(optional|repeated)?\s*([\w.]+) (\w+) = (\d+)\s*(?:\[[^\]]*\])?;", body
        ):
            fields[fname] = (label or "optional", ftype.split(".")[-1], int(number))
        out[name] = fields
    return out


def test_proto_text_and_runtime_descriptors_agree() -> None:
    from google.protobuf.descriptor import FieldDescriptor

    scalar = {
        FieldDescriptor.TYPE_DOUBLE: "double",
        FieldDescriptor.TYPE_FLOAT: "float",
        FieldDescriptor.TYPE_INT32: "int32",
        FieldDescriptor.TYPE_INT64: "int64",
        FieldDescriptor.TYPE_BOOL: "bool",
        FieldDescriptor.TYPE_STRING: "string",
    }
    text = _proto_text_fields()
    assert set(text) == set(OFFICIAL)
    for name, cls in OFFICIAL.items():
        runtime = {}
        for f in cls.DESCRIPTOR.fields:
            if f.type in (FieldDescriptor.TYPE_MESSAGE, FieldDescriptor.TYPE_ENUM):
                ftype = (f.message_type or f.enum_type).name
            else:
                ftype = scalar[f.type]
            label = "repeated" if f.is_repeated else "optional"
            runtime[f.name] = (label, ftype, f.number)
        assert runtime == text[name], name
    scenario_numbers = {f.number for f in SCENARIO_CLASS.DESCRIPTOR.fields}
    assert 12 not in scenario_numbers and 13 not in scenario_numbers


# --------------------------------------------------------------------------------------------
# the fast paths: vertices read in place, objects built without __init__, stop points


def _geometry(payload: bytes) -> list[tuple[str, object, int]]:
    """(kind, view message, vertex count) of every polyline and polygon feature, as the decoder lists them."""
    view = womd.SCENARIO_VIEW_CLASS.FromString(payload)
    out = []
    for feature in view.map_features:
        kind = feature.WhichOneof("feature_data")
        if kind in womd._VERTEX_TAGS:
            data = getattr(feature, kind)
            out.append((kind, data, len(data.polygon if kind in womd._POLYGON_KINDS else data.polyline)))
    return out


def _decode_without_fast_paths(payload: bytes, monkeypatch: pytest.MonkeyPatch) -> Scenario:
    """The same record through the element-by-element path and the plain dataclass constructors."""
    with monkeypatch.context() as patch:
        patch.setattr(womd, "_vertex_runs", lambda geometry: None)
        for name, cls in (
            ("_make_boundary", BoundarySegment),
            ("_make_neighbor", LaneNeighbor),
            ("_make_lane", Lane),
            ("_make_polyline", Polyline),
            ("_make_polygon", Polygon),
            ("_make_stop_sign", StopSign),
            ("_make_light", TrafficLight),
        ):
            patch.setattr(womd, name, cls)
        return decode_scenario(payload, "x")


def _field_sets_complete(obj: object, seen: set[int]) -> None:
    """Every dataclass instance reachable from ``obj`` holds exactly its declared fields."""
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        names = {f.name for f in dataclasses.fields(obj)}
        assert set(vars(obj)) == names, type(obj).__name__
        for name in names:
            _field_sets_complete(getattr(obj, name), seen)
    elif isinstance(obj, (tuple, list)):
        for item in obj:
            _field_sets_complete(item, seen)


def test_real_sample_takes_the_fast_paths_and_they_change_nothing(
    real_payload: bytes, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert womd._vertex_runs(_geometry(real_payload)) is not None
    fast = decode_scenario(real_payload, "x")
    _field_sets_complete(fast, set())
    assert scenario_differences(fast, _decode_without_fast_paths(real_payload, monkeypatch)) == []


def _proto_with_odd_vertices(case: str) -> object:
    msg = make_scenario_proto("odd", 3, num_tracks=3, steps=4)
    lanes = [f for f in msg.map_features if f.WhichOneof("feature_data") == "lane"]
    if case == "missing_z":  # an 18-byte vertex among 27-byte ones: not one stride
        point = lanes[1].lane.polyline.add()
        point.x, point.y = 1.5, -2.5
    elif case == "unknown_in_lane":  # re-serialized after the known fields: no obstacle
        lanes[0].lane.MergeFromString(b"\xa8\x06\x05")
    elif case == "unknown_in_vertex":  # one vertex two bytes longer: not one stride
        lanes[0].lane.polyline[0].MergeFromString(b"\x20\x07")
    elif case == "empty_geometry":  # a road line without vertices
        empty = msg.map_features.add()
        empty.id = 77
        empty.road_line.type = 3
    elif case == "empty_vertices":  # every vertex an empty message (all coordinates unset)
        for feature in msg.map_features:
            kind = feature.WhichOneof("feature_data")
            data = getattr(feature, kind)
            points = data.polygon if kind in womd._POLYGON_KINDS else getattr(data, "polyline", None)
            if points is not None:
                for point in points:
                    point.Clear()
    elif case == "no_scalars":  # a lane with neither speed limit nor type
        bare = msg.map_features.add()
        bare.id = 78
        for k in range(3):
            point = bare.lane.polyline.add()
            point.x, point.y, point.z = float(k), 2.0 * k, 0.5
    return msg


@pytest.mark.parametrize(
    "case",
    ["missing_z", "unknown_in_lane", "unknown_in_vertex", "empty_geometry", "empty_vertices", "no_scalars"],
)
def test_vertex_fast_path_and_fallback_agree_with_the_reference(
    case: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    msg = _proto_with_odd_vertices(case)
    payload = msg.SerializeToString()
    located = womd._vertex_runs(_geometry(payload))
    assert (located is None) == (case in ("missing_z", "unknown_in_vertex"))
    scenario = decode_scenario(payload, "x")
    assert_matches_reference(scenario, reference_decode(msg))
    assert scenario_differences(scenario, _decode_without_fast_paths(payload, monkeypatch)) == []


def test_stop_points_follow_protobuf_merging_and_malformed_ones_are_named() -> None:
    msg = make_scenario_proto("sp", 0, num_tracks=3, steps=3)
    last = msg.dynamic_map_states[2].lane_states[0]  # lane 1's last entry
    # A second stop_point on the wire is merged into the first: x from the first, y from both.
    point = OFFICIAL["MapPoint"](y=-7.0).SerializeToString()
    last.MergeFromString(b"\x1a" + bytes([len(point)]) + point)
    scenario = decode_scenario(msg.SerializeToString())
    expected = SIGNAL_STATE_CLASS.FromString(last.SerializeToString()).stop_point
    assert (
        scenario.traffic_lights[0].stop_point.tolist()
        == [expected.x, expected.y, expected.z]
        == [12.0, -7.0, 0.5]
    )
    with pytest.raises(ScenarioFormatError, match=r"traffic signal state \d+: malformed protobuf"):
        womd._stop_point(b"\x1a\x05\x09\x00", "scenario 'sp': traffic signal state 3")


@settings(max_examples=40, deadline=None)
@given(_state_messages(), st.integers(0, 3), st.integers(0, 5))
def test_decode_run_reads_evenly_spaced_elements_like_decode_flat(
    messages: list[bytes], gap: int, lead: int
) -> None:
    width = len(messages[0])
    parts = [m for m in messages if len(m) == width]
    fields = {2: "f8", 3: "f8", 5: "f4", 11: "varint"}
    # Each element after ``gap`` filler bytes (as a field header sits before it in its parent).
    buffer = np.frombuffer(b"\xee" * lead + b"".join(b"\xee" * gap + p for p in parts), dtype=np.uint8)
    got = decode_run(buffer, lead + gap, width + gap, len(parts), width, fields, OBJECT_STATE_CLASS, "state")
    want = decode_flat(parts, fields, OBJECT_STATE_CLASS, "state")
    for number in fields:
        np.testing.assert_array_equal(got.values[number], want.values[number])
        np.testing.assert_array_equal(got.present[number], want.present[number])


def test_decode_run_rejects_a_run_that_does_not_fit() -> None:
    buffer = np.zeros(20, dtype=np.uint8)
    # The project's own error (the CLI shows it as a message, not a traceback), naming the field.
    with pytest.raises(ScenarioFormatError, match="state: 3 elements .* do not fit"):
        decode_run(buffer, 2, 9, 3, 9, {1: "varint"}, OBJECT_STATE_CLASS, "state")
