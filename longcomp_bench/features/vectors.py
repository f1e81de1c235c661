"""Fixed-length vectors: the group layout of ``v_e`` and ``v_s``, their schema and their assembly.

Each group is a list of features of four kinds:

* ``series``: a history time series, summarised by mean, std, min, max and least-squares slope;
* ``value``: a static number, as it is;
* ``onehot``: a categorical value, one column per category;
* ``flag``: a boolean, one 0/1 column.

Every group ends with a valid bit; an absent group is all zeros, valid bit included. Groups are
concatenated in the order of ``EGO_GROUPS`` / ``SOCIAL_GROUPS``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from longcomp_bench.features.config import (
    AGENT_CATEGORIES,
    DEVICE_TYPES,
    GEOMETRY_TYPES,
    LANE_CATEGORIES,
    LIGHT_CATEGORIES,
    FeatureConfig,
)
from longcomp_bench.features.geometry import SERIES_STATISTICS, series_stats
from longcomp_bench.features.schema import Column, VectorSchema
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray

FeatureKind = Literal["series", "value", "onehot", "flag"]
_PER_SECOND: Final = {
    "": "1/s",
    "m": "m/s",
    "m/s": "m/s^2",
    "m/s^2": "m/s^3",
    "rad": "rad/s",
    "rad/s": "rad/s^2",
    "1/m": "1/(m s)",
    "s": "",
}


@dataclass(frozen=True)
class FeatureSpec:
    """One feature of a group: its name, kind, unit, categories (one-hots) and meaning."""

    name: str
    kind: FeatureKind
    unit: str = ""
    description: str = ""
    categories: tuple[str, ...] = ()


@dataclass(frozen=True)
class GroupSpec:
    """A feature group: its name, features in column order and meaning."""

    name: str
    features: tuple[FeatureSpec, ...]
    description: str = ""


def _series(name: str, unit: str, description: str) -> FeatureSpec:
    return FeatureSpec(name, "series", unit, description)


def _value(name: str, unit: str, description: str) -> FeatureSpec:
    return FeatureSpec(name, "value", unit, description)


KINEMATICS: Final = GroupSpec(
    "kinematics",
    (
        _series("x", "m", "longitudinal position in the final frame"),
        _series("y", "m", "lateral position in the final frame (left positive)"),
        _series("vx", "m/s", "longitudinal velocity in the final frame"),
        _series("vy", "m/s", "lateral velocity in the final frame"),
        _series("ax", "m/s^2", "longitudinal acceleration in the final frame"),
        _series("ay", "m/s^2", "lateral acceleration in the final frame"),
        _series("speed", "m/s", "speed"),
        _series("speed_rate", "m/s^2", "time derivative of the speed (tangential acceleration)"),
        _series("heading", "rad", "heading relative to the final heading"),
        _series("yaw_rate", "rad/s", "time derivative of the heading"),
        _series("curvature", "1/m", "yaw rate / speed; 0 below the curvature speed guard"),
        _value("current_speed", "m/s", "speed at the current step"),
        _value("path_length", "m", "length of the history path"),
        _value("observed_duration", "s", "duration of the valid history span"),
        _value("length", "m", "box length at the current step"),
        _value("width", "m", "box width at the current step"),
    ),
    "focal agent's motion over the history, relative to its final pose",
)

LANE: Final = GroupSpec(
    "lane",
    (
        FeatureSpec("lane_type", "onehot", "", "type of the assigned lane", LANE_CATEGORIES),
        FeatureSpec("interpolating", "flag", "", "the lane interpolates between others (junction)"),
        _series("s", "m", "Frenet arc length along lane and neighbours, relative to the final position"),
        _series("d", "m", "Frenet lateral offset (left positive)"),
        _value("heading_error", "rad", "agent heading minus lane heading at the current step"),
        _value("lateral_offset", "m", "signed distance to the lane centre line at the current step"),
        _value("distance_to_lane_end", "m", "arc length left on the assigned lane"),
        _value("num_left_neighbors", "", "same-direction neighbour lanes on the left"),
        _value("num_right_neighbors", "", "same-direction neighbour lanes on the right"),
    ),
    "assigned lane (heading difference < 30 deg, distance < 6.5 m)",
)

SPEED_LIMIT: Final = GroupSpec(
    "speed_limit",
    (
        _value("limit", "m/s", "speed limit of the assigned lane"),
        _series("compliance", "m/s", "speed minus limit"),
        _value("current_compliance", "m/s", "speed minus limit at the current step"),
    ),
    "speed limit of the assigned lane; absent when no lane or no known limit",
)

TRAFFIC_LIGHT_STATE: Final = GroupSpec(
    "traffic_light_state",
    (
        FeatureSpec(
            "state", "onehot", "", "signal state of the assigned lane at the current step", LIGHT_CATEGORIES
        ),
    ),
    "signal of the assigned lane; absent when the lane has no signal entry at the current step",
)

DEVICE_FEATURES: Final = (
    _value("distance", "m", "distance at the current step (0 inside a polygon)"),
    _value("bearing_cos", "", "cosine of the direction of the closest point in the final frame"),
    _value("bearing_sin", "", "sine of that direction (left positive)"),
    _value("x", "m", "longitudinal coordinate of the closest point in the final frame"),
    _value("y", "m", "lateral coordinate of the closest point in the final frame"),
    _series("distance_history", "m", "distance to the same instance over the history"),
)
_DEVICE_TEXT: Final = {
    "stop_sign": "stop sign",
    "crosswalk": "crosswalk (polygon)",
    "traffic_light": "traffic-light stop point",
    "speed_bump": "speed bump (polygon)",
}
LIGHT_DEVICE_FEATURES: Final = DEVICE_FEATURES + (
    FeatureSpec(
        "state",
        "onehot",
        "",
        "state of that signal at the current step (no entry: unknown)",
        LIGHT_CATEGORIES,
    ),
)


def _device_layout(device: str) -> tuple[FeatureSpec, ...]:
    return LIGHT_DEVICE_FEATURES if device == "traffic_light" else DEVICE_FEATURES


DEVICE_CLOSEST: Final = tuple(
    GroupSpec(f"{d}_closest", _device_layout(d), f"closest {_DEVICE_TEXT[d]}") for d in DEVICE_TYPES
)
DEVICE_AHEAD: Final = tuple(
    GroupSpec(
        f"{d}_ahead",
        _device_layout(d),
        f"closest {_DEVICE_TEXT[d]} ahead (positive longitudinal "
        "coordinate of its reference point in the final frame)",
    )
    for d in DEVICE_TYPES
)
EGO_GROUPS: Final = (KINEMATICS, LANE, SPEED_LIMIT, TRAFFIC_LIGHT_STATE, *DEVICE_CLOSEST, *DEVICE_AHEAD)

GLOBAL: Final = GroupSpec(
    "global",
    (
        _value("count_vehicle", "", "vehicles within the social radius"),
        _value("count_pedestrian", "", "pedestrians within the social radius"),
        _value("count_cyclist", "", "cyclists within the social radius"),
        _value("count_other", "", "other objects within the social radius"),
        _value("count_moving", "", "non-stationary agents within the social radius"),
        _value("density", "1/ha", "agents within the social radius per hectare"),
        _value("scene_agents", "", "other agents valid at the current step in the whole scenario"),
    ),
    "scene density around the focal agent at the current step",
)

GEOMETRY_FEATURES: Final = (
    _series("x", "m", "relative position, longitudinal, in the focal agent's final frame"),
    _series("y", "m", "relative position, lateral, in the final frame"),
    _series("vx", "m/s", "relative velocity, longitudinal, in the final frame"),
    _series("vy", "m/s", "relative velocity, lateral, in the final frame"),
    _series("x_local", "m", "relative position, longitudinal, in the focal agent's pose at each step"),
    _series("y_local", "m", "relative position, lateral, in the pose at each step"),
    _series("vx_local", "m/s", "relative velocity, longitudinal, in the pose at each step"),
    _series("vy_local", "m/s", "relative velocity, lateral, in the pose at each step"),
    _series("heading_cos", "", "cosine of the relative heading"),
    _series("heading_sin", "", "sine of the relative heading"),
    _series("distance", "m", "distance between the agents"),
    _series("closing_speed", "m/s", "rate of decrease of the distance"),
    _value("current_distance", "m", "distance at the current step"),
    _value("current_x", "m", "longitudinal offset at the current step"),
    _value("current_y", "m", "lateral offset at the current step"),
    _value("current_heading_cos", "", "cosine of the relative heading at the current step"),
    _value("current_heading_sin", "", "sine of the relative heading at the current step"),
    _value("current_speed", "m/s", "the other agent's speed at the current step"),
    _value("current_closing_speed", "m/s", "closing speed at the current step"),
    _value("conflict_separation", "m", "closest separation over the constant-velocity horizon"),
    _value("conflict_time", "s", "time of the closest separation"),
    _value("conflict_x", "m", "conflict point, longitudinal, in the final frame"),
    _value("conflict_y", "m", "conflict point, lateral, in the final frame"),
    _value("conflict_bearing_cos", "", "cosine of the direction of the conflict point in the final frame"),
    _value("conflict_bearing_sin", "", "sine of that direction (left positive)"),
    _value("delta_ttcp", "s", "difference of the times to the conflict point at the current step"),
    _value("mttcp", "s", "minimum of delta-TTCP over the history steps"),
    FeatureSpec("other_type", "onehot", "", "type of the other agent", AGENT_CATEGORIES),
)
_GEOMETRY_TEXT: Final = {
    "leading": "collinear, ahead",
    "trailing": "collinear, behind",
    "head_on": "collinear, facing",
    "parallel_left": "same direction, on the left",
    "parallel_right": "same direction, on the right",
    "opposite_left": "opposite direction, on the left",
    "opposite_right": "opposite direction, on the right",
    "crossing_left": "crossing, on the left",
    "crossing_right": "crossing, on the right",
}
GEOMETRY_GROUPS: Final = tuple(
    GroupSpec(g, GEOMETRY_FEATURES, f"closest non-stationary agent {_GEOMETRY_TEXT[g]}")
    for g in GEOMETRY_TYPES
)
SOCIAL_GROUPS: Final = (GLOBAL, *GEOMETRY_GROUPS)


@functools.cache
def group_columns(group: GroupSpec) -> tuple[Column, ...]:
    """The columns of ``group`` in order, valid bit last."""
    columns: list[Column] = []
    for f in group.features:
        if f.kind == "series":
            for stat in SERIES_STATISTICS:
                unit = _PER_SECOND[f.unit] if stat == "slope" else f.unit
                columns.append(Column(group.name, f.name, stat, "continuous", unit))
        elif f.kind == "value":
            columns.append(Column(group.name, f.name, "value", "continuous", f.unit))
        elif f.kind == "onehot":
            columns.extend(Column(group.name, f.name, f"={c}", "onehot") for c in f.categories)
        else:
            columns.append(Column(group.name, f.name, "=TRUE", "onehot"))
    columns.append(Column(group.name, "valid", "value", "valid"))
    return tuple(columns)


_EGO_SCHEMA: Final = VectorSchema("ego", tuple(c for g in EGO_GROUPS for c in group_columns(g)))
_SOCIAL_SCHEMA: Final = VectorSchema("social", tuple(c for g in SOCIAL_GROUPS for c in group_columns(g)))


def ego_schema(config: FeatureConfig | None = None) -> VectorSchema:
    """Schema of ``v_e``. The layout does not depend on ``config`` (the argument keeps the signature stable)."""
    return _EGO_SCHEMA


def social_schema(config: FeatureConfig | None = None) -> VectorSchema:
    """Schema of ``v_s``. The layout does not depend on ``config`` (the argument keeps the signature stable)."""
    return _SOCIAL_SCHEMA


def assemble_group(
    group: GroupSpec, data: Mapping[str, object], valid: BoolArray, step_seconds: float
) -> Float64Array:
    """The columns of one group for every row, zero-filled where the group is absent.

    Args:
        group: the group layout.
        data: feature name -> array. ``series``: a pair ``(values (..., T), valid (..., T))``;
            ``value``: (...,) floats; ``onehot``: (...,) category indices (-1 = none); ``flag``: (...,) bools.
        valid: (...,) whether the group is present.
        step_seconds: sampling period of the series, s.

    Returns:
        (..., D_g) float64 columns in ``group_columns(group)`` order.
    """
    return assemble_groups([(group, data, valid)], step_seconds)[0]


def assemble_groups(
    groups: Sequence[tuple[GroupSpec, Mapping[str, object], BoolArray]], step_seconds: float
) -> list[Float64Array]:
    """``assemble_group`` of several groups, their series summarised together in one call.

    ``series_stats`` works row by row over the last axis, so summarising the series of many
    groups at once gives each the very values it would get alone, for a fraction of the calls.

    Args:
        groups: ``(group, data, valid)`` triples as ``assemble_group`` takes them; their leading
            shapes may differ.
        step_seconds: sampling period of the series, s.

    Returns:
        One (..., D_g) block per group, in order.
    """
    series_rows: list[tuple[np.ndarray, np.ndarray]] = []
    shapes: list[tuple[int, ...] | None] = []
    for group, data, _ in groups:
        missing = [f.name for f in group.features if f.name not in data]
        if missing:
            raise KeyError(f"group {group.name!r} is missing features {missing}")
        series = [f for f in group.features if f.kind == "series"]
        if not series:
            shapes.append(None)
            continue
        values = _stack_series([data[f.name][0] for f in series], np.float64)  # type: ignore[index]
        masks = _stack_series([data[f.name][1] for f in series], bool)  # type: ignore[index]
        shapes.append(values.shape[:-1])
        series_rows.append((values.reshape(-1, values.shape[-1]), masks.reshape(-1, masks.shape[-1])))
    all_stats: FloatArray | None = None
    if series_rows:
        if len(series_rows) == 1:
            values, masks = series_rows[0]
        else:
            values = np.concatenate([v for v, _ in series_rows])
            masks = np.concatenate([m for _, m in series_rows])
        all_stats = series_stats(values, masks, step_seconds)
    blocks: list[Float64Array] = []
    row = 0
    for (group, data, valid), shape in zip(groups, shapes):
        stats = None
        if shape is not None:
            assert all_stats is not None
            size = int(np.prod(shape))
            stats = all_stats[row : row + size].reshape(shape + (all_stats.shape[-1],))
            row += size
        blocks.append(_assemble(group, data, valid, stats))
    return blocks


def _assemble(
    group: GroupSpec, data: Mapping[str, object], valid: BoolArray, stats: FloatArray | None
) -> Float64Array:
    """One group's block from its data and the (..., S, 5) statistics of its series."""
    parts: list[FloatArray] = []
    j = 0
    for f in group.features:
        item = data[f.name]
        if f.kind == "series":
            assert stats is not None
            parts.append(stats[..., j, :])
            j += 1
        elif f.kind == "onehot":
            code = np.asarray(item)
            parts.append((code[..., None] == np.arange(len(f.categories))).astype(np.float64))
        else:
            value = np.asarray(item, dtype=np.float64)
            if value.shape != valid.shape:
                value = np.broadcast_to(value, valid.shape)
            parts.append(value[..., None])
    block = np.concatenate(parts, axis=-1) if parts else np.zeros(valid.shape + (0,))
    block = np.where(valid[..., None], block, 0.0)
    return np.concatenate([block, valid[..., None].astype(np.float64)], axis=-1)


def _stack_series(arrays: list, dtype: type) -> np.ndarray:
    """Stack (..., T) series along a new axis -2, broadcasting only when their shapes differ."""
    arrays = [np.asarray(a, dtype=dtype) for a in arrays]
    if any(a.shape != arrays[0].shape for a in arrays):
        arrays = list(np.broadcast_arrays(*arrays))
    return np.stack(arrays, axis=-2)


def schema_markdown(schema: VectorSchema) -> str:
    """The schema as a Markdown table: index, group, feature, statistic, kind and unit of every column."""
    lines = ["| # | group | feature | statistic | kind | unit |", "|---:|---|---|---|---|---|"]
    for i, c in enumerate(schema.columns):
        lines.append(f"| {i} | {c.group} | {c.feature} | {c.statistic} | {c.kind} | {c.unit} |")
    return "\n".join(lines)
