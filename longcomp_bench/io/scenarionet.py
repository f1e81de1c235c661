"""Conversion between ``Scenario`` and ScenarioNet "scenario description" (SD) dicts.

``sd_to_scenario`` accepts every converter variant ScenarioNet and its forks have written:
float32 or float64 arrays, ``valid`` as bool or 0/1 floats, box sizes of shape ``(T,)`` or
``(T, 1)``, 2-D or 3-D polylines (z padded with 0), polylines stored as lists of points, integer
or string lane references, missing ``current_time_index`` (nuScenes) and missing ``ts``.

``scenario_to_sd`` writes the layout of ScenarioNet's WOMD converter: ``(T,)`` sizes, bool
``valid``, ``(N, 3)`` polylines, integer lane references where the id is a decimal integer, and
recomputed ``object_summary`` / ``number_summary``. The dict holds only plain Python values and
ndarrays, so plain ``pickle`` (without this package) loads it, and it is built canonical (see
"Scenario -> SD" below), so plain pickling of it is already deterministic.

Fields the model does not interpret survive a round trip:
    * unknown keys of a map feature or traffic light go to its ``extra`` dict;
    * unknown ``metadata`` keys go to ``Scenario.extra_metadata`` verbatim;
    * per-track leftovers (track ``metadata`` keys that cannot be derived, extra ``state``
      arrays, unknown track keys) go to ``extra_metadata[SD_TRACKS_KEY]`` as
      ``{track_id: partial SD track dict}``;
    * unknown top-level keys go to ``extra_metadata[SD_TOP_LEVEL_KEY]``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io.objects import frozen_factory
from longcomp_bench.io.scenario import (
    SIGNAL_STATES,
    STEP_SECONDS,
    WOMD_CURRENT_INDEX,
    WOMD_NUM_STEPS,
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
from longcomp_bench.io.sdkeys import (
    CURRENT_INDEX_FLAG_KEY,
    GROUP_MARKER_KEY,
    LANE_KEYS,
    MODELLED_METADATA_KEYS,
    SD_TOP_LEVEL_KEY,
    SD_TRACKS_KEY,
    TIMESTAMPS_FLAG_KEY,
)
from longcomp_bench.io.validate import validate_scenario
from longcomp_bench.typing import BoolArray, Float64Array

__all__ = [
    "CURRENT_INDEX_FLAG_KEY",
    "GROUP_MARKER_KEY",
    "KMH_PER_MPH",
    "NUSCENES_CURRENT_INDEX",
    "NUSCENES_WINDOW_STEPS",
    "PICKLE_PROTOCOL",
    "SD_TOP_LEVEL_KEY",
    "SD_TRACKS_KEY",
    "TIMESTAMPS_FLAG_KEY",
    "check_sd",
    "plain_copy",
    "scenario_to_sd",
    "sd_filename",
    "sd_to_scenario",
]

PICKLE_PROTOCOL: Final = 4  # fixed so that bytes do not change with the Python default
KMH_PER_MPH: Final = 1.609344  # ScenarioNet's mph -> km/h factor
NUSCENES_WINDOW_STEPS: Final = 81  # nuScenes prediction windows: 2 s history + 6 s future at 10 Hz
NUSCENES_CURRENT_INDEX: Final = 20  # "now" of such a window (step 20 of 0..80)


_TOP_LEVEL_KEYS: Final = (
    "id",
    "version",
    "length",
    "tracks",
    "dynamic_map_states",
    "map_features",
    "metadata",
)
_STATE_KEYS: Final = ("position", "heading", "velocity", "length", "width", "height", "valid")
_DEFAULT_COORDINATE: Final = {"waymo": "waymo"}  # others: "right-handed" (nuScenes, synthetic)
_POLYGON_GROUPS: Final = {"CROSSWALK": "crosswalk", "SPEED_BUMP": "speed_bump", "DRIVEWAY": "driveway"}
_ROAD_LINE_BARE_TYPES: Final = frozenset({"UNKNOWN", "UNKNOWN_LINE"})
_GROUPS: Final = (
    "lane",
    "road_line",
    "road_edge",
    "stop_sign",
    "crosswalk",
    "speed_bump",
    "driveway",
    "other",
)
_MOVING_DISTANCE_M: Final = 1.0  # MetaDrive's "moving object" threshold, m
_MAP_HEIGHT_TARGET_M: Final = 10.0  # MetaDrive stops scanning road lines past this height range, m
_PLAIN_SCALARS: Final = (str, bool, int, float, type(None))
_ZEROS: Final = object()  # marks a missing optional state array
_NO_DEFAULT: Final = object()  # compares unequal to every metadata value
_STR_OR_NONE: Final = frozenset({str, type(None)})
_DEFAULTED_METADATA_KEYS: Final = ("coordinate", "metadrive_processed")
_intern: Final = sys.intern
# The reader builds thousands of these per scenario; see longcomp_bench.io.objects.
_make_boundary: Final = frozen_factory(BoundarySegment)
_make_neighbor: Final = frozen_factory(LaneNeighbor)
_make_lane: Final = frozen_factory(Lane)
_make_polyline: Final = frozen_factory(Polyline)
_make_polygon: Final = frozen_factory(Polygon)


# --------------------------------------------------------------------------------------------
# small helpers


def _fail(source: str, field: str | tuple[str, str], problem: str) -> ScenarioFormatError:
    """The error for ``field`` of ``source``; a ``(feature_id, key)`` field names a map feature's key."""
    if isinstance(field, tuple):
        field = f"map_features[{field[0]!r}].{field[1]}"
    return ScenarioFormatError(f"{source}: field {field}: {problem}")


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    return type(value).__name__


def _id_out(feature_id: str) -> int | str:
    """A lane reference as ScenarioNet's WOMD converter writes it: int for decimal ids."""
    if feature_id.isdigit() and feature_id.isascii() and (feature_id == "0" or feature_id[0] != "0"):
        value = int(feature_id)
        if value < 2**63:
            return value
    return feature_id


def _points(value: Any, source: str, field: str | tuple[str, str], *, min_points: int = 0) -> Float64Array:
    """(N, 3) float64 points from an ``(N, 2)``/``(N, 3)`` array or list of points; z padded with 0."""
    if type(value) is np.ndarray and value.ndim == 2 and value.shape[1] == 3 and value.shape[0] >= min_points:
        return np.ascontiguousarray(value, dtype=np.float64)  # the common case, checked cheaply
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise _fail(source, field, f"expected a list of 2-D or 3-D points, got {_describe(value)}") from exc
    if arr.ndim == 1 and arr.shape[0] == 0:
        arr = arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise _fail(source, field, f"expected shape (N, 2) or (N, 3), got {arr.shape}")
    if arr.shape[0] < min_points:
        raise _fail(source, field, f"expected at least {min_points} point(s), got {arr.shape[0]}")
    if arr.shape[1] == 2:
        arr = np.concatenate([arr, np.zeros((arr.shape[0], 1))], axis=1)
    return np.ascontiguousarray(arr)


