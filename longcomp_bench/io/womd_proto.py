"""Protobuf classes for WOMD ``Scenario`` records, built at runtime (no protoc, no TensorFlow).

Two schemas for the same bytes live in a private descriptor pool:

* ``waymo.open_dataset.*`` mirrors ``womd_scenario.proto`` (the official field numbers and
  types, lidar and camera fields left out). ``SCENARIO_CLASS`` parses a record into the
  familiar message tree (``msg.tracks[0].states[0].center_x``).
* ``longcomp_bench.womd_view.*`` is a wire-compatible *view* for fast decoding: the repeated
  small messages that dominate a record (``ObjectState``, ``MapPoint`` in polylines and
  polygons, ``TrafficSignalLaneState``, a lane's ``LaneNeighbor`` and ``BoundarySegment``
  lists) are declared ``repeated bytes``, so the runtime hands back each element's raw
  bytes instead of one Python message object per element. ``longcomp_bench.io.womd`` then
  decodes those bytes column-wise with numpy. A length-delimited submessage and a ``bytes``
  field share wire type 2, so both schemas read every record identically.

The pool is private, so an installed ``waymo_open_dataset`` package (which registers the same
full names in the default pool) never clashes with it.
"""

from __future__ import annotations

from typing import Any, Final

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_F = descriptor_pb2.FieldDescriptorProto
OFFICIAL_PACKAGE: Final = "waymo.open_dataset"
VIEW_PACKAGE: Final = "longcomp_bench.womd_view"

# (name, number, label, type, type_name or "", packed)
_Field = tuple[str, int, int, int, str, bool]
_OPT: Final = _F.LABEL_OPTIONAL
_REP: Final = _F.LABEL_REPEATED

ENUMS: Final[dict[str, tuple[str, ...]]] = {
    "Track.ObjectType": ("TYPE_UNSET", "TYPE_VEHICLE", "TYPE_PEDESTRIAN", "TYPE_CYCLIST", "TYPE_OTHER"),
    "TrafficSignalLaneState.State": (
        "LANE_STATE_UNKNOWN",
        "LANE_STATE_ARROW_STOP",
        "LANE_STATE_ARROW_CAUTION",
        "LANE_STATE_ARROW_GO",
        "LANE_STATE_STOP",
        "LANE_STATE_CAUTION",
        "LANE_STATE_GO",
        "LANE_STATE_FLASHING_STOP",
        "LANE_STATE_FLASHING_CAUTION",
    ),
    "RequiredPrediction.DifficultyLevel": ("NONE", "LEVEL_1", "LEVEL_2"),
    "LaneCenter.LaneType": ("TYPE_UNDEFINED", "TYPE_FREEWAY", "TYPE_SURFACE_STREET", "TYPE_BIKE_LANE"),
    "RoadEdge.RoadEdgeType": ("TYPE_UNKNOWN", "TYPE_ROAD_EDGE_BOUNDARY", "TYPE_ROAD_EDGE_MEDIAN"),
    "RoadLine.RoadLineType": (
        "TYPE_UNKNOWN",
        "TYPE_BROKEN_SINGLE_WHITE",
        "TYPE_SOLID_SINGLE_WHITE",
        "TYPE_SOLID_DOUBLE_WHITE",
        "TYPE_BROKEN_SINGLE_YELLOW",
        "TYPE_BROKEN_DOUBLE_YELLOW",
        "TYPE_SOLID_SINGLE_YELLOW",
        "TYPE_SOLID_DOUBLE_YELLOW",
        "TYPE_PASSING_DOUBLE_YELLOW",
    ),
}


def _opt(name: str, number: int, ftype: int, type_name: str = "") -> _Field:
    return (name, number, _OPT, ftype, type_name, False)


def _rep(name: str, number: int, ftype: int, type_name: str = "", packed: bool = False) -> _Field:
    return (name, number, _REP, ftype, type_name, packed)


_D, _FL, _I32, _I64, _B, _S, _BY = (
    _F.TYPE_DOUBLE,
    _F.TYPE_FLOAT,
    _F.TYPE_INT32,
    _F.TYPE_INT64,
    _F.TYPE_BOOL,
    _F.TYPE_STRING,
    _F.TYPE_BYTES,
)
_E, _M = _F.TYPE_ENUM, _F.TYPE_MESSAGE
_P = "." + OFFICIAL_PACKAGE + "."  # prefix of official type names

