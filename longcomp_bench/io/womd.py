"""Raw Waymo Open Motion Dataset (WOMD) ``Scenario`` records -> ``Scenario``, without TensorFlow.

Reading: ``read_womd_tfrecord`` streams a TFRecord shard (both checksums verified, see
``longcomp_bench.io.tfrecord``) and decodes each record with the protobuf runtime and
runtime-built descriptors (``longcomp_bench.io.womd_proto``). Lidar and camera fields are not
declared, so the runtime skips them. Per-element data (track states, polyline vertices,
signal states) is decoded column-wise by ``longcomp_bench.io.womd_wire``; nothing creates one
Python object per track state, and vertices are read in place from their features' bytes
(see "locating vertices" below). The few thousand model objects per scenario (boundary
segments, neighbours, lanes) are built with ``longcomp_bench.io.objects.frozen_factory``.

Conventions of the result follow ScenarioNet's WOMD converter: type strings ``VEHICLE``,
``LANE_SURFACE_STREET``, ``ROAD_LINE_SOLID_SINGLE_WHITE``, ``ROAD_EDGE_BOUNDARY``,
``CROSSWALK``...; every id a string; positions float64 in metres. Where the proto leaves a
field unset: ``speed_limit_mph`` becomes NaN (unknown) and ``sdc_index`` -1; other fields take
their proto2 default. Duplicate ``tracks_to_predict`` entries collapse to the first, as
ScenarioNet's dict keyed by track id does. Map features of a kind this schema does not know
(a future ``MapFeature`` oneof member) are skipped like the unknown fields they are.

Converting: ``convert_womd`` writes one ScenarioNet sub-database per input file (named after
the file, with a done marker), then a root summary and mapping over all of them. The done
marker pins the shard to the sha256 of its input file's content (hashed in the worker, streamed)
and the conversion options, so a resumed job skips exactly the shards whose input is unchanged
and rebuilds, with a note on stderr, those whose input changed. Each shard depends only on its
own input, so the database is byte-identical whatever the executor or worker count. Until the
root summary is written, the output holds ``longcomp_incomplete.json`` and readers
(``read_database``, hence ``characterize``) refuse it with how to resume. An empty input (no
records) is refused, naming it. Each scenario is validated once, here, naming file and record;
the writer then trusts it. A shard's files are flushed to disk together, once, before its
summary and done marker.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from google.protobuf.message import DecodeError

from longcomp_bench.core.shards import Fingerprint, run_shard
from longcomp_bench.errors import ConfigError, ScenarioFormatError
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.database import INCOMPLETE_MARKER, SHARD_DONE_MARKER, merge_databases, write_database
from longcomp_bench.io.objects import frozen_factory
from longcomp_bench.io.scenario import (
    LANE_TYPES,
    OBJECT_TYPES,
    ROAD_EDGE_TYPES,
    ROAD_LINE_TYPES,
    SIGNAL_STATES,
    BoundarySegment,
    Lane,
    LaneNeighbor,
    MapFeatures,
    Polygon,
    Polyline,
    Scenario,
    StopSign,
    Tracks,
    TrafficLight,
)
from longcomp_bench.io.tfrecord import iter_records
from longcomp_bench.io.validate import validate_scenario
from longcomp_bench.io.womd_proto import (
    BOUNDARY_SEGMENT_CLASS,
    LANE_NEIGHBOR_CLASS,
    MAP_POINT_CLASS,
    OBJECT_STATE_CLASS,
    SCENARIO_CLASS,
    SCENARIO_VIEW_CLASS,
    SIGNAL_STATE_CLASS,
)
from longcomp_bench.io.womd_wire import WIRE_LENGTH, decode_flat, decode_run
from longcomp_bench.parallel import Executor, SequentialExecutor

__all__ = [
    "DATASET_NAME",
    "DEFAULT_VERSION",
    "DONE_MARKER",
    "convert_womd",
    "decode_scenario",
    "parse_scenario_proto",
    "proto_to_scenario",
    "read_womd_tfrecord",
    "shard_dir_name",
]

DATASET_NAME: Final = "waymo"
DEFAULT_VERSION: Final = "v1.2"  # ScenarioNet's default WOMD version string
DONE_MARKER: Final = SHARD_DONE_MARKER  # written last into a finished shard folder
# Version of the shard builder; bump it when the same input would now give other files.
SHARD_FORMAT: Final = 2

# Field number -> kind, for the column decoder (numbers from womd_scenario.proto).
_STATE_FIELDS: Final = {
    2: "f8",
    3: "f8",
    4: "f8",  # center_x, center_y, center_z
    5: "f4",
    6: "f4",
    7: "f4",  # length, width, height
    8: "f4",  # heading
    9: "f4",
    10: "f4",  # velocity_x, velocity_y
    11: "varint",  # valid
}
_POINT_FIELDS: Final = {1: "f8", 2: "f8", 3: "f8"}  # MapPoint x, y, z
_SIGNAL_FIELDS: Final = {1: "varint", 2: "varint"}  # lane, state (stop_point: see _decode_traffic_lights)
# BoundarySegment: lane_start_index, lane_end_index, boundary_feature_id, boundary_type.
_BOUNDARY_FIELDS: Final = {1: "varint", 2: "varint", 3: "varint", 4: "varint"}
# LaneNeighbor: feature_id, self start/end, neighbor start/end, boundaries (repeated).
_NEIGHBOR_FIELDS: Final = {1: "varint", 2: "varint", 3: "varint", 4: "varint", 5: "varint", 6: "messages"}
_POLYLINE_KINDS: Final = ("lane", "road_line", "road_edge")
# Tag of the vertex field of each geometry kind: LaneCenter.polyline (8), RoadLine/RoadEdge.polyline
# (2), Crosswalk/SpeedBump/Driveway.polygon (1).
_VERTEX_TAGS: Final = {
    "lane": (8 << 3) | WIRE_LENGTH,
    "road_line": (2 << 3) | WIRE_LENGTH,
    "road_edge": (2 << 3) | WIRE_LENGTH,
    "crosswalk": (1 << 3) | WIRE_LENGTH,
    "speed_bump": (1 << 3) | WIRE_LENGTH,
    "driveway": (1 << 3) | WIRE_LENGTH,
}
_POLYGON_KINDS: Final = {"crosswalk": "CROSSWALK", "speed_bump": "SPEED_BUMP", "driveway": "DRIVEWAY"}
_OBJECT_TYPE_NAMES: Final = np.array(OBJECT_TYPES)
_SIGNAL_STATE_NAMES: Final = np.array(SIGNAL_STATES)
_SHARD_NAME_UNSAFE: Final = re.compile(r"[^A-Za-z0-9._-]")
# Model objects are built by the thousand per scenario; see longcomp_bench.io.objects.
_make_boundary: Final = frozen_factory(BoundarySegment)
_make_neighbor: Final = frozen_factory(LaneNeighbor)
_make_lane: Final = frozen_factory(Lane)
_make_polyline: Final = frozen_factory(Polyline)
_make_polygon: Final = frozen_factory(Polygon)
_make_stop_sign: Final = frozen_factory(StopSign)
_make_light: Final = frozen_factory(TrafficLight)


# --------------------------------------------------------------------------------------------
# decoding


def parse_scenario_proto(payload: bytes) -> Any:
    """Parse one record into the full ``waymo.open_dataset.Scenario`` message tree.

    This is the familiar message API (``msg.tracks[0].states[0].center_x``); for conversion,
    ``decode_scenario`` is faster because it never builds per-state message objects.

    Raises:
        ScenarioFormatError: the bytes are not a valid protobuf message.
    """
    try:
        return SCENARIO_CLASS.FromString(payload)
    except DecodeError as exc:
        raise ScenarioFormatError(
            f"record of {len(payload)} bytes is not a valid Scenario proto: {exc}"
        ) from exc


def decode_scenario(payload: bytes, source_file: str = "", *, version: str = DEFAULT_VERSION) -> Scenario:
    """Decode one serialized WOMD ``Scenario`` record into a ``Scenario``.

    Args:
        payload: the record bytes (one TFRecord payload).
        source_file: recorded in ``extra_metadata["source_file"]`` and in error messages.
        version: the dataset version string (ScenarioNet's ``version``; WOMD records carry none).

    Raises:
        ScenarioFormatError: malformed bytes, or content inconsistent with the format (track
            without one state per timestamp, index out of range, ...), naming the scenario.
    """
    try:
        view = SCENARIO_VIEW_CLASS.FromString(payload)
    except DecodeError as exc:
        where = f"{source_file}: " if source_file else ""
        raise ScenarioFormatError(f"{where}record is not a valid Scenario proto: {exc}") from exc
    return _view_to_scenario(view, source_file, version)


def proto_to_scenario(msg: Any, source_file: str = "", *, version: str = DEFAULT_VERSION) -> Scenario:
    """Convert a parsed ``Scenario`` message (from ``parse_scenario_proto``) into a ``Scenario``.

    The message is re-serialized (in C, a fraction of the decoding cost) and read through the
    column-wise view, so both entry points give identical results.
    """
    if isinstance(msg, SCENARIO_VIEW_CLASS):
        return _view_to_scenario(msg, source_file, version)
    if not hasattr(msg, "SerializeToString") or msg.DESCRIPTOR.name != "Scenario":
        raise ScenarioFormatError(f"expected a WOMD Scenario message, got {type(msg).__name__}")
    return decode_scenario(msg.SerializeToString(), source_file, version=version)


def read_womd_tfrecord(
    path: str | os.PathLike[str], *, version: str = DEFAULT_VERSION, check_crc: bool = True
) -> Iterator[Scenario]:
    """Stream the scenarios of one WOMD TFRecord shard, in file order.

    ``extra_metadata["source_file"]`` is the file name (not the full path), so a database does
    not depend on where its inputs were stored.

    Raises:
        TFRecordError: a corrupt or truncated record (file and byte offset named); nothing
            after it is yielded.
        ScenarioFormatError: a record that is not a valid Scenario, naming file and record.
    """
    path = Path(path)
    for index, payload in enumerate(iter_records(path, check_crc=check_crc)):
        try:
            yield decode_scenario(payload, path.name, version=version)
        except ScenarioFormatError as exc:
            raise ScenarioFormatError(f"{path}: record {index}: {exc}") from exc


def _view_to_scenario(view: Any, source_file: str, version: str) -> Scenario:
    scenario_id = view.scenario_id
    src = f"scenario {scenario_id!r}" + (f" of {source_file}" if source_file else "")
    if not scenario_id and not len(view.tracks):
        raise ScenarioFormatError(
            f"{src}: record has neither a scenario_id nor tracks; not a WOMD Scenario "
            "(a tf.Example file from the tf_example/ folders?)"
        )
    timestamps = np.asarray(view.timestamps_seconds, dtype=np.float64)
    steps = int(timestamps.shape[0])
    tracks = _decode_tracks(view.tracks, steps, src)
    count = tracks.num_tracks

    sdc_index = int(view.sdc_track_index) if view.HasField("sdc_track_index") else -1
    if not -1 <= sdc_index < count:
        raise ScenarioFormatError(f"{src}: sdc_track_index {sdc_index} is outside [0, {count})")
    predict = view.tracks_to_predict
    t2p = np.fromiter((p.track_index for p in predict), dtype=np.int64, count=len(predict))
    difficulty = np.fromiter((p.difficulty for p in predict), dtype=np.int64, count=len(predict))
    if t2p.size and (t2p.min() < 0 or t2p.max() >= count):
        raise ScenarioFormatError(f"{src}: tracks_to_predict indices {t2p.tolist()} are outside [0, {count})")
    _, first = np.unique(t2p, return_index=True)
    keep = np.sort(first)
    return Scenario(
        scenario_id=scenario_id,
        dataset=DATASET_NAME,
        version=version,
        timestamps=timestamps,
        current_time_index=int(view.current_time_index),
        tracks=tracks,
        map=_decode_map(view.map_features, src),
        traffic_lights=_decode_traffic_lights(view.dynamic_map_states, steps, src),
        sdc_index=sdc_index,
        tracks_to_predict=t2p[keep],
        tracks_to_predict_difficulty=difficulty[keep],
        objects_of_interest=tuple(str(i) for i in view.objects_of_interest),
        extra_metadata={"source_file": source_file},
    )


# --------------------------------------------------------------------------------------------
# locating vertices inside their features' bytes
#
# The vertices of polylines and polygons (about 20,000 per record) are the largest repeated
# field. Instead of one bytes object per vertex (the view's ``repeated bytes``), the features
# are re-serialized (C, canonical field order) and the vertices located in those bytes with
# numpy, then decoded in place by ``womd_wire.decode_run``. The location is a proof, not a
# guess: the scalar fields before the run are checked to be exactly the ones the feature has
# set, and from there every vertex header (tag, one-byte length) is checked in turn, for
# exactly as many vertices as the runtime counts. Anything else (multi-byte lengths, vertices
# of different lengths, another field order) returns None, and the caller takes the
# element-by-element path.


def _run_start(kind: str, data: Any, serialized: bytes) -> int:
    """Offset of the first vertex in a re-serialized polyline or polygon; -1 if not as expected.

    Before the vertices come only the feature's scalar fields (lanes: speed limit, type,
    interpolating; road lines and edges: type), each checked to be there exactly when set.
    """
    position = 0
    if kind == "lane":
        if data.HasField("speed_limit_mph"):
            if serialized[0] != 0x09:
                return -1
            position = 9
        for name, tag in (("type", 0x10), ("interpolating", 0x18)):
            if data.HasField(name):
                if serialized[position] != tag or serialized[position + 1] >= 0x80:
                    return -1
                position += 2
    elif kind in ("road_line", "road_edge") and data.HasField("type"):
        if serialized[0] != 0x08 or serialized[1] >= 0x80:
            return -1
        position = 2
    return position


def _vertex_runs(geometry: list[tuple[str, Any, int]]) -> tuple[np.ndarray, int, int] | None:
    """Every feature's vertices, as they lie in its bytes, back to back; None if not located.

    Args:
        geometry: (kind, view message, vertex count) per polyline or polygon feature.

    Returns:
        (buffer, width, count): ``buffer`` holds each of the ``count`` vertices as header (tag,
        length byte) + ``width`` bytes, every vertex of every feature, in order; None unless
        all vertices share one length below 128 (x, y, z set: the rule) and every header
        checks out.
    """
    runs = []
    tags = []
    width = -1
    try:
        for kind, data, count in geometry:
            if count == 0:
                continue
            text = data.SerializeToString()
            start = _run_start(kind, data, text)
            if start < 0:
                return None
            if width < 0:
                width = text[start + 1]
            runs.append(text[start : start + count * (width + 2)])
            tags.append(_VERTEX_TAGS[kind])
    except IndexError:  # a scalar field said to be set but not in the bytes
        return None
    buffer = np.frombuffer(b"".join(runs), dtype=np.uint8)
    if not runs:
        return buffer, 0, 0
    stride = width + 2
    counts = [count for _, _, count in geometry if count]
    if width >= 0x80 or buffer.size != stride * sum(counts):
        return None  # a long vertex, or a run cut short by the end of its feature
    headers = buffer.reshape(-1, stride)[:, :2]
    if not (
        (headers[:, 0] == np.repeat(np.asarray(tags, dtype=np.uint8), counts)).all()
        and (headers[:, 1] == width).all()
    ):
        return None
    return buffer, width, sum(counts)


def _decode_tracks(tracks: Any, steps: int, src: str) -> Tracks:
    """All track states, decoded column-wise: (A, T, ...) float64 arrays."""
    count = len(tracks)
    ids = np.array([str(t.id) for t in tracks], dtype=np.str_)
    type_codes = np.fromiter((t.object_type for t in tracks), dtype=np.int64, count=count)
    state_counts = np.fromiter((len(t.states) for t in tracks), dtype=np.int64, count=count)
    wrong = np.flatnonzero(state_counts != steps)
    if wrong.size:
        row = int(wrong[0])
        raise ScenarioFormatError(
            f"{src}: track {str(ids[row])!r} has {state_counts[row]} states, expected one per timestamp ({steps})"
        )
    parts = [state for track in tracks for state in track.states]
    cols = decode_flat(parts, _STATE_FIELDS, OBJECT_STATE_CLASS, f"{src}: track state").values
    return Tracks(
        ids=ids if count else np.zeros(0, dtype="<U1"),
        object_types=_OBJECT_TYPE_NAMES[type_codes] if count else np.zeros(0, dtype="<U1"),
        position=np.stack([cols[2], cols[3], cols[4]], axis=-1).reshape(count, steps, 3),
        heading=cols[8].astype(np.float64).reshape(count, steps),
        velocity=np.stack([cols[9], cols[10]], axis=-1).astype(np.float64).reshape(count, steps, 2),
        size=np.stack([cols[5], cols[6], cols[7]], axis=-1).astype(np.float64).reshape(count, steps, 3),
        valid=(cols[11] != 0).reshape(count, steps),
    )


def _int32(values: np.ndarray) -> list[int]:
    """Raw varints as the protobuf runtime reads an int32 field (low 32 bits, signed)."""
    return values.astype(np.int32).tolist()


def _enum_names(codes: np.ndarray, names: tuple[str, ...]) -> list[str]:
    """Enum names of raw codes; an unknown code reads as the default, as with a closed enum."""
    table = np.array(names)
    return table[np.where((codes >= 0) & (codes < len(names)), codes, 0)].tolist()


def _split(items: list[Any], counts: Sequence[int]) -> list[tuple[Any, ...]]:
    """Consecutive tuples of ``items`` of the given lengths."""
    out: list[tuple[Any, ...]] = []
    start = 0
    for count in counts:
        out.append(tuple(items[start : start + count]))
        start += count
    return out


def _boundaries(parts: list[bytes], src: str) -> list[BoundarySegment]:
    """``BoundarySegment`` objects of serialized boundary messages, decoded in one batch."""
    cols = decode_flat(parts, _BOUNDARY_FIELDS, BOUNDARY_SEGMENT_CLASS, f"{src}: lane boundary").values
    make = _make_boundary
    return [
        make(lane_start_index=a, lane_end_index=b, boundary_type=t, boundary_feature_id=f)
        for a, b, t, f in zip(
            _int32(cols[1]),
            _int32(cols[2]),
            _enum_names(cols[4], ROAD_LINE_TYPES),
            cols[3].astype(str).tolist(),
        )
    ]


def _lane_relations(
    neighbor_parts: list[bytes], boundary_parts: list[bytes], src: str
) -> tuple[list[LaneNeighbor], list[BoundarySegment]]:
    """Every lane's neighbours and boundary pieces, decoded in two batches."""
    cols = decode_flat(neighbor_parts, _NEIGHBOR_FIELDS, LANE_NEIGHBOR_CLASS, f"{src}: lane neighbour").values
    nested = [piece for pieces in cols[6] for piece in pieces]
    segments = _boundaries(boundary_parts + nested, src)
    per_neighbor = _split(segments[len(boundary_parts) :], [len(pieces) for pieces in cols[6]])
    make = _make_neighbor
    neighbors = [
        make(
            feature_id=f,
            self_start_index=a,
            self_end_index=b,
            neighbor_start_index=c,
            neighbor_end_index=d,
            boundaries=bounds,
        )
        for f, a, b, c, d, bounds in zip(
            cols[1].astype(str).tolist(),
            _int32(cols[2]),
            _int32(cols[3]),
            _int32(cols[4]),
            _int32(cols[5]),
            per_neighbor,
        )
    ]
    return neighbors, segments[: len(boundary_parts)]