def _point(value: Any, source: str, field: str | tuple[str, str]) -> Float64Array:
    """(3,) float64 point from a 2-D or 3-D point; z padded with 0."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise _fail(source, field, f"expected a 2-D or 3-D point, got {_describe(value)}") from exc
    if arr.shape[0] == 2:
        arr = np.append(arr, 0.0)
    if arr.shape != (3,):
        raise _fail(source, field, f"expected 2 or 3 coordinates, got {arr.shape[0]}")
    return arr


def _int_field(value: Any, source: str, field: str) -> int:
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, str):
            return int(value.strip())
        as_int = int(value)
        if as_int != value:
            raise ValueError
        return as_int
    except (TypeError, ValueError) as exc:
        raise _fail(source, field, f"expected an integer, got {value!r}") from exc


def _id_list(value: Any, source: str, field: str | tuple[str, str]) -> tuple[str, ...]:
    """Ids as str from a list of int or str ids (numpy scalars included); None: empty."""
    if value is None:
        return ()
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise _fail(source, field, f"expected a list of ids, got {_describe(value)}")
    return tuple(map(str, value))


def plain_copy(value: Any, source: str = "<value>", field: str = "value") -> Any:
    """A deep copy holding only dict (str keys), list, str, int, float, bool, None and ndarray.

    Tuples and sets become lists (sets sorted, for deterministic bytes), numpy scalars and str
    subclasses become plain Python scalars, ``defaultdict`` becomes ``dict``, strings are
    interned. Anything else raises ``ScenarioFormatError``, so a pickle of the result never
    references a class of this package.
    """
    return _plain(value, source, field, _Canon())


# --------------------------------------------------------------------------------------------
# SD -> Scenario


def _require_dict(value: Any, source: str, field: str) -> dict:
    if not isinstance(value, dict):
        raise _fail(source, field, f"expected a dict, got {_describe(value)}")
    return value


def _num_steps(sd: dict, metadata: dict, tracks: dict, source: str) -> int:
    length = sd.get("length")
    if length is not None:
        steps = _int_field(length, source, "length")
    elif metadata.get("ts") is not None:
        steps = len(metadata["ts"])
    elif tracks:
        first = next(iter(tracks.values()))
        try:
            steps = len(first["state"]["position"])
        except (KeyError, TypeError) as exc:
            raise _fail(source, "length", "missing, and no ts or track state to derive it from") from exc
    else:
        raise _fail(source, "length", "missing, and no ts or tracks to derive it from")
    if steps < 1:
        raise _fail(source, "length", f"expected at least 1 step, got {steps}")
    return steps


def _stack_state(
    arrays: list[Any], ids: list[str], key: str, steps: int, width: int, source: str
) -> np.ndarray:
    """Stack one state field of every track: (A, T) for width 0, else (A, T, width).

    Accepts ``(T,)`` and ``(T, 1)`` for scalars, ``(T, 2)`` positions (z padded with 0).
    """
    count = len(arrays)
    if count == 0:
        return np.zeros((0, steps) if width == 0 else (0, steps, width))
    try:
        stacked = np.asarray(arrays)
        if stacked.dtype.hasobject:
            raise ValueError
    except ValueError:
        stacked = None
    if stacked is not None:
        if width == 0 and stacked.shape == (count, steps, 1):
            stacked = stacked.reshape(count, steps)
        if key == "position" and stacked.shape == (count, steps, 2):
            stacked = np.concatenate([stacked, np.zeros((count, steps, 1), stacked.dtype)], axis=2)
        expected: tuple[int, ...] = (count, steps) if width == 0 else (count, steps, width)
        if stacked.shape == expected:
            return stacked
    # Slow path: mixed shapes across tracks; normalise one by one, naming the first bad track.
    rows = []
    for track_id, value in zip(ids, arrays):
        field = f"tracks[{track_id!r}].state.{key}"
        try:
            arr = np.asarray(value)
            if arr.dtype.hasobject:
                raise ValueError
        except ValueError as exc:
            raise _fail(source, field, f"expected a numeric array, got {_describe(value)}") from exc
        if width == 0 and arr.shape == (steps, 1):
            arr = arr.reshape(steps)
        if key == "position" and arr.shape == (steps, 2):
            arr = np.concatenate([arr, np.zeros((steps, 1), arr.dtype)], axis=1)
        expected = (steps,) if width == 0 else (steps, width)
        if arr.shape != expected:
            raise _fail(source, field, f"expected shape {expected} (or a listed variant), got {arr.shape}")
        rows.append(arr)
    return np.stack(rows)


def _as_valid(stacked: np.ndarray, ids: list[str], source: str) -> BoolArray:
    if stacked.dtype == np.bool_:
        return stacked
    if not np.issubdtype(stacked.dtype, np.number):
        raise _fail(
            source, "tracks[*].state.valid", f"expected bool or 0/1 numbers, got dtype {stacked.dtype}"
        )
    bad = ~((stacked == 0) | (stacked == 1))
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise _fail(source, f"tracks[{ids[row]!r}].state.valid", "expected bool or 0/1 values")
    return stacked != 0


def _read_tracks(
    tracks_sd: dict, dataset: str, steps: int, source: str
) -> tuple[Tracks, dict[str, dict[str, Any]]]:
    ids = [str(k) for k in tracks_sd]
    types: list[str] = []
    columns: dict[str, list[Any]] = {key: [] for key in _STATE_KEYS}
    leftovers: dict[str, dict[str, Any]] = {}
    for track_id, track in zip(ids, tracks_sd.values()):
        if not isinstance(track, dict):
            raise _fail(source, f"tracks[{track_id!r}]", f"expected a dict, got {_describe(track)}")
        state = track.get("state")
        if not isinstance(state, dict):
            raise _fail(source, f"tracks[{track_id!r}].state", f"expected a dict, got {_describe(state)}")
        track_type = track.get("type")
        if not isinstance(track_type, str):
            raise _fail(source, f"tracks[{track_id!r}].type", f"expected a type string, got {track_type!r}")
        types.append(track_type)
        for key in ("position", "heading", "valid"):
            if key not in state:
                raise _fail(source, f"tracks[{track_id!r}].state.{key}", "missing")
        for key in _STATE_KEYS:
            columns[key].append(state.get(key, _ZEROS))
        leftover = _track_leftover(track, track_id, track_type, dataset, steps)
        if leftover:
            leftovers[track_id] = leftover
    count = len(ids)
    for key in ("velocity", "length", "width", "height"):
        # Missing optional state (MetaDrive-recorded logs have no box size): zeros, documented.
        column = columns[key]
        if any(value is _ZEROS for value in column):
            shape = (steps, 2) if key == "velocity" else (steps,)
            columns[key] = [np.zeros(shape) if value is _ZEROS else value for value in column]
    position = _stack_state(columns["position"], ids, "position", steps, 3, source)
    heading = _stack_state(columns["heading"], ids, "heading", steps, 0, source)
    velocity = _stack_state(columns["velocity"], ids, "velocity", steps, 2, source)
    size = (
        np.stack(
            [_stack_state(columns[key], ids, key, steps, 0, source) for key in ("length", "width", "height")],
            axis=-1,
        )
        if count
        else np.zeros((0, steps, 3))
    )
    valid = _as_valid(_stack_state(columns["valid"], ids, "valid", steps, 0, source), ids, source)
    for key, arr in (("position", position), ("heading", heading), ("velocity", velocity), ("size", size)):
        if arr.size and not np.issubdtype(arr.dtype, np.number):
            raise _fail(source, f"tracks[*].state.{key}", f"expected numbers, got dtype {arr.dtype}")
    tracks = Tracks(
        ids=np.asarray(ids, dtype=str),
        object_types=np.asarray(types, dtype=str),
        position=np.ascontiguousarray(position, dtype=np.float64),
        heading=np.ascontiguousarray(heading, dtype=np.float64),
        velocity=np.ascontiguousarray(velocity, dtype=np.float64),
        size=np.ascontiguousarray(size, dtype=np.float64),
        valid=np.ascontiguousarray(valid, dtype=bool),
    )
    return tracks, leftovers


def _same_scalar(value: Any, derived: Any) -> bool:
    """``value`` is a scalar equal to the derived one (arrays and containers never are)."""
    return isinstance(value, (str, int, float, np.generic)) and bool(value == derived)


def _track_leftover(track: dict, track_id: str, track_type: str, dataset: str, steps: int) -> dict[str, Any]:
    """The fields of an SD track that the model cannot derive, in SD shape."""
    leftover: dict[str, Any] = {}
    meta = track.get("metadata")
    if isinstance(meta, dict):
        derived = {"track_length": steps, "type": track_type, "object_id": track_id, "dataset": dataset}
        rest = {k: v for k, v in meta.items() if not (k in derived and _same_scalar(v, derived[k]))}
        if rest:
            leftover["metadata"] = rest
    elif meta is not None:
        leftover["metadata"] = meta
    state_rest = {k: v for k, v in track["state"].items() if k not in _STATE_KEYS}
    if state_rest:
        leftover["state"] = state_rest
    for key, value in track.items():
        if key not in ("type", "state", "metadata"):
            leftover[key] = value
    return leftover


def _boundary(entry: Any, source: str, field: str) -> BoundarySegment:
    entry = _require_dict(entry, source, field)
    try:
        return BoundarySegment(
            lane_start_index=_int_field(entry["lane_start_index"], source, f"{field}.lane_start_index"),
            lane_end_index=_int_field(entry["lane_end_index"], source, f"{field}.lane_end_index"),
            boundary_type=str(entry.get("boundary_type", "UNKNOWN")),
            boundary_feature_id=str(entry["boundary_feature_id"]),
        )
    except KeyError as exc:
        raise _fail(source, f"{field}.{exc.args[0]}", "missing") from exc


def _neighbor(entry: Any, source: str, field: str) -> LaneNeighbor:
    entry = _require_dict(entry, source, field)
    try:
        bounds = entry.get("boundaries") or ()
        return LaneNeighbor(
            feature_id=str(entry["feature_id"]),
            self_start_index=_int_field(entry["self_start_index"], source, f"{field}.self_start_index"),
            self_end_index=_int_field(entry["self_end_index"], source, f"{field}.self_end_index"),
            neighbor_start_index=_int_field(
                entry["neighbor_start_index"], source, f"{field}.neighbor_start_index"
            ),
            neighbor_end_index=_int_field(entry["neighbor_end_index"], source, f"{field}.neighbor_end_index"),
            boundaries=tuple(_boundary(b, source, f"{field}.boundaries[{i}]") for i, b in enumerate(bounds)),
        )
    except KeyError as exc:
        raise _fail(source, f"{field}.{exc.args[0]}", "missing") from exc


_INDEX_TYPES: Final = (str, int)  # spellings for which int(value) is what _int_field returns


def _fast_boundary(entry: Any) -> BoundarySegment | None:
    """``_boundary`` for a well-formed entry, without building field names; None when unsure."""
    if type(entry) is not dict:
        return None
    get = entry.get
    start: Any = get("lane_start_index")
    end: Any = get("lane_end_index")
    fid = get("boundary_feature_id")
    if type(start) not in _INDEX_TYPES or type(end) not in _INDEX_TYPES or fid is None:
        return None
    try:
        start, end = int(start), int(end)  # int() strips whitespace as _int_field does
    except ValueError:
        return None
    return _make_boundary(
        lane_start_index=start,
        lane_end_index=end,
        boundary_type=str(get("boundary_type", "UNKNOWN")),
        boundary_feature_id=str(fid),
    )


def _fast_neighbor(entry: Any) -> LaneNeighbor | None:
    """``_neighbor`` for a well-formed entry, without building field names; None when unsure."""
    if type(entry) is not dict:
        return None
    get = entry.get
    fid = get("feature_id")
    indices: tuple[Any, ...] = (
        get("self_start_index"),
        get("self_end_index"),
        get("neighbor_start_index"),
        get("neighbor_end_index"),
    )
    if fid is None or any(type(i) not in _INDEX_TYPES for i in indices):
        return None
    try:
        a, b, c, d = (int(i) for i in indices)
    except ValueError:
        return None
    bounds = get("boundaries")
    if bounds is None or (type(bounds) is list and not bounds):
        segments: tuple[BoundarySegment, ...] = ()
    elif type(bounds) is list:
        parsed = [_fast_boundary(item) for item in bounds]
        if any(item is None for item in parsed):
            return None
        segments = tuple(parsed)  # type: ignore[arg-type]
    else:
        return None
    return _make_neighbor(
        feature_id=str(fid),
        self_start_index=a,
        self_end_index=b,
        neighbor_start_index=c,
        neighbor_end_index=d,
        boundaries=segments,
    )


def _parse_entries(value: Any, fast: Any, parse: Any, source: str, fid: str, key: str) -> tuple[Any, ...]:
    """Parse a lane's list of boundary or neighbour dicts (absent or None: empty).

    ``fast`` handles well-formed entries (most of them); if it declines one, every entry goes
    through ``parse``, which names the field at fault.
    """
    if value is None or (type(value) is list and not value):
        return ()
    if not isinstance(value, (list, tuple)):
        raise _fail(source, (fid, key), f"expected a list, got {_describe(value)}")
    parsed = [fast(entry) for entry in value]
    if not any(item is None for item in parsed):
        return tuple(parsed)
    field = f"map_features[{fid!r}].{key}"
    return tuple(parse(entry, source, f"{field}[{i}]") for i, entry in enumerate(value))


def _read_lane(fid: str, feature: dict, source: str) -> Lane:
    if "polyline" not in feature:
        raise _fail(source, (fid, "polyline"), "missing (required for lanes)")
    extra = {k: v for k, v in feature.items() if k not in LANE_KEYS}
    mph_raw = feature.get("speed_limit_mph")
    mph = math.nan
    if mph_raw is not None:
        try:
            mph = float(mph_raw)
        except (TypeError, ValueError) as exc:
            raise _fail(source, (fid, "speed_limit_mph"), f"expected a number, got {mph_raw!r}") from exc
        # km/h derived from mph by the converter is dropped; anything else is kept verbatim.
        kmh = extra.get("speed_limit_kmh")
        if isinstance(kmh, (int, float)) and not isinstance(kmh, bool) and kmh == mph * KMH_PER_MPH:
            del extra["speed_limit_kmh"]
    get = feature.get
    return _make_lane(
        id=fid,
        lane_type=feature["type"],
        polyline=_points(feature["polyline"], source, (fid, "polyline")),
        speed_limit_mph=mph,
        entry_lanes=_id_list(get("entry_lanes"), source, (fid, "entry_lanes")),
        exit_lanes=_id_list(get("exit_lanes"), source, (fid, "exit_lanes")),
        left_neighbors=_parse_entries(
            get("left_neighbor"), _fast_neighbor, _neighbor, source, fid, "left_neighbor"
        ),
        right_neighbors=_parse_entries(
            get("right_neighbor"), _fast_neighbor, _neighbor, source, fid, "right_neighbor"
        ),
        left_boundaries=_parse_entries(
            get("left_boundaries"), _fast_boundary, _boundary, source, fid, "left_boundaries"
        ),
        right_boundaries=_parse_entries(
            get("right_boundaries"), _fast_boundary, _boundary, source, fid, "right_boundaries"
        ),
        interpolating=bool(get("interpolating", False)),
        extra=extra,
    )


def _default_group(kind: str, feature: dict) -> str | None:
    """The model group a reader assigns from type and geometry alone; None when it cannot."""
    if kind.startswith("LANE_"):
        return "lane"
    if kind == "STOP_SIGN":
        return "stop_sign"
    if kind in _POLYGON_GROUPS:
        return _POLYGON_GROUPS[kind]
    has_polyline = feature.get("polyline") is not None
    if has_polyline and (kind.startswith("ROAD_LINE_") or kind in _ROAD_LINE_BARE_TYPES):
        return "road_line"
    if has_polyline and kind.startswith("ROAD_EDGE_"):
        return "road_edge"
    if has_polyline or feature.get("polygon") is not None:
        return "other"
    return None


def _read_map(features_sd: dict, source: str) -> MapFeatures:
    groups: dict[str, list[Any]] = {name: [] for name in _GROUPS}
    for raw_id, feature in features_sd.items():
        fid = raw_id if type(raw_id) is str else str(raw_id)
        if not isinstance(feature, dict):
            raise _fail(source, f"map_features[{fid!r}]", f"expected a dict, got {_describe(feature)}")
        kind = feature.get("type")
        if not isinstance(kind, str):
            raise _fail(source, (fid, "type"), f"expected a type string, got {kind!r}")
        if GROUP_MARKER_KEY in feature:
            feature = dict(feature)
            group = feature.pop(GROUP_MARKER_KEY)
            if group not in groups:
                raise _fail(source, (fid, GROUP_MARKER_KEY), f"unknown group {group!r}")
        else:
            group = _default_group(kind, feature)
            if group is None:
                raise _fail(
                    source,
                    f"map_features[{fid!r}]",
                    f"feature of type {kind!r} has neither polyline nor polygon",
                )
        if group == "lane":
            groups["lane"].append(_read_lane(fid, feature, source))
        elif group == "stop_sign":
            if "position" not in feature:
                raise _fail(source, (fid, "position"), "missing (required for stop signs)")
            extra = {k: v for k, v in feature.items() if k not in ("type", "position", "lane")}
            groups["stop_sign"].append(
                StopSign(
                    id=fid,
                    position=_point(feature["position"], source, (fid, "position")),
                    lanes=_id_list(feature.get("lane"), source, (fid, "lane")),
                    extra=extra,
                )
            )
        elif group in ("road_line", "road_edge") or (
            group == "other" and feature.get("polyline") is not None
        ):
            if feature.get("polyline") is None:
                raise _fail(source, (fid, "polyline"), "missing")
            extra = {k: v for k, v in feature.items() if k not in ("type", "polyline")}
            groups[group].append(
                _make_polyline(
                    id=fid,
                    kind=kind,
                    polyline=_points(feature["polyline"], source, (fid, "polyline")),
                    extra=extra,
                )
            )
        else:
            if feature.get("polygon") is None:
                raise _fail(source, (fid, "polygon"), "missing")
            extra = {k: v for k, v in feature.items() if k not in ("type", "polygon")}
            groups[group].append(
                _make_polygon(
                    id=fid,
                    kind=kind,
                    polygon=_points(feature["polygon"], source, (fid, "polygon")),
                    extra=extra,
                )
            )
    return MapFeatures(
        lanes=tuple(groups["lane"]),
        road_lines=tuple(groups["road_line"]),
        road_edges=tuple(groups["road_edge"]),
        stop_signs=tuple(groups["stop_sign"]),
        crosswalks=tuple(groups["crosswalk"]),
        speed_bumps=tuple(groups["speed_bump"]),
        driveways=tuple(groups["driveway"]),
        other=tuple(groups["other"]),
    )


def _light_state(value: Any, source: str, field: str) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if (
        isinstance(value, (int, np.integer))
        and not isinstance(value, bool)
        and 0 <= int(value) < len(SIGNAL_STATES)
    ):
        return SIGNAL_STATES[int(value)]  # raw WOMD enum value
    raise _fail(source, field, f"expected a state name or None, got {value!r}")


def _read_lights(lights_sd: dict, dataset: str, steps: int, source: str) -> tuple[TrafficLight, ...]:
    lights = []
    for raw_key, light in lights_sd.items():
        key = str(raw_key)
        field = f"dynamic_map_states[{key!r}]"
        light = _require_dict(light, source, field)
        state = _require_dict(light.get("state", {}), source, f"{field}.state")
        raw_states = state.get("object_state")
        if raw_states is None or isinstance(raw_states, (str, bytes)) or len(raw_states) != steps:
            got = "missing" if raw_states is None else f"{len(raw_states)} entries"
            raise _fail(source, f"{field}.state.object_state", f"expected {steps} entries, got {got}")
        if {type(s) for s in raw_states} <= _STR_OR_NONE:
            states = ["" if s is None else s for s in raw_states]
        else:
            states = [
                _light_state(s, source, f"{field}.state.object_state[{t}]") for t, s in enumerate(raw_states)
            ]
        lane = light.get("lane")
        lane_id = key if lane is None else str(lane.item() if isinstance(lane, np.generic) else lane)
        if "stop_point" not in light:
            raise _fail(source, f"{field}.stop_point", "missing")
        extra: dict[str, Any] = {
            k: v for k, v in light.items() if k not in ("type", "lane", "stop_point", "state", "metadata")
        }
        if light.get("type", "TRAFFIC_LIGHT") != "TRAFFIC_LIGHT":
            extra["type"] = light["type"]
        state_rest = {k: v for k, v in state.items() if k != "object_state"}
        if state_rest:
            extra["state"] = state_rest
        meta = light.get("metadata")
        if isinstance(meta, dict):
            derived = {"track_length": steps, "type": "TRAFFIC_LIGHT", "object_id": key, "dataset": dataset}
            rest = {k: v for k, v in meta.items() if not (k in derived and _same_scalar(v, derived[k]))}
            if rest:
                extra["metadata"] = rest
        elif meta is not None:
            extra["metadata"] = meta
        if key != lane_id:
            extra["sd_key"] = key
        lights.append(
            TrafficLight(
                lane_id=lane_id,
                stop_point=_point(light["stop_point"], source, f"{field}.stop_point"),
                states=np.asarray(states, dtype=str) if states else np.zeros(0, dtype=str),
                extra=extra,
            )
        )
    return tuple(lights)


def _default_metadata(key: str, dataset: str) -> Any:
    """What the writer puts in ``metadata[key]`` when ``extra_metadata`` does not say."""
    if key == "coordinate":
        return _DEFAULT_COORDINATE.get(dataset, "right-handed")
    if key == "metadrive_processed":
        return False
    return _NO_DEFAULT


def _infer_current_index(steps: int, dataset: str) -> tuple[int, str]:
    """(current_time_index, rule) for an SD dict without ``current_time_index``."""
    if steps == WOMD_NUM_STEPS:
        return WOMD_CURRENT_INDEX, "womd_91_step_window"
    if steps == NUSCENES_WINDOW_STEPS and dataset == "nuscenes":
        return NUSCENES_CURRENT_INDEX, "nuscenes_81_step_window"
    return min(WOMD_CURRENT_INDEX, steps - 1), "default_1s_history"


def _read_tracks_to_predict(value: Any, tracks: Tracks, source: str) -> tuple[np.ndarray, np.ndarray]:
    if value is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if isinstance(value, (list, tuple)):  # a bare list of ids
        value = {str(v): {} for v in value}
    value = _require_dict(value, source, "metadata.tracks_to_predict")
    rows, difficulty = [], []
    index = {str(t): i for i, t in enumerate(tracks.ids)}
    for key, entry in value.items():
        field = f"metadata.tracks_to_predict[{str(key)!r}]"
        entry = entry if isinstance(entry, dict) else {}
        track_id = str(entry.get("track_id", key))
        if track_id not in index:
            if "track_index" in entry:
                row = _int_field(entry["track_index"], source, f"{field}.track_index")
                if not 0 <= row < tracks.num_tracks:
                    raise _fail(
                        source,
                        field,
                        f"track {track_id!r} is not in tracks and track_index {row} is out of range",
                    )
            else:
                raise _fail(source, field, f"track {track_id!r} is not in tracks")
        else:
            row = index[track_id]
        rows.append(row)
        difficulty.append(_int_field(entry.get("difficulty", 0), source, f"{field}.difficulty"))
    return np.asarray(rows, dtype=np.int64), np.asarray(difficulty, dtype=np.int64)


def sd_to_scenario(sd: dict, source: str = "<dict>", *, validate: bool = True) -> Scenario:
    """Build a ``Scenario`` from a ScenarioNet SD dict of any converter variant.

    Args:
        sd: the unpickled SD dict. Values the model does not interpret (map-feature ``extra``,
            ``extra_metadata``) and float64 point arrays are shared with it, not copied, so
            the dict should not be modified afterwards.
        source: name of the file or object, used in error messages.
        validate: run ``validate_scenario`` on the result.

    Returns:
        The scenario; arrays are float64 (``position`` ``(A, T, 3)``, ...), ``valid`` bool.

    Raises:
        ScenarioFormatError: naming ``source`` and the field at fault.
    """
    if not isinstance(sd, dict):
        raise ScenarioFormatError(f"{source}: expected a scenario dict, got {_describe(sd)}")
    if "tracks" not in sd:
        raise _fail(source, "tracks", "missing")
    tracks_sd = _require_dict(sd["tracks"], source, "tracks")
    if "metadata" not in sd:
        # ScenarioNet always writes it; without it the dataset name (and with it the focal
        # agents, the frame rate, the current step) would be guessed, silently.
        raise _fail(source, "metadata", "missing (every ScenarioNet scenario has a metadata dict)")
    metadata = _require_dict(sd["metadata"], source, "metadata")
    steps = _num_steps(sd, metadata, tracks_sd, source)

    scenario_id = sd.get("id", metadata.get("id", metadata.get("scenario_id")))
    if scenario_id is None:
        raise _fail(source, "id", "missing")
    scenario_id = str(scenario_id)
    dataset = str(metadata.get("dataset", ""))
    extra_metadata: dict[str, Any] = {}

    ts = metadata.get("ts")
    if ts is None:
        rate = metadata.get("sample_rate", STEP_SECONDS)
        if not isinstance(rate, (int, float, np.number)) or isinstance(rate, bool) or not rate > 0:
            raise _fail(source, "metadata.sample_rate", f"expected a positive step in seconds, got {rate!r}")
        timestamps = np.arange(steps, dtype=np.float64) * float(rate)
        extra_metadata[TIMESTAMPS_FLAG_KEY] = True
    else:
        try:
            timestamps = np.asarray(ts, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise _fail(source, "metadata.ts", f"expected numbers, got {_describe(ts)}") from exc
        if timestamps.shape != (steps,):
            raise _fail(
                source, "metadata.ts", f"expected {steps} entries (length), got {timestamps.shape[0]}"
            )

    tracks, leftovers = _read_tracks(tracks_sd, dataset, steps, source)

    if "current_time_index" in metadata:
        current = _int_field(metadata["current_time_index"], source, "metadata.current_time_index")
    else:
        current, rule = _infer_current_index(steps, dataset)
        extra_metadata[CURRENT_INDEX_FLAG_KEY] = rule

    sdc_index = -1
    if metadata.get("sdc_id") is not None:
        sdc_id = str(metadata["sdc_id"])
        hits = np.flatnonzero(tracks.ids == sdc_id)
        if hits.size == 0:
            raise _fail(source, "metadata.sdc_id", f"{sdc_id!r} is not a key of tracks")
        sdc_index = int(hits[0])
    elif metadata.get("sdc_track_index") is not None:
        sdc_index = _int_field(metadata["sdc_track_index"], source, "metadata.sdc_track_index")
        if not 0 <= sdc_index < tracks.num_tracks:
            raise _fail(
                source,
                "metadata.sdc_track_index",
                f"{sdc_index} is out of range for {tracks.num_tracks} tracks",
            )

    t2p, t2p_difficulty = _read_tracks_to_predict(metadata.get("tracks_to_predict"), tracks, source)
    objects_of_interest = _id_list(
        metadata.get("objects_of_interest"), source, "metadata.objects_of_interest"
    )

    for key, value in metadata.items():
        if key in MODELLED_METADATA_KEYS:
            continue
        if key == "scenario_id" and str(value) == scenario_id:
            continue
        if key in _DEFAULTED_METADATA_KEYS and _same_scalar(value, _default_metadata(key, dataset)):
            continue  # written back as the writer's default
        extra_metadata[key] = value
    if leftovers:
        extra_metadata[SD_TRACKS_KEY] = leftovers
    top_rest = {k: v for k, v in sd.items() if k not in _TOP_LEVEL_KEYS}
    if top_rest:
        extra_metadata[SD_TOP_LEVEL_KEY] = top_rest

    map_sd = _require_dict(sd.get("map_features", {}), source, "map_features")
    lights_sd = _require_dict(sd.get("dynamic_map_states", {}), source, "dynamic_map_states")
    scenario = Scenario(
        scenario_id=scenario_id,
        dataset=dataset,
        timestamps=timestamps,
        current_time_index=current,
        tracks=tracks,
        map=_read_map(map_sd, source),
        traffic_lights=_read_lights(lights_sd, dataset, steps, source),
        version=str(sd.get("version", "")),
        sdc_index=sdc_index,
        tracks_to_predict=t2p,
        tracks_to_predict_difficulty=t2p_difficulty,
        objects_of_interest=objects_of_interest,
        extra_metadata=extra_metadata,
    )
    if validate:
        validate_scenario(scenario, source=source)
    return scenario


# --------------------------------------------------------------------------------------------
# Scenario -> SD
#
# The SD dict is built *canonical*, so that plain ``pickle.dumps`` of it gives bytes that depend
# only on its values (``database.dumps_sd`` gives the same bytes by rebuilding an arbitrary
# object; building canonical saves that second walk). Pickle's memo refers back to objects
# already written by identity, so bytes change with how equal parts are shared. Canonical means:
# every str is interned (equal strings are one object), every ndarray is a fresh view whose
# dtype is the first instance of that dtype value in the dict, no list or dict is shared, and
# only plain types appear (no numpy scalars or str subclasses).


class _Canon:
    """Per-SD state of the canonical build: one dtype instance per dtype value."""

    __slots__ = ("dtypes",)

    def __init__(self) -> None:
        self.dtypes: dict[np.dtype, np.dtype] = {}

    def array(self, value: np.ndarray) -> np.ndarray:
        """A fresh view of C-contiguous ``value`` with this SD's instance of its dtype."""
        dtype = value.dtype
        return value.view(self.dtypes.setdefault(dtype, dtype))