# Official messages, in womd_scenario.proto order. Oneof members are marked in _ONEOFS.
OFFICIAL_MESSAGES: Final[dict[str, tuple[_Field, ...]]] = {
    "MapPoint": (_opt("x", 1, _D), _opt("y", 2, _D), _opt("z", 3, _D)),
    "ObjectState": (
        _opt("center_x", 2, _D),
        _opt("center_y", 3, _D),
        _opt("center_z", 4, _D),
        _opt("length", 5, _FL),
        _opt("width", 6, _FL),
        _opt("height", 7, _FL),
        _opt("heading", 8, _FL),
        _opt("velocity_x", 9, _FL),
        _opt("velocity_y", 10, _FL),
        _opt("valid", 11, _B),
    ),
    "Track": (
        _opt("id", 1, _I32),
        _opt("object_type", 2, _E, _P + "Track.ObjectType"),
        _rep("states", 3, _M, _P + "ObjectState"),
    ),
    "TrafficSignalLaneState": (
        _opt("lane", 1, _I64),
        _opt("state", 2, _E, _P + "TrafficSignalLaneState.State"),
        _opt("stop_point", 3, _M, _P + "MapPoint"),
    ),
    "DynamicMapState": (_rep("lane_states", 1, _M, _P + "TrafficSignalLaneState"),),
    "RequiredPrediction": (
        _opt("track_index", 1, _I32),
        _opt("difficulty", 2, _E, _P + "RequiredPrediction.DifficultyLevel"),
    ),
    "BoundarySegment": (
        _opt("lane_start_index", 1, _I32),
        _opt("lane_end_index", 2, _I32),
        _opt("boundary_feature_id", 3, _I64),
        _opt("boundary_type", 4, _E, _P + "RoadLine.RoadLineType"),
    ),
    "LaneNeighbor": (
        _opt("feature_id", 1, _I64),
        _opt("self_start_index", 2, _I32),
        _opt("self_end_index", 3, _I32),
        _opt("neighbor_start_index", 4, _I32),
        _opt("neighbor_end_index", 5, _I32),
        _rep("boundaries", 6, _M, _P + "BoundarySegment"),
    ),
    "LaneCenter": (
        _opt("speed_limit_mph", 1, _D),
        _opt("type", 2, _E, _P + "LaneCenter.LaneType"),
        _opt("interpolating", 3, _B),
        _rep("polyline", 8, _M, _P + "MapPoint"),
        _rep("entry_lanes", 9, _I64, packed=True),
        _rep("exit_lanes", 10, _I64, packed=True),
        _rep("left_neighbors", 11, _M, _P + "LaneNeighbor"),
        _rep("right_neighbors", 12, _M, _P + "LaneNeighbor"),
        _rep("left_boundaries", 13, _M, _P + "BoundarySegment"),
        _rep("right_boundaries", 14, _M, _P + "BoundarySegment"),
    ),
    "RoadEdge": (_opt("type", 1, _E, _P + "RoadEdge.RoadEdgeType"), _rep("polyline", 2, _M, _P + "MapPoint")),
    "RoadLine": (_opt("type", 1, _E, _P + "RoadLine.RoadLineType"), _rep("polyline", 2, _M, _P + "MapPoint")),
    "StopSign": (_rep("lane", 1, _I64), _opt("position", 2, _M, _P + "MapPoint")),
    "Crosswalk": (_rep("polygon", 1, _M, _P + "MapPoint"),),
    "SpeedBump": (_rep("polygon", 1, _M, _P + "MapPoint"),),
    "Driveway": (_rep("polygon", 1, _M, _P + "MapPoint"),),
    "MapFeature": (
        _opt("id", 1, _I64),
        _opt("lane", 3, _M, _P + "LaneCenter"),
        _opt("road_line", 4, _M, _P + "RoadLine"),
        _opt("road_edge", 5, _M, _P + "RoadEdge"),
        _opt("stop_sign", 7, _M, _P + "StopSign"),
        _opt("crosswalk", 8, _M, _P + "Crosswalk"),
        _opt("speed_bump", 9, _M, _P + "SpeedBump"),
        _opt("driveway", 10, _M, _P + "Driveway"),
    ),
    "Scenario": (
        _opt("scenario_id", 5, _S),
        _rep("timestamps_seconds", 1, _D),
        _opt("current_time_index", 10, _I32),
        _rep("tracks", 2, _M, _P + "Track"),
        _rep("dynamic_map_states", 7, _M, _P + "DynamicMapState"),
        _rep("map_features", 8, _M, _P + "MapFeature"),
        _opt("sdc_track_index", 6, _I32),
        _rep("objects_of_interest", 4, _I32),
        _rep("tracks_to_predict", 11, _M, _P + "RequiredPrediction"),
    ),
}
MAP_FEATURE_KINDS: Final = (
    "lane",
    "road_line",
    "road_edge",
    "stop_sign",
    "crosswalk",
    "speed_bump",
    "driveway",
)
_ONEOFS: Final[dict[str, tuple[str, tuple[str, ...]]]] = {"MapFeature": ("feature_data", MAP_FEATURE_KINDS)}