def _points(parts: Sequence[bytes], what: str) -> np.ndarray:
    """(N, 3) float64 x, y, z of serialized ``MapPoint`` messages."""
    cols = decode_flat(parts, _POINT_FIELDS, MAP_POINT_CLASS, what).values
    return np.stack([cols[1], cols[2], cols[3]], axis=-1)


def _decode_map(features: Any, src: str) -> MapFeatures:
    """Static map features, in source order within each kind.

    Vertices of every polyline and polygon, and the neighbours and boundaries of every lane,
    are each decoded in one batch.
    """
    items: list[tuple[str, str, Any]] = []
    point_parts: list[bytes] = []
    point_counts: list[int] = []
    neighbor_parts: list[bytes] = []
    boundary_parts: list[bytes] = []
    neighbor_counts: list[int] = []  # per lane: left, then right
    boundary_counts: list[int] = []  # per lane: left, then right
    geometry: list[tuple[str, Any, int]] = []
    add_neighbors, add_boundaries = neighbor_parts.extend, boundary_parts.extend
    for feature in features:
        kind = feature.WhichOneof("feature_data")
        if kind is None:
            continue
        data = getattr(feature, kind)
        if kind == "lane":
            count = len(data.polyline)
            point_counts.append(count)
            geometry.append((kind, data, count))
            left, right = data.left_neighbors, data.right_neighbors
            add_neighbors(left)
            add_neighbors(right)
            neighbor_counts += (len(left), len(right))
            left, right = data.left_boundaries, data.right_boundaries
            add_boundaries(left)
            add_boundaries(right)
            boundary_counts += (len(left), len(right))
        elif kind in _POLYLINE_KINDS:
            count = len(data.polyline)
            point_counts.append(count)
            geometry.append((kind, data, count))
        elif kind in _POLYGON_KINDS:
            count = len(data.polygon)
            point_counts.append(count)
            geometry.append((kind, data, count))
        items.append((kind, str(feature.id), data))
    what = f"{src}: map point"
    located = _vertex_runs(geometry)
    if located is not None:
        buffer, width, count = located
        cols = decode_run(buffer, 2, width + 2, count, width, _POINT_FIELDS, MAP_POINT_CLASS, what).values
        vertices = np.stack([cols[1], cols[2], cols[3]], axis=-1)
    else:
        for kind, data, _ in geometry:
            point_parts.extend(data.polygon if kind in _POLYGON_KINDS else data.polyline)
        vertices = _points(point_parts, what)
    ends = np.cumsum(point_counts, dtype=np.int64).tolist()
    shapes = iter([vertices[end - count : end] for end, count in zip(ends, point_counts)])
    neighbors, boundaries = _lane_relations(neighbor_parts, boundary_parts, src)
    neighbor_lists = iter(_split(neighbors, neighbor_counts))
    boundary_lists = iter(_split(boundaries, boundary_counts))

    lanes: list[Lane] = []
    road_lines: list[Polyline] = []
    road_edges: list[Polyline] = []
    stop_signs: list[StopSign] = []
    polygons: dict[str, list[Polygon]] = {k: [] for k in _POLYGON_KINDS}
    make_lane, make_polyline, make_polygon = _make_lane, _make_polyline, _make_polygon
    nan = float("nan")
    for kind, fid, data in items:
        if kind == "lane":
            lanes.append(
                make_lane(
                    id=fid,
                    lane_type=LANE_TYPES[data.type],
                    polyline=next(shapes),
                    speed_limit_mph=float(data.speed_limit_mph) if data.HasField("speed_limit_mph") else nan,
                    entry_lanes=tuple(map(str, data.entry_lanes)),
                    exit_lanes=tuple(map(str, data.exit_lanes)),
                    left_neighbors=next(neighbor_lists),
                    right_neighbors=next(neighbor_lists),
                    left_boundaries=next(boundary_lists),
                    right_boundaries=next(boundary_lists),
                    interpolating=bool(data.interpolating),
                    extra={},
                )
            )
        elif kind == "road_line":
            road_lines.append(
                make_polyline(id=fid, kind=ROAD_LINE_TYPES[data.type], polyline=next(shapes), extra={})
            )
        elif kind == "road_edge":
            road_edges.append(
                make_polyline(id=fid, kind=ROAD_EDGE_TYPES[data.type], polyline=next(shapes), extra={})
            )
        elif kind == "stop_sign":
            position = data.position
            stop_signs.append(
                _make_stop_sign(
                    id=fid,
                    position=np.array([position.x, position.y, position.z], dtype=np.float64),
                    lanes=tuple(map(str, data.lane)),
                    extra={},
                )
            )
        else:
            polygons[kind].append(
                make_polygon(id=fid, kind=_POLYGON_KINDS[kind], polygon=next(shapes), extra={})
            )
    return MapFeatures(
        lanes=tuple(lanes),
        road_lines=tuple(road_lines),
        road_edges=tuple(road_edges),
        stop_signs=tuple(stop_signs),
        crosswalks=tuple(polygons["crosswalk"]),
        speed_bumps=tuple(polygons["speed_bump"]),
        driveways=tuple(polygons["driveway"]),
    )