class _Interned(dict):
    """str -> interned str, filled on first use (repeated ids cost one dict lookup)."""

    def __missing__(self, key: str) -> str:
        value = self[key] = _intern(str(key))
        return value


class _LaneRefs(dict):
    """Lane id -> its SD reference (``_id_out``), interned, filled on first use."""

    def __missing__(self, key: str) -> int | str:
        ref = _id_out(key)
        value = self[key] = ref if type(ref) is int else _intern(str(ref))
        return value


class _IndexStrs(dict):
    """int -> interned decimal string (boundary and neighbour indices are written as str).

    Shared by every conversion: the keys are small ints (vertex indices), the values interned
    strings, so the table stays small and gives the same objects a fresh one would.
    """

    def __missing__(self, key: int) -> str:
        value = self[key] = _intern(str(key))
        return value


_INDEX_STRS: Final = _IndexStrs()


def _plain(value: Any, source: str, field: str, canon: _Canon) -> Any:
    """``plain_copy`` into canonical form (see the section comment)."""
    kind = type(value)
    if kind is str:
        return _intern(value)
    if value is None or kind is bool:
        return value
    if kind is int or kind is float:
        return value
    if isinstance(value, str):
        return _intern(str(value))
    if isinstance(value, bool):
        return bool(value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise _fail(source, field, "object arrays cannot be written; use lists")
        return canon.array(np.array(value, copy=True, order="C"))
    if isinstance(value, np.generic):
        return _plain(value.item(), source, field, canon)
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise _fail(source, field, f"dict keys must be str, got {key!r}")
            out[_intern(str(key))] = _plain(item, source, f"{field}.{key}", canon)
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(item, source, f"{field}[{i}]", canon) for i, item in enumerate(value)]
    if isinstance(value, (set, frozenset)):
        items = [_plain(item, source, f"{field}{{}}", canon) for item in value]
        return sorted(items, key=lambda item: (type(item).__name__, repr(item)))
    raise _fail(source, field, f"values of type {type(value).__name__} cannot be written")