def _view_messages() -> dict[str, tuple[_Field, ...]]:
    """The view schema: official messages with fixed-layout submessage lists turned into bytes."""
    v = "." + VIEW_PACKAGE + "."

    def swap(fields: tuple[_Field, ...], raw: set[str], retype: dict[str, str]) -> tuple[_Field, ...]:
        out = []
        for name, number, label, ftype, type_name, packed in fields:
            if name in raw:
                out.append((name, number, label, _BY, "", False))
            elif name in retype:
                out.append((name, number, label, ftype, v + retype[name], packed))
            else:
                out.append((name, number, label, ftype, type_name, packed))
        return tuple(out)

    off = OFFICIAL_MESSAGES
    return {
        "Track": swap(off["Track"], {"states"}, {}),
        "LaneCenter": swap(
            off["LaneCenter"],
            {"polyline", "left_neighbors", "right_neighbors", "left_boundaries", "right_boundaries"},
            {},
        ),
        "RoadLine": swap(off["RoadLine"], {"polyline"}, {}),
        "RoadEdge": swap(off["RoadEdge"], {"polyline"}, {}),
        "Polygon": swap(off["Crosswalk"], {"polygon"}, {}),
        "MapFeature": swap(
            off["MapFeature"],
            set(),
            {
                "lane": "LaneCenter",
                "road_line": "RoadLine",
                "road_edge": "RoadEdge",
                "crosswalk": "Polygon",
                "speed_bump": "Polygon",
                "driveway": "Polygon",
            },
        ),
        "DynamicMapState": swap(off["DynamicMapState"], {"lane_states"}, {}),
        "Scenario": swap(
            off["Scenario"],
            set(),
            {"tracks": "Track", "map_features": "MapFeature", "dynamic_map_states": "DynamicMapState"},
        ),
    }


def _file_proto(
    file_name: str, package: str, messages: dict[str, tuple[_Field, ...]], with_enums: bool, deps: list[str]
) -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name=file_name, package=package, syntax="proto2")
    fdp.dependency.extend(deps)
    enums_by_owner: dict[str, list[tuple[str, tuple[str, ...]]]] = {}
    if with_enums:
        for full, values in ENUMS.items():
            owner, enum_name = full.split(".")
            enums_by_owner.setdefault(owner, []).append((enum_name, values))
    for msg_name, fields in messages.items():
        mdp = fdp.message_type.add(name=msg_name)
        for enum_name, values in enums_by_owner.get(msg_name, []):
            edp = mdp.enum_type.add(name=enum_name)
            for number, value_name in enumerate(values):
                edp.value.add(name=value_name, number=number)
        oneof_name, oneof_members = _ONEOFS.get(msg_name, ("", ()))
        if oneof_name:
            mdp.oneof_decl.add(name=oneof_name)
        for name, number, label, ftype, type_name, packed in fields:
            fld = mdp.field.add(name=name, number=number, label=label, type=ftype)
            if type_name:
                fld.type_name = type_name
            if packed:
                fld.options.packed = True
            if name in oneof_members:
                fld.oneof_index = 0
    return fdp


def _build() -> tuple[descriptor_pool.DescriptorPool, dict[str, Any], dict[str, Any]]:
    pool = descriptor_pool.DescriptorPool()
    official_file = "longcomp_bench/io/womd_scenario.proto"
    pool.Add(_file_proto(official_file, OFFICIAL_PACKAGE, OFFICIAL_MESSAGES, True, []))
    pool.Add(
        _file_proto(
            "longcomp_bench/io/womd_view.proto", VIEW_PACKAGE, _view_messages(), False, [official_file]
        )
    )
    official = {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{OFFICIAL_PACKAGE}.{name}"))
        for name in OFFICIAL_MESSAGES
    }
    view = {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{VIEW_PACKAGE}.{name}"))
        for name in _view_messages()
    }
    return pool, official, view


POOL, OFFICIAL, VIEW = _build()
SCENARIO_CLASS: Final = OFFICIAL["Scenario"]
SCENARIO_VIEW_CLASS: Final = VIEW["Scenario"]
OBJECT_STATE_CLASS: Final = OFFICIAL["ObjectState"]
LANE_NEIGHBOR_CLASS: Final = OFFICIAL["LaneNeighbor"]
BOUNDARY_SEGMENT_CLASS: Final = OFFICIAL["BoundarySegment"]
MAP_POINT_CLASS: Final = OFFICIAL["MapPoint"]
SIGNAL_STATE_CLASS: Final = OFFICIAL["TrafficSignalLaneState"]