def _last_occurrence(keys: np.ndarray) -> np.ndarray:
    """Indices of the last occurrence of each distinct key, sorted by key."""
    reversed_first = np.unique(keys[::-1], return_index=True)[1]
    return keys.size - 1 - reversed_first


def _stop_point(part: bytes, what: str) -> tuple[float, float, float]:
    """x, y, z of the stop point of one serialized ``TrafficSignalLaneState`` (0 when unset)."""
    try:
        point = SIGNAL_STATE_CLASS.FromString(part).stop_point
    except DecodeError as exc:
        raise ScenarioFormatError(f"{what}: malformed protobuf ({exc})") from exc
    return point.x, point.y, point.z


def _decode_traffic_lights(dynamic_states: Any, steps: int, src: str) -> tuple[TrafficLight, ...]:
    """One ``TrafficLight`` per signal-controlled lane, in order of first appearance.

    ``states`` holds the raw state name at each step ("" where the lane had no entry); the
    stop point is the one of the lane's last entry. A lane listed twice in one step keeps its
    last entry, as ScenarioNet's converter does.
    """
    if len(dynamic_states) > steps:
        raise ScenarioFormatError(f"{src}: {len(dynamic_states)} dynamic map states for {steps} timestamps")
    per_step = np.fromiter(
        (len(d.lane_states) for d in dynamic_states), dtype=np.int64, count=len(dynamic_states)
    )
    parts = [entry for d in dynamic_states for entry in d.lane_states]
    if not parts:
        return ()
    what = f"{src}: traffic signal state"
    cols = decode_flat(parts, _SIGNAL_FIELDS, SIGNAL_STATE_CLASS, what).values
    lane_ids = cols[1]
    codes = cols[2]
    # Like the protobuf runtime with a closed enum: an unknown state reads as the default.
    codes = np.where((codes >= 0) & (codes < len(SIGNAL_STATES)), codes, 0)
    step_of = np.repeat(np.arange(per_step.size), per_step)

    unique_lanes, first_index, inverse = np.unique(lane_ids, return_index=True, return_inverse=True)
    appearance = np.argsort(first_index, kind="stable")
    rank = np.empty_like(appearance)
    rank[appearance] = np.arange(appearance.size)
    light_row = rank[inverse]

    states = np.full((appearance.size, steps), "", dtype=_SIGNAL_STATE_NAMES.dtype)
    last = _last_occurrence(light_row * steps + step_of)
    states[light_row[last], step_of[last]] = _SIGNAL_STATE_NAMES[codes[last]]
    # Only the stop point of each light's last entry is kept, so only those few entries are
    # read in full, by the runtime (exact submessage semantics, merging included).
    last_entry = _last_occurrence(light_row).tolist()  # sorted by light row
    stop_points = np.array([_stop_point(parts[i], f"{what} {i}") for i in last_entry], dtype=np.float64)
    make = _make_light
    return tuple(
        make(
            lane_id=str(int(unique_lanes[appearance[row]])),
            stop_point=stop_points[row],
            states=states[row],
            extra={},
        )
        for row in range(appearance.size)
    )