def sd_filename(scenario: Scenario) -> str:
    """ScenarioNet's file name ``sd_{dataset}_{version}_{scenario_id}.pkl``."""
    for name, value in (
        ("scenario_id", scenario.scenario_id),
        ("dataset", scenario.dataset),
        ("version", scenario.version),
    ):
        if "/" in value or "\\" in value or "\0" in value:
            raise ScenarioFormatError(
                f"scenario {scenario.scenario_id!r}: {name} {value!r} cannot be part of a file name"
            )
    if not scenario.scenario_id:
        raise ScenarioFormatError("scenario with an empty scenario_id cannot be written")
    return f"sd_{scenario.dataset}_{scenario.version}_{scenario.scenario_id}.pkl"


def _merge_extra(
    core: dict[str, Any],
    extra: Mapping[str, Any],
    source: str,
    field: str,
    canon: _Canon,
    overridable: Sequence[str] = (),
) -> dict[str, Any]:
    for key, value in extra.items():
        if key in core and key not in overridable:
            continue
        if not isinstance(key, str):
            raise _fail(source, field, f"dict keys must be str, got {key!r}")
        core[_intern(str(key))] = _plain(value, source, f"{field}.{key}", canon)
    return core


def _map_sd(scenario: Scenario, dtype: np.dtype, source: str, canon: _Canon) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    strs = _Interned()
    refs = _LaneRefs()
    index = _INDEX_STRS

    # Every array written here has dtype ``dtype``: one view onto this SD's instance of it.
    written = canon.dtypes.setdefault(dtype, dtype)

    def arr(points: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(points, dtype=dtype).view(written)

    def put(fid: str, group: str, feature: dict[str, Any]) -> None:
        fid = strs[fid]
        if fid in out:
            raise ScenarioFormatError(f"{source}: map feature id {fid!r} is used twice")
        if _default_group(feature["type"], feature) != group:
            feature[GROUP_MARKER_KEY] = group
        out[fid] = feature

    def text(value: Any) -> str:
        # Ints (all of them, in practice) from the shared table; anything else as str() spells it.
        return index[value] if type(value) is int else _intern(str(value))

    def boundaries(items: tuple[BoundarySegment, ...]) -> list[dict[str, str]]:
        return [
            {
                "lane_start_index": index[b.lane_start_index]
                if type(b.lane_start_index) is int
                else text(b.lane_start_index),
                "lane_end_index": index[b.lane_end_index]
                if type(b.lane_end_index) is int
                else text(b.lane_end_index),
                "boundary_type": strs[b.boundary_type],
                "boundary_feature_id": strs[b.boundary_feature_id],
            }
            for b in items
        ]

    def neighbors(items: tuple[LaneNeighbor, ...]) -> list[dict[str, Any]]:
        return [
            {
                "feature_id": strs[n.feature_id],
                "self_start_index": text(n.self_start_index),
                "self_end_index": text(n.self_end_index),
                "neighbor_start_index": text(n.neighbor_start_index),
                "neighbor_end_index": text(n.neighbor_end_index),
                "boundaries": boundaries(n.boundaries) if n.boundaries else [],
            }
            for n in items
        ]

    for lane in scenario.map.lanes:
        fid = strs[lane.id]
        lane_type = strs[lane.lane_type]
        feature: dict[str, Any] = {"type": lane_type, "polyline": arr(lane.polyline)}
        mph = float(lane.speed_limit_mph)
        if not math.isnan(mph):
            feature["speed_limit_mph"] = mph
            if "speed_limit_kmh" not in lane.extra:
                feature["speed_limit_kmh"] = mph * KMH_PER_MPH
        feature["interpolating"] = bool(lane.interpolating)
        feature["entry_lanes"] = [refs[i] for i in lane.entry_lanes]
        feature["exit_lanes"] = [refs[i] for i in lane.exit_lanes]
        feature["left_boundaries"] = boundaries(lane.left_boundaries)
        feature["right_boundaries"] = boundaries(lane.right_boundaries)
        feature["left_neighbor"] = neighbors(lane.left_neighbors)
        feature["right_neighbor"] = neighbors(lane.right_neighbors)
        if lane.extra:
            _merge_extra(feature, lane.extra, source, f"map_features[{lane.id!r}]", canon)
        if fid in out:
            raise ScenarioFormatError(f"{source}: map feature id {fid!r} is used twice")
        if not lane_type.startswith("LANE_"):  # what _default_group says for every lane type
            feature[GROUP_MARKER_KEY] = "lane"
        out[fid] = feature
    for group, lines in (("road_line", scenario.map.road_lines), ("road_edge", scenario.map.road_edges)):
        for line in lines:
            feature = {"type": strs[line.kind], "polyline": arr(line.polyline)}
            if line.extra:
                _merge_extra(feature, line.extra, source, f"map_features[{line.id!r}]", canon)
            put(line.id, group, feature)
    for sign in scenario.map.stop_signs:
        feature = {"type": "STOP_SIGN", "lane": [refs[i] for i in sign.lanes], "position": arr(sign.position)}
        if sign.extra:
            _merge_extra(feature, sign.extra, source, f"map_features[{sign.id!r}]", canon)
        put(sign.id, "stop_sign", feature)
    for group, polygons in (
        ("crosswalk", scenario.map.crosswalks),
        ("speed_bump", scenario.map.speed_bumps),
        ("driveway", scenario.map.driveways),
    ):
        for poly in polygons:
            feature = {"type": strs[poly.kind], "polygon": arr(poly.polygon)}
            if poly.extra:
                _merge_extra(feature, poly.extra, source, f"map_features[{poly.id!r}]", canon)
            put(poly.id, group, feature)
    for item in scenario.map.other:
        if isinstance(item, Polyline):
            feature = {"type": strs[item.kind], "polyline": arr(item.polyline)}
        else:
            feature = {"type": strs[item.kind], "polygon": arr(item.polygon)}
        if item.extra:
            _merge_extra(feature, item.extra, source, f"map_features[{item.id!r}]", canon)
        put(item.id, "other", feature)
    return out


def _lights_sd(
    scenario: Scenario, dataset: Any, dtype: np.dtype, source: str, canon: _Canon
) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    steps = scenario.num_steps
    strs = _Interned({"": None})  # no entry at a step: None, as ScenarioNet writes it
    for light in scenario.traffic_lights:
        extra = dict(light.extra)
        key = _intern(str(extra.pop("sd_key", light.lane_id)))
        field = f"dynamic_map_states[{key!r}]"
        if key in out:
            raise ScenarioFormatError(f"{source}: traffic light key {key!r} is used twice")
        state: dict[str, Any] = {"object_state": [strs[s] for s in light.states.tolist()]}
        _merge_extra(state, extra.pop("state", {}), source, f"{field}.state", canon)
        meta = {"track_length": steps, "type": "TRAFFIC_LIGHT", "object_id": key, "dataset": dataset}
        _merge_extra(
            meta, extra.pop("metadata", {}), source, f"{field}.metadata", canon, overridable=tuple(meta)
        )
        lane = _id_out(light.lane_id)
        entry: dict[str, Any] = {
            "type": _intern(str(extra.pop("type", "TRAFFIC_LIGHT"))),
            "state": state,
            "lane": lane if type(lane) is int else _intern(str(lane)),
            "stop_point": canon.array(np.ascontiguousarray(light.stop_point, dtype=dtype)),
            "metadata": meta,
        }
        out[key] = _merge_extra(entry, extra, source, field, canon)
    return out


def _tracks_sd(
    scenario: Scenario,
    dataset: Any,
    ids: list[str],
    types: list[str],
    position: np.ndarray,
    dtype: np.dtype,
    source: str,
    canon: _Canon,
) -> dict[str, dict[str, Any]]:
    """SD tracks; ``position`` is the (A, T, 3) canonical copy in ``dtype`` (also used by the summary)."""
    tr = scenario.tracks
    steps = scenario.num_steps
    leftovers = scenario.extra_metadata.get(SD_TRACKS_KEY, {})
    # One copy per field, then a fresh row view per track (the SD shares nothing with the Scenario).
    heading = canon.array(np.array(tr.heading, dtype=dtype, order="C"))
    velocity = canon.array(np.array(tr.velocity, dtype=dtype, order="C"))
    # (3, A, T) so that each track's length/width/height row is contiguous.
    size = canon.array(np.array(np.moveaxis(tr.size, -1, 0), dtype=dtype, order="C"))
    valid = canon.array(np.array(tr.valid, dtype=bool, order="C"))
    out: dict[str, dict[str, Any]] = {}
    rows = zip(
        ids,
        types,
        list(position),
        list(size[0]),
        list(size[1]),
        list(size[2]),
        list(heading),
        list(velocity),
        list(valid),
    )
    for track_id, track_type, pos, length, width, height, head, vel, val in rows:
        if track_id in out:
            raise ScenarioFormatError(f"{source}: track id {track_id!r} is used twice")
        state: dict[str, Any] = {
            "position": pos,
            "length": length,
            "width": width,
            "height": height,
            "heading": head,
            "velocity": vel,
            "valid": val,
        }
        meta = {"track_length": steps, "type": track_type, "object_id": track_id, "dataset": dataset}
        entry: dict[str, Any] = {"type": track_type, "state": state, "metadata": meta}
        leftover = leftovers.get(track_id)
        if leftover:
            field = f"tracks[{track_id!r}]"
            leftover = dict(leftover)
            _merge_extra(state, leftover.pop("state", {}), source, f"{field}.state", canon)
            _merge_extra(
                meta, leftover.pop("metadata", {}), source, f"{field}.metadata", canon, overridable=("type",)
            )
            _merge_extra(entry, leftover, source, field, canon)
        out[track_id] = entry
    return out


def _object_summary(
    ids: list[str], types: list[str], position: np.ndarray, valid: np.ndarray
) -> dict[str, dict[str, Any]]:
    """MetaDrive's per-track summary, computed for all tracks at once.

    Args:
        ids: (A,) interned track ids.
        types: (A,) interned type strings.
        position: (A, T, 3) positions as written.
        valid: (A, T) validity.
    """
    count, steps = valid.shape
    xy = position[..., :2].astype(np.float64)
    arange = np.broadcast_to(np.arange(steps), (count, steps))
    # Previous valid step of every step (-1 before the first), so that consecutive *valid*
    # points are differenced, as MetaDrive does on the compressed track.
    last_valid = np.maximum.accumulate(np.where(valid, arange, -1), axis=1)
    prev = np.concatenate([np.full((count, 1), -1), last_valid[:, :-1]], axis=1)
    has_prev = valid & (prev >= 0)
    delta = xy - xy[np.arange(count)[:, None], np.clip(prev, 0, None)]
    # sqrt(dx*dx + dy*dy), summed in this order: the exact arithmetic of np.linalg.norm(axis=-1).
    step_dist = np.where(
        has_prev, np.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1]), 0.0
    )
    moving = step_dist.sum(axis=1)
    valid_length = valid.sum(axis=1)
    first = np.where(valid.any(axis=1), valid.argmax(axis=1), steps)
    after_first = arange >= first[:, None]
    gap = after_first & ~valid
    first_gap = np.where(gap.any(axis=1), gap.argmax(axis=1), steps)
    continuous = np.where(valid_length > 0, first_gap - first, 0)
    return {
        track_id: {
            "type": track_type,
            "object_id": track_id,
            "track_length": int(steps),
            "moving_distance": distance,
            "valid_length": length,
            "continuous_valid_length": run,
        }
        for track_id, track_type, distance, length, run in zip(
            ids, types, moving.astype(np.float64).tolist(), valid_length.tolist(), continuous.tolist()
        )
    }


