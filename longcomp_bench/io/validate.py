"""Internal consistency of a ``Scenario``: one check for real and synthetic data alike.

``validate_scenario`` is what every reader runs on what it produced and what the synthetic
generator's tests run on what it generates. ``scenario_differences`` compares two scenarios
field by field (exact, NaN equal to NaN); round-trip tests use it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io.scenario import Lane, LaneNeighbor, MapFeatures, Polygon, Polyline, Scenario, StopSign
from longcomp_bench.io.sdkeys import GROUP_MARKER_KEY, LANE_KEYS, MODELLED_METADATA_KEYS, SD_TRACKS_KEY

__all__ = ["assert_scenarios_equal", "scenario_differences", "validate_scenario"]

# Keys a feature's ``extra`` may not hold: the writer derives them from the model's fields.
_LANE_RESERVED: Final = LANE_KEYS | {GROUP_MARKER_KEY}
_POLYLINE_RESERVED: Final = frozenset({"type", "polyline", GROUP_MARKER_KEY})
_POLYGON_RESERVED: Final = frozenset({"type", "polygon", "polyline", GROUP_MARKER_KEY})
_STOP_RESERVED: Final = frozenset({"type", "lane", "position", GROUP_MARKER_KEY})
_LIGHT_RESERVED: Final = frozenset({"lane", "stop_point"})


def _fail(source: str, problem: str) -> ScenarioFormatError:
    return ScenarioFormatError(f"{source}: {problem}")


def _check_array(
    value: Any, shape: tuple[int | None, ...], dtype_kind: str, source: str, name: str
) -> np.ndarray:
    """``value`` must be an ndarray of ``shape`` (None = any size) and numpy kind ``dtype_kind``."""
    if not isinstance(value, np.ndarray):
        raise _fail(source, f"{name} must be a numpy array, got {type(value).__name__}")
    if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
        expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise _fail(source, f"{name} has shape {value.shape}, expected {expected}")
    kinds = {"f": "float64", "b": "bool", "i": "int64", "U": "str"}
    ok = {
        "f": value.dtype == np.float64,
        "b": value.dtype == np.bool_,
        "i": value.dtype == np.int64,
        "U": value.dtype.kind == "U",
    }[dtype_kind]
    if not ok:
        raise _fail(source, f"{name} has dtype {value.dtype}, expected {kinds[dtype_kind]}")
    return value


def _check_points(
    points: Any, source: str, name: str, pending: list[tuple[str, np.ndarray]], *, min_points: int = 0
) -> None:
    """``points`` must be float64 ``(N, 3)``; queued in ``pending`` for one batched finiteness check."""
    if not (
        type(points) is np.ndarray
        and points.ndim == 2
        and points.shape[1] == 3
        and points.dtype == np.float64
    ):
        _check_array(points, (None, 3), "f", source, name)
    if points.shape[0] < min_points:
        raise _fail(source, f"{name} has {points.shape[0]} point(s), expected at least {min_points}")
    pending.append((name, points))


def _check_finite(pending: list[tuple[str, np.ndarray]], source: str) -> None:
    """All queued point arrays are finite; names the first that is not."""
    if not pending:
        return
    if np.isfinite(np.concatenate([points.reshape(-1) for _, points in pending])).all():
        return
    for name, points in pending:
        if not np.isfinite(points).all():
            raise _fail(source, f"{name} has non-finite coordinates")


def _check_extra(extra: Any, reserved: frozenset[str], source: str, name: str) -> None:
    if not isinstance(extra, dict):
        raise _fail(source, f"{name}.extra must be a dict, got {type(extra).__name__}")
    bad = sorted(k for k in extra if not isinstance(k, str) or k in reserved)
    if bad:
        raise _fail(source, f"{name}.extra holds keys the model already represents: {bad}")


def _check_index_range(start: int, end: int, source: str, name: str) -> None:
    if start < 0 or end < start:
        raise _fail(source, f"{name} has an invalid index range [{start}, {end}]")


_F64: Final = np.dtype(np.float64)


def _points_ok(points: Any, min_points: int) -> bool:
    return (
        type(points) is np.ndarray
        and points.ndim == 2
        and points.shape[1] == 3
        and points.dtype == _F64
        and points.shape[0] >= min_points
    )


def _extra_ok(extra: Any, reserved: frozenset[str]) -> bool:
    if type(extra) is not dict:
        return False
    return not extra or all(isinstance(k, str) and k not in reserved for k in extra)


def _map_is_clean(features: MapFeatures) -> bool:
    """A fast pass that is True only if ``_check_map`` would find nothing.

    It never raises: on any doubt it says False, and ``_check_map`` then walks the map and
    names the first problem exactly as it always has.
    """
    try:
        return _map_is_clean_unchecked(features)
    except (TypeError, ValueError, AttributeError):
        return False


def _map_is_clean_unchecked(features: MapFeatures) -> bool:
    ids: list[Any] = []
    arrays: list[np.ndarray] = []
    for lane in features.lanes:
        if type(lane) is not Lane or not _points_ok(lane.polyline, 1):
            return False
        mph = lane.speed_limit_mph
        if not (math.isnan(mph) or (math.isfinite(mph) and mph >= 0)):
            return False
        for ref in lane.entry_lanes:
            if type(ref) is not str:
                return False
        for ref in lane.exit_lanes:
            if type(ref) is not str:
                return False
        for n in lane.left_neighbors + lane.right_neighbors:
            if (
                n.self_start_index < 0
                or n.self_end_index < n.self_start_index
                or n.neighbor_start_index < 0
                or n.neighbor_end_index < n.neighbor_start_index
            ):
                return False
        for b in lane.left_boundaries + lane.right_boundaries:
            if b.lane_start_index < 0 or b.lane_end_index < b.lane_start_index:
                return False
        if lane.extra.__class__ is not dict or (lane.extra and not _extra_ok(lane.extra, _LANE_RESERVED)):
            return False
        ids.append(lane.id)
        arrays.append(lane.polyline)
    for line in (*features.road_lines, *features.road_edges):
        if type(line) is not Polyline or not _points_ok(line.polyline, 1):
            return False
        if line.extra.__class__ is not dict or (line.extra and not _extra_ok(line.extra, _POLYLINE_RESERVED)):
            return False
        ids.append(line.id)
        arrays.append(line.polyline)
    for sign in features.stop_signs:
        position = sign.position
        if type(sign) is not StopSign or not (
            type(position) is np.ndarray and position.shape == (3,) and position.dtype == _F64
        ):
            return False
        if not _extra_ok(sign.extra, _STOP_RESERVED):
            return False
        ids.append(sign.id)
        arrays.append(position)
    for poly in (*features.crosswalks, *features.speed_bumps, *features.driveways):
        if type(poly) is not Polygon or not _points_ok(poly.polygon, 1):
            return False
        if not _extra_ok(poly.extra, _POLYGON_RESERVED):
            return False
        ids.append(poly.id)
        arrays.append(poly.polygon)
    for item in features.other:
        if type(item) is Polyline:
            points, reserved = item.polyline, _POLYLINE_RESERVED
        elif type(item) is Polygon:
            points, reserved = item.polygon, _POLYGON_RESERVED
        else:
            return False
        if not _points_ok(points, 0) or not _extra_ok(item.extra, reserved):
            return False
        ids.append(item.id)
        arrays.append(points)
    for fid in ids:
        if type(fid) is not str or not fid:
            return False
    if len(set(ids)) != len(ids):
        return False
    return not arrays or bool(np.isfinite(np.concatenate([a.reshape(-1) for a in arrays])).all())


def _check_map(features: MapFeatures, source: str) -> None:
    seen: dict[str, str] = {}
    pending: list[tuple[str, np.ndarray]] = []

    def register(fid: Any, name: str) -> None:
        if not isinstance(fid, str) or not fid:
            raise _fail(source, f"{name} has id {fid!r}, expected a non-empty str")
        if fid in seen:
            raise _fail(source, f"map feature id {fid!r} is used by both {seen[fid]} and {name}")
        seen[fid] = name

    for i, lane in enumerate(features.lanes):
        name = f"map lane {lane.id!r}"
        if not isinstance(lane, Lane):
            raise _fail(source, f"map.lanes[{i}] is a {type(lane).__name__}, expected Lane")
        register(lane.id, name)
        _check_points(lane.polyline, source, f"{name} polyline", pending, min_points=1)
        if not (
            math.isnan(lane.speed_limit_mph)
            or (math.isfinite(lane.speed_limit_mph) and lane.speed_limit_mph >= 0)
        ):
            raise _fail(source, f"{name} has speed limit {lane.speed_limit_mph} mph")
        for ref in (*lane.entry_lanes, *lane.exit_lanes):
            if not isinstance(ref, str):
                raise _fail(source, f"{name} references lane {ref!r}, expected a str id")
        neighbors: tuple[LaneNeighbor, ...] = (*lane.left_neighbors, *lane.right_neighbors)
        for n in neighbors:
            _check_index_range(
                n.self_start_index, n.self_end_index, source, f"{name} neighbour {n.feature_id!r}"
            )
            _check_index_range(
                n.neighbor_start_index, n.neighbor_end_index, source, f"{name} neighbour {n.feature_id!r}"
            )
        for b in (*lane.left_boundaries, *lane.right_boundaries):
            _check_index_range(
                b.lane_start_index, b.lane_end_index, source, f"{name} boundary {b.boundary_feature_id!r}"
            )
        _check_extra(lane.extra, _LANE_RESERVED, source, name)
    for group, lines in (("road line", features.road_lines), ("road edge", features.road_edges)):
        for line in lines:
            name = f"map {group} {getattr(line, 'id', '?')!r}"
            if not isinstance(line, Polyline):
                raise _fail(source, f"{name} is a {type(line).__name__}, expected Polyline")
            register(line.id, name)
            _check_points(line.polyline, source, f"{name} polyline", pending, min_points=1)
            _check_extra(line.extra, _POLYLINE_RESERVED, source, name)
    for sign in features.stop_signs:
        name = f"map stop sign {getattr(sign, 'id', '?')!r}"
        if not isinstance(sign, StopSign):
            raise _fail(source, f"{name} is a {type(sign).__name__}, expected StopSign")
        register(sign.id, name)
        pos = _check_array(sign.position, (3,), "f", source, f"{name} position")
        if not np.isfinite(pos).all():
            raise _fail(source, f"{name} position is not finite")
        _check_extra(sign.extra, _STOP_RESERVED, source, name)
    for group, polygons in (
        ("crosswalk", features.crosswalks),
        ("speed bump", features.speed_bumps),
        ("driveway", features.driveways),
    ):
        for poly in polygons:
            name = f"map {group} {getattr(poly, 'id', '?')!r}"
            if not isinstance(poly, Polygon):
                raise _fail(source, f"{name} is a {type(poly).__name__}, expected Polygon")
            register(poly.id, name)
            _check_points(poly.polygon, source, f"{name} polygon", pending, min_points=1)
            _check_extra(poly.extra, _POLYGON_RESERVED, source, name)
    for item in features.other:
        name = f"map feature {getattr(item, 'id', '?')!r}"
        register(item.id, name)
        if isinstance(item, Polyline):
            _check_points(item.polyline, source, f"{name} polyline", pending)
            _check_extra(item.extra, _POLYLINE_RESERVED, source, name)
        elif isinstance(item, Polygon):
            _check_points(item.polygon, source, f"{name} polygon", pending)
            _check_extra(item.extra, _POLYGON_RESERVED, source, name)
        else:
            raise _fail(source, f"{name} is a {type(item).__name__}, expected Polyline or Polygon")
    _check_finite(pending, source)


def validate_scenario(scenario: Scenario, source: str | None = None) -> None:
    """Check that ``scenario`` is internally consistent.

    Checks: ids (scenario, tracks, map features, signal lanes) are non-empty unique strings;
    ``timestamps`` is ``(T,)`` float64, finite and strictly increasing; every track array has
    the documented shape ``(A, T, ...)`` and dtype (float64, ``valid`` bool); states are finite
    wherever valid and box sizes non-negative there; ``current_time_index`` is in ``[0, T)``;
    ``sdc_index`` is -1 or a row; ``tracks_to_predict`` rows are unique and in range, with a
    difficulty each; ``objects_of_interest`` are track ids; polylines and polygons are finite
    ``(N, 3)``; traffic-light states have T entries; ``extra`` dicts hold no key the model
    already represents.

    Args:
        scenario: the scenario to check.
        source: file or object name for the message (defaults to the scenario id).

    Raises:
        ScenarioFormatError: naming ``source`` and the first inconsistency found.
    """
    src = source if source is not None else f"scenario {getattr(scenario, 'scenario_id', '?')!r}"
    if not isinstance(scenario, Scenario):
        raise _fail(src, f"expected a Scenario, got {type(scenario).__name__}")
    if not isinstance(scenario.scenario_id, str) or not scenario.scenario_id:
        raise _fail(src, f"scenario_id must be a non-empty str, got {scenario.scenario_id!r}")
    for name in ("dataset", "version"):
        if not isinstance(getattr(scenario, name), str):
            raise _fail(src, f"{name} must be a str, got {getattr(scenario, name)!r}")

    ts = _check_array(scenario.timestamps, (None,), "f", src, "timestamps")
    steps = ts.shape[0]
    if steps < 1:
        raise _fail(src, "timestamps is empty")
    if not np.isfinite(ts).all():
        raise _fail(src, "timestamps are not finite")
    if steps > 1 and not (np.diff(ts) > 0).all():
        bad = int(np.flatnonzero(np.diff(ts) <= 0)[0])
        raise _fail(src, f"timestamps are not strictly increasing at step {bad + 1}")
    current = scenario.current_time_index
    if not isinstance(current, (int, np.integer)) or isinstance(current, bool) or not 0 <= current < steps:
        raise _fail(src, f"current_time_index {current!r} is outside [0, {steps})")

    tr = scenario.tracks
    ids = _check_array(tr.ids, (None,), "U", src, "tracks.ids")
    count = ids.shape[0]
    _check_array(tr.object_types, (count,), "U", src, "tracks.object_types")
    position = _check_array(tr.position, (count, steps, 3), "f", src, "tracks.position")
    heading = _check_array(tr.heading, (count, steps), "f", src, "tracks.heading")
    velocity = _check_array(tr.velocity, (count, steps, 2), "f", src, "tracks.velocity")
    size = _check_array(tr.size, (count, steps, 3), "f", src, "tracks.size")
    valid = _check_array(tr.valid, (count, steps), "b", src, "tracks.valid")
    id_list = ids.tolist()
    if any(not t for t in id_list):
        raise _fail(src, "a track has an empty id")
    if len(set(id_list)) != count:
        dupes = sorted({t for t in id_list if id_list.count(t) > 1})
        raise _fail(src, f"track ids are not unique: {dupes[:5]}")
    for name, arr in (("position", position), ("heading", heading), ("velocity", velocity), ("size", size)):
        if np.isfinite(arr).all():
            continue  # the common case; the masked check below only runs when something is not
        finite = np.isfinite(arr) if arr.ndim == 2 else np.isfinite(arr).all(axis=-1)
        bad = valid & ~finite
        if bad.any():
            row, step = (int(v) for v in np.argwhere(bad)[0])
            raise _fail(src, f"track {id_list[row]!r} has a non-finite {name} at valid step {step}")
    if (size < 0).any():
        negative = valid & (size < 0).any(axis=-1)
        if negative.any():
            row, step = (int(v) for v in np.argwhere(negative)[0])
            raise _fail(src, f"track {id_list[row]!r} has a negative box size at valid step {step}")

    sdc = scenario.sdc_index
    if not isinstance(sdc, (int, np.integer)) or isinstance(sdc, bool) or not -1 <= sdc < count:
        raise _fail(src, f"sdc_index {sdc!r} is outside [-1, {count})")
    t2p = _check_array(scenario.tracks_to_predict, (None,), "i", src, "tracks_to_predict")
    _check_array(
        scenario.tracks_to_predict_difficulty, (t2p.shape[0],), "i", src, "tracks_to_predict_difficulty"
    )
    if t2p.size and (t2p.min() < 0 or t2p.max() >= count):
        raise _fail(src, f"tracks_to_predict rows {t2p.tolist()} are outside [0, {count})")
    if np.unique(t2p).size != t2p.size:
        raise _fail(src, f"tracks_to_predict rows {t2p.tolist()} are not unique")
    known = set(id_list)
    missing = [t for t in scenario.objects_of_interest if t not in known]
    if missing:
        raise _fail(src, f"objects_of_interest {missing[:5]} are not track ids")

    if not isinstance(scenario.map, MapFeatures):
        raise _fail(src, f"map must be MapFeatures, got {type(scenario.map).__name__}")
    if not _map_is_clean(scenario.map):
        _check_map(scenario.map, src)

    lanes_seen: set[str] = set()
    for light in scenario.traffic_lights:
        name = f"traffic light of lane {light.lane_id!r}"
        if not isinstance(light.lane_id, str) or not light.lane_id:
            raise _fail(src, f"{name} has an invalid lane id")
        key = (
            str(light.extra.get("sd_key", light.lane_id)) if isinstance(light.extra, dict) else light.lane_id
        )
        if key in lanes_seen:
            raise _fail(src, f"{name} appears twice")
        lanes_seen.add(key)
        _check_array(light.states, (steps,), "U", src, f"{name} states")
        stop = _check_array(light.stop_point, (3,), "f", src, f"{name} stop_point")
        if not np.isfinite(stop).all():
            raise _fail(src, f"{name} stop_point is not finite")
        _check_extra(light.extra, _LIGHT_RESERVED, src, name)

    extra = scenario.extra_metadata
    if not isinstance(extra, dict):
        raise _fail(src, f"extra_metadata must be a dict, got {type(extra).__name__}")
    bad_keys = sorted(k for k in extra if not isinstance(k, str) or k in MODELLED_METADATA_KEYS)
    if bad_keys:
        raise _fail(src, f"extra_metadata holds keys the model already represents: {bad_keys}")
    leftovers = extra.get(SD_TRACKS_KEY, {})
    if not isinstance(leftovers, dict) or not set(leftovers) <= known:
        stray = sorted(set(leftovers) - known)[:5] if isinstance(leftovers, dict) else leftovers
        raise _fail(src, f"extra_metadata[{SD_TRACKS_KEY!r}] names tracks that do not exist: {stray}")


# --------------------------------------------------------------------------------------------
# comparison


def _value_differences(a: Any, b: Any, path: str, out: list[str]) -> None:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            out.append(f"{path}: {type(a).__name__} != {type(b).__name__}")
        elif a.shape != b.shape:
            out.append(f"{path}: shape {a.shape} != {b.shape}")
        elif a.dtype != b.dtype and not (a.dtype.kind == "U" and b.dtype.kind == "U"):
            out.append(f"{path}: dtype {a.dtype} != {b.dtype}")
        elif a.dtype.kind in "fc" and b.dtype.kind in "fc":
            if not np.array_equal(a, b, equal_nan=True):
                out.append(f"{path}: values differ (max |diff| {np.nanmax(np.abs(a - b))})")
        elif not np.array_equal(a, b):
            out.append(f"{path}: values differ")
        return
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        if set(a) != set(b):
            out.append(f"{path}: keys {sorted(map(str, a))} != {sorted(map(str, b))}")
            return
        for key in a:
            _value_differences(a[key], b[key], f"{path}[{key!r}]", out)
        return
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if type(a) is not type(b) or len(a) != len(b):
            out.append(f"{path}: {type(a).__name__}[{len(a)}] != {type(b).__name__}[{len(b)}]")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            _value_differences(x, y, f"{path}[{i}]", out)
        return
    if hasattr(a, "__dataclass_fields__") and type(a) is type(b):
        for name in a.__dataclass_fields__:
            _value_differences(getattr(a, name), getattr(b, name), f"{path}.{name}", out)
        return
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return
    if type(a) is not type(b) or a != b:
        out.append(f"{path}: {a!r} != {b!r}")


def scenario_differences(a: Scenario, b: Scenario) -> list[str]:
    """Every field where ``a`` and ``b`` differ (exact; NaN equals NaN); empty when equal.

    Arrays compare by shape, dtype and values; str arrays by content whatever their width.
    """
    out: list[str] = []
    _value_differences(a, b, "scenario", out)
    return out


def assert_scenarios_equal(a: Scenario, b: Scenario) -> None:
    """Raise ``AssertionError`` listing the first differences when ``a`` and ``b`` differ."""
    diffs = scenario_differences(a, b)
    if diffs:
        shown = "\n  ".join(diffs[:20])
        raise AssertionError(f"scenarios differ in {len(diffs)} field(s):\n  {shown}")