# --------------------------------------------------------------------------------------------
# conversion job


def shard_dir_name(input_path: str | os.PathLike[str]) -> str:
    """Sub-database folder name of an input file: its file name, with unusual characters as ``_``."""
    return _SHARD_NAME_UNSAFE.sub("_", Path(input_path).name)


@dataclass(frozen=True)
class _ShardTask:
    source: str
    shard_dir: str
    version: str
    validate: bool
    progress: bool


def _shard_fingerprint(task: _ShardTask) -> str:
    """What a shard is built from: its input file's content (streamed) and the conversion options."""
    fp = Fingerprint("womd-shard", SHARD_FORMAT, {"version": task.version, "validate": task.validate})
    return fp.add_file(task.source).hexdigest()


def _convert_shard(task: _ShardTask) -> int:
    """Convert one input file into its sub-database, unless done from this very input; returns its scenario count."""
    shard = Path(task.shard_dir)
    source = Path(task.source)

    def build() -> dict[str, Any]:
        if shard.exists():
            # A shard without a valid marker is a leftover of an interrupted run: start it afresh.
            shutil.rmtree(shard)
        count = 0

        def scenarios() -> Iterator[Scenario]:
            nonlocal count
            for index, scenario in enumerate(read_womd_tfrecord(task.source, version=task.version)):
                if task.validate:
                    validate_scenario(
                        scenario, source=f"{task.source}: record {index} (scenario {scenario.scenario_id!r})"
                    )
                count += 1
                yield scenario

        # Validated above with the file and record named, so the writer need not check again.
        try:
            write_database(scenarios(), shard, progress=task.progress, validate=False)
        except ScenarioFormatError as exc:
            if task.source in str(exc):
                raise
            raise ScenarioFormatError(f"{task.source}: {exc}") from exc  # the writer names the scenario only
        if count == 0:
            shutil.rmtree(shard, ignore_errors=True)
            raise ConfigError(f"{task.source}: holds no records (not a WOMD Scenario TFRecord file?)")
        return {"source_file": source.name, "version": task.version, "num_scenarios": count}

    # Hashed here, in the worker: the inputs' content is checked in parallel, one file per shard.
    outcome = run_shard(
        shard / DONE_MARKER, _shard_fingerprint(task), build, outputs=[shard], label=str(shard)
    )
    return int(outcome.info["num_scenarios"])