def _map_height_diff(map_sd: dict[str, dict[str, Any]]) -> float:
    """MetaDrive's ``map_height_diff``: z range over road lines, scanned in order until above 10 m."""
    lines = [
        feature["polyline"]
        for feature in map_sd.values()
        if str(feature["type"]).startswith("ROAD_LINE_") and "polyline" in feature
    ]
    zs = [np.asarray(points)[..., -1].reshape(-1) for points in lines]
    zs = [z for z in zs if z.size]
    if not zs:
        return float(-math.inf - math.inf)
    z = np.concatenate(zs).astype(np.float64)
    if not np.isfinite(z).all():
        # Python's max/min skip NaN differently from numpy's; keep MetaDrive's scan exactly.
        top, bottom = -math.inf, math.inf
        for values in zs:
            top, bottom = max(top, float(values.max())), min(bottom, float(values.min()))
            if top - bottom > _MAP_HEIGHT_TARGET_M:
                break
        return float(top - bottom)
    starts = np.cumsum([0] + [values.size for values in zs[:-1]])
    tops = np.maximum.accumulate(np.maximum.reduceat(z, starts))
    bottoms = np.minimum.accumulate(np.minimum.reduceat(z, starts))
    over = np.flatnonzero(tops - bottoms > _MAP_HEIGHT_TARGET_M)
    stop = int(over[0]) if over.size else len(zs) - 1
    return float(tops[stop] - bottoms[stop])


def _number_summary(
    types: list[str], lights_sd: dict, map_sd: dict, object_summary: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """MetaDrive's ``number_summary`` with sets written as sorted lists (deterministic bytes)."""
    each_type: dict[str, int] = {}
    moving_each: dict[str, int] = {}
    num_moving = 0
    for track_type in types:
        each_type[track_type] = each_type.get(track_type, 0) + 1
    for item in object_summary.values():
        if item["moving_distance"] > _MOVING_DISTANCE_M:
            num_moving += 1
            moving_each[item["type"]] = moving_each.get(item["type"], 0) + 1
    light_counts: dict[str, int] = {}
    for light in lights_sd.values():
        for state in light["state"]["object_state"]:
            if state is not None:
                light_counts[state] = light_counts.get(state, 0) + 1
    return {
        "num_objects": len(types),
        "object_types": sorted(each_type),
        "num_objects_each_type": each_type,
        "num_moving_objects": num_moving,
        "num_moving_objects_each_type": moving_each,
        "num_traffic_lights": len(lights_sd),
        "num_traffic_light_types": sorted(light_counts),
        "num_traffic_light_each_step": light_counts,
        "num_map_features": len(map_sd),
        "map_height_diff": _map_height_diff(map_sd),
    }


def scenario_to_sd(scenario: Scenario, float_dtype: type | np.dtype = np.float64) -> dict:
    """A ScenarioNet SD dict for ``scenario`` (only plain Python values and ndarrays).

    The dict is canonical (see the section comment in the source): plain ``pickle.dumps`` of it
    gives the same bytes as ``database.dumps_sd``, whatever objects ``scenario`` shares.

    Args:
        scenario: the scenario to convert.
        float_dtype: dtype of every float array written (``np.float64`` is lossless;
            ``np.float32`` halves the size, as ScenarioNet's WOMD converter does).

    Returns:
        A dict with ``id, version, length, tracks, dynamic_map_states, map_features, metadata``;
        ``metadata`` carries ``ts``, ``coordinate``, ``metadrive_processed`` and freshly computed
        ``object_summary`` and ``number_summary``.

    Raises:
        ScenarioFormatError: duplicate ids, or extra values that plain pickle cannot hold.
    """
    dtype = np.dtype(float_dtype)
    if dtype.kind != "f":
        raise ScenarioFormatError(f"float_dtype must be a float dtype, got {dtype}")
    canon = _Canon()
    source = f"scenario {scenario.scenario_id!r}"
    steps = scenario.num_steps
    scenario_id = _plain(scenario.scenario_id, source, "id", canon)
    dataset = _plain(scenario.dataset, source, "metadata.dataset", canon)
    tr = scenario.tracks
    ids = [_intern(str(t)) for t in tr.ids.tolist()]
    type_names = _Interned()
    types = [type_names[t] for t in tr.object_types.tolist()]
    position = canon.array(np.array(tr.position, dtype=dtype, order="C"))
    tracks_sd = _tracks_sd(scenario, dataset, ids, types, position, dtype, source, canon)
    lights_sd = _lights_sd(scenario, dataset, dtype, source, canon)
    map_sd = _map_sd(scenario, dtype, source, canon)

    metadata: dict[str, Any] = {
        "id": scenario_id,
        "scenario_id": scenario_id,
        "dataset": dataset,
        "coordinate": _plain(_default_metadata("coordinate", scenario.dataset), source, "metadata", canon),
        "metadrive_processed": _default_metadata("metadrive_processed", scenario.dataset),
        "ts": canon.array(np.ascontiguousarray(scenario.timestamps, dtype=dtype)),
        "track_length": steps,
        "current_time_index": int(scenario.current_time_index),
    }
    if scenario.sdc_index >= 0:
        metadata["sdc_id"] = ids[scenario.sdc_index]
        metadata["sdc_track_index"] = int(scenario.sdc_index)
    t2p: dict[str, dict[str, Any]] = {}
    for row, difficulty in zip(
        scenario.tracks_to_predict.tolist(), scenario.tracks_to_predict_difficulty.tolist()
    ):
        t2p[ids[row]] = {
            "track_index": int(row),
            "track_id": ids[row],
            "difficulty": int(difficulty),
            "object_type": types[row],
        }
    metadata["tracks_to_predict"] = t2p
    metadata["objects_of_interest"] = [
        _plain(t, source, "metadata.objects_of_interest", canon) for t in scenario.objects_of_interest
    ]
    extras = {
        k: v
        for k, v in scenario.extra_metadata.items()
        if k not in (SD_TRACKS_KEY, SD_TOP_LEVEL_KEY) and k not in MODELLED_METADATA_KEYS
    }
    _merge_extra(
        metadata,
        extras,
        source,
        "metadata",
        canon,
        overridable=("scenario_id", "coordinate", "metadrive_processed"),
    )
    object_summary = _object_summary(ids, types, position, np.asarray(tr.valid))
    metadata["object_summary"] = object_summary
    metadata["number_summary"] = _number_summary(types, lights_sd, map_sd, object_summary)

    sd: dict[str, Any] = {
        "id": scenario_id,
        "version": _plain(scenario.version, source, "version", canon),
        "length": steps,
        "tracks": tracks_sd,
        "dynamic_map_states": lights_sd,
        "map_features": map_sd,
        "metadata": metadata,
    }
    _merge_extra(sd, scenario.extra_metadata.get(SD_TOP_LEVEL_KEY, {}), source, "top level", canon)
    return sd


# --------------------------------------------------------------------------------------------
# MetaDrive's sanity rules


def _check_types(value: Any, source: str, field: str) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise _fail(source, field, f"dict key {key!r} is not a str")
            _check_types(item, source, f"{field}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_types(item, source, f"{field}[{i}]")
    elif isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise _fail(source, field, "object arrays are not allowed")
    elif not isinstance(value, _PLAIN_SCALARS):
        raise _fail(source, field, f"type {type(value).__name__} is not allowed in a scenario file")


def _check_state_dict(obj: Any, steps: int, obj_id: str, source: str, field: str) -> None:
    obj = _require_dict(obj, source, field)
    for key in ("type", "state", "metadata"):
        if key not in obj:
            raise _fail(source, f"{field}.{key}", "missing")
    state = _require_dict(obj["state"], source, f"{field}.state")
    for key, value in state.items():
        if not isinstance(value, (np.ndarray, list, tuple)) or len(value) != steps:
            raise _fail(source, f"{field}.state.{key}", f"expected {steps} entries")
        if isinstance(value, np.ndarray) and (
            value.ndim not in (1, 2) or (value.ndim == 2 and value.shape[1] == 0)
        ):
            raise _fail(
                source, f"{field}.state.{key}", f"expected a 1-D or (T, k>0) array, got {value.shape}"
            )
    meta = _require_dict(obj["metadata"], source, f"{field}.metadata")
    for key in ("type", "object_id"):
        if key not in meta:
            raise _fail(source, f"{field}.metadata.{key}", "missing")
    if meta["object_id"] != obj_id:
        raise _fail(
            source, f"{field}.metadata.object_id", f"{meta['object_id']!r} differs from the key {obj_id!r}"
        )


def check_sd(sd: dict, source: str = "<dict>", *, check_types: bool = True) -> None:
    """Check an SD dict against MetaDrive's ``ScenarioDescription.sanity_check`` rules.

    Str dict keys; only plain Python values and ndarrays; every state array of length
    ``length``; tracks with ``position`` and ``heading``; lanes with a ``polyline``; metadata
    with ``ts`` of shape ``(length,)``, ``coordinate`` and ``metadrive_processed``. Unlike
    MetaDrive, track type ``UNSET`` (a valid WOMD object type) is accepted.

    Args:
        sd: the SD dict.
        source: name used in messages.
        check_types: walk the whole dict for disallowed types (a writer that builds its bytes
            of ``scenario_to_sd`` output, which holds plain types by construction, can skip
            this walk).

    Raises:
        ScenarioFormatError: naming ``source`` and the field at fault.
    """
    if not isinstance(sd, dict):
        raise ScenarioFormatError(f"{source}: expected a scenario dict, got {_describe(sd)}")
    for key in _TOP_LEVEL_KEYS:
        if key not in sd:
            raise _fail(source, key, "missing")
    if check_types:
        _check_types(sd, source, "sd")
    steps = sd["length"]
    for obj_id, track in _require_dict(sd["tracks"], source, "tracks").items():
        _check_state_dict(track, steps, obj_id, source, f"tracks[{obj_id!r}]")
        for key in ("position", "heading"):
            if key not in track["state"]:
                raise _fail(source, f"tracks[{obj_id!r}].state.{key}", "missing")
    for obj_id, light in _require_dict(sd["dynamic_map_states"], source, "dynamic_map_states").items():
        _check_state_dict(light, steps, obj_id, source, f"dynamic_map_states[{obj_id!r}]")
    for fid, feature in _require_dict(sd["map_features"], source, "map_features").items():
        feature = _require_dict(feature, source, f"map_features[{fid!r}]")
        if str(feature.get("type", "")).startswith("LANE_") and not isinstance(
            feature.get("polyline"), (np.ndarray, list, tuple)
        ):
            raise _fail(source, f"map_features[{fid!r}].polyline", "missing (required for lanes)")
    metadata = _require_dict(sd["metadata"], source, "metadata")
    for key in ("ts", "coordinate", "metadrive_processed"):
        if key not in metadata:
            raise _fail(source, f"metadata.{key}", "missing")
    if np.shape(metadata["ts"]) != (steps,):
        raise _fail(source, "metadata.ts", f"expected shape ({steps},), got {np.shape(metadata['ts'])}")