def convert_womd(
    inputs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    executor: Executor | None = None,
    *,
    version: str = DEFAULT_VERSION,
    validate: bool = True,
    progress: bool = True,
) -> Path:
    """Convert raw WOMD TFRecord shards into one ScenarioNet database.

    Layout: ``output/<input file name>/`` is a complete sub-database per input (``sd_*.pkl``,
    ``dataset_summary.pkl``, ``dataset_mapping.pkl`` and a done marker); ``output/`` itself gets
    a summary and mapping over all shards, in sorted input order.

    Args:
        inputs: TFRecord files of ``Scenario`` protos; order does not matter (sorted by name).
        output: database folder, created if needed.
        executor: how shards run (``longcomp_bench.parallel``); sequential by default.
        version: dataset version string stored in every scenario and file name.
        validate: run ``validate_scenario`` on every decoded scenario.
        progress: show progress bars on stderr.

    Returns:
        ``output`` as a Path.

    Raises:
        ConfigError: no inputs, a missing or empty input (no records), or two inputs with the
            same file name.
        TFRecordError / ScenarioFormatError: a damaged or malformed input, naming file and
            record; shards finished before it stay done, so a rerun resumes.
    """
    sources = sorted({Path(p).resolve() for p in inputs}, key=lambda p: (p.name, str(p)))
    if not sources:
        raise ConfigError("convert_womd got no input files")
    missing = [str(p) for p in sources if not p.is_file()]
    if missing:
        raise ConfigError(f"WOMD input files not found: {missing[:5]}")
    empty = [str(p) for p in sources if p.stat().st_size == 0]
    if empty:
        more = f" (and {len(empty) - 1} more empty inputs)" if len(empty) > 1 else ""
        raise ConfigError(f"{empty[0]}: holds no records (an empty file){more}; remove it from the inputs")
    names = [shard_dir_name(p) for p in sources]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise ConfigError(f"several inputs share the file name(s) {clashes[:5]}; shard folders would collide")
    root = Path(output)
    root.mkdir(parents=True, exist_ok=True)
    # Readers refuse the folder until the root summary is written (see io.database).
    job = {
        "job": "longcomp convert womd",
        "shards": len(sources),
        "inputs": [p.name for p in sources],
        "resume": f"rerun the conversion of the same inputs with --output {root} "
        f"(`longcomp convert womd --input ... --output {root}`, or convert_womd(inputs, {str(root)!r}))",
    }
    atomic_write_text(root / INCOMPLETE_MARKER, json.dumps(job, indent=1, sort_keys=True) + "\n")
    executor = executor or SequentialExecutor(progress=progress)
    in_process = isinstance(executor, SequentialExecutor)
    tasks = [
        _ShardTask(str(src), str(root / name), version, validate, progress and in_process)
        for src, name in zip(sources, names)
    ]
    list(executor.map(_convert_shard, tasks, desc="convert womd shards"))
    merge_databases(root, [Path(t.shard_dir) for t in tasks])
    (root / INCOMPLETE_MARKER).unlink()
    return root
