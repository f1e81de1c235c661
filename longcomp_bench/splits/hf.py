"""A split's agents as a Hugging Face ``datasets.Dataset``: labels, history, and optionally future and map.

One row per agent of the split, in manifest order. Every row holds the manifest columns
(``docs/splits.md``) and, when a scenario database is given, the agent's own data, all in the
dataset's global frame (x, y in metres):

============================  ========================================  =================================
column                        shape, type                               what
============================  ========================================  =================================
``history_xy``                (11, 2) float32                           positions at steps current-10..current
``history_velocity``          (11, 2) float32                           velocity in m/s
``history_heading``           (11,) float32                             yaw in radians
``history_valid``             (11,) bool                                step observed (values are 0 where not)
``future_xy``                 (80, 2) float32, with ``future=True``     steps current+1..current+80
``future_valid``              (80,) bool, with ``future=True``
``map_polylines``             list of (P_i, 2) float32, with ``map``    map polylines near the agent
``map_polyline_type``         list of str, with ``map``                 ScenarioNet type of each
============================  ========================================  =================================

History slots before the scenario's first step, and future slots past its last, are invalid. The
map is every lane centre line, road line, road edge, crosswalk / speed bump / driveway outline
(closed) and stop sign (one point) of the scenario, cut to its points within ``map_radius_m`` of
the agent's current position: a polyline that leaves the circle and comes back gives two pieces,
in source order (lanes, road lines, road edges, stop signs, crosswalks, speed bumps, driveways).

With ``out`` the rows are written batch by batch to an Arrow file and the dataset memory-maps
it, so a split of any size is converted in bounded memory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import pyarrow as pa

from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.io.scenario import WOMD_FUTURE_STEPS, WOMD_HISTORY_STEPS, Scenario
from longcomp_bench.progress import progress_bar
from longcomp_bench.typing import Float32Array, Int64Array

if TYPE_CHECKING:
    import datasets

HF_HISTORY_STEPS: Final = WOMD_HISTORY_STEPS  # 11: current-10 .. current
HF_FUTURE_STEPS: Final = WOMD_FUTURE_STEPS  # 80: current+1 .. current+80
DEFAULT_MAP_RADIUS_M: Final = 50.0  # map kept around the agent's current position, metres
STOP_SIGN_TYPE: Final = "STOP_SIGN"
_SCENARIOS_PER_BATCH: Final = 64


def _xy_list(points: np.ndarray, inner: int) -> pa.Array:
    """(N, inner, 2) or (N, inner) floats/bools -> fixed-size list arrays of ``inner`` items."""
    flat = pa.array(np.ascontiguousarray(points).reshape(-1))
    if points.ndim == 3:
        flat = pa.FixedSizeListArray.from_arrays(flat, 2)
    return pa.FixedSizeListArray.from_arrays(flat, inner)


def _track_rows(scenario: Scenario, track_ids: Int64Array) -> Int64Array:
    ids = scenario.tracks.int_ids()
    order = np.argsort(ids, kind="stable")
    pos = np.minimum(np.searchsorted(ids[order], track_ids), max(len(ids) - 1, 0))
    found = (ids[order][pos] == track_ids) if len(ids) else np.zeros(len(track_ids), dtype=bool)
    if not found.all():
        raise ManifestError(
            f"scenario {scenario.scenario_id}: agents of the split are not tracks of it, e.g. track ids "
            f"{np.asarray(track_ids)[~found][:5].tolist()}"
        )
    return order[pos]


def _window(scenario: Scenario, rows: Int64Array, first: int, steps: int) -> dict[str, np.ndarray]:
    """Positions, velocities, headings and validity of ``rows`` at scenario steps first..first+steps-1."""
    tracks = scenario.tracks
    step = np.arange(first, first + steps)
    inside = (step >= 0) & (step < scenario.num_steps)
    clipped = np.clip(step, 0, scenario.num_steps - 1)
    valid = tracks.valid[rows][:, clipped] & inside[None, :]
    xy = np.where(valid[..., None], tracks.position[rows][:, clipped, :2], 0.0).astype(np.float32)
    velocity = np.where(valid[..., None], tracks.velocity[rows][:, clipped, :2], 0.0).astype(np.float32)
    heading = np.where(valid, tracks.heading[rows][:, clipped], 0.0).astype(np.float32)
    return {"xy": xy, "velocity": velocity, "heading": heading, "valid": valid}


def map_points(scenario: Scenario) -> tuple[Float32Array, Int64Array, list[str]]:
    """Every map polyline of a scenario flattened: points (P, 2), polyline of each point (P,), types.

    Outlines are closed (their first point repeated at the end); a stop sign is one point.
    """
    features = scenario.map
    pieces: list[np.ndarray] = []
    types: list[str] = []
    for lane in features.lanes:
        pieces.append(lane.polyline[:, :2])
        types.append(lane.lane_type)
    for line in (*features.road_lines, *features.road_edges):
        pieces.append(line.polyline[:, :2])
        types.append(line.kind)
    for sign in features.stop_signs:
        pieces.append(np.asarray(sign.position, dtype=np.float64)[None, :2])
        types.append(STOP_SIGN_TYPE)
    for polygon in (*features.crosswalks, *features.speed_bumps, *features.driveways):
        outline = polygon.polygon[:, :2]
        pieces.append(np.concatenate([outline, outline[:1]]) if len(outline) else outline)
        types.append(polygon.kind)
    if not pieces:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.int64), []
    sizes = np.array([len(p) for p in pieces])
    points = np.concatenate(pieces).astype(np.float32)
    return points, np.repeat(np.arange(len(pieces)), sizes), types


def _nearby_map(
    points: Float32Array, polyline: Int64Array, types: list[str], centers: np.ndarray, radius: float
) -> tuple[pa.Array, pa.Array]:
    """Per agent, the map points within ``radius`` of its centre, cut into runs of one polyline.

    Vectorized over agents and points: a run breaks where the agent, the polyline or the
    inside/outside state changes.
    """
    n = len(centers)
    if len(points):
        d2 = ((points[None, :, :] - centers[:, None, :].astype(np.float32)) ** 2).sum(-1)
        inside = (d2 <= np.float32(radius) ** 2).reshape(-1)  # agent-major
    else:
        inside = np.zeros(0, dtype=bool)
    agent = np.repeat(np.arange(n), len(points))
    line = np.tile(polyline, n)
    kept = np.flatnonzero(inside)
    kept_points = np.tile(points, (n, 1))[kept] if len(kept) else np.zeros((0, 2), np.float32)
    new_run = np.ones(len(kept), dtype=bool)
    if len(kept) > 1:
        new_run[1:] = (
            (np.diff(kept) != 1) | (line[kept][1:] != line[kept][:-1]) | (agent[kept][1:] != agent[kept][:-1])
        )
    run_starts = np.flatnonzero(new_run)
    run_offsets = np.r_[run_starts, len(kept)].astype(np.int32)
    run_agent = agent[kept][run_starts]
    agent_offsets = np.searchsorted(run_agent, np.arange(n + 1)).astype(np.int32)
    xy = pa.FixedSizeListArray.from_arrays(pa.array(kept_points.reshape(-1)), 2)
    runs = pa.ListArray.from_arrays(pa.array(run_offsets), xy)
    polylines = pa.ListArray.from_arrays(pa.array(agent_offsets), runs)
    type_names = (
        np.asarray(types, dtype=object)[line[kept][run_starts]] if len(run_starts) else np.zeros(0, object)
    )
    run_types = pa.ListArray.from_arrays(pa.array(agent_offsets), pa.array(type_names.tolist(), pa.string()))
    return polylines, run_types


def agent_columns(
    scenario: Scenario, track_ids: Int64Array, *, future: bool, map_radius_m: float | None
) -> dict[str, pa.Array]:
    """The data columns of ``track_ids`` (int64 identities) of one scenario, as Arrow arrays."""
    rows = _track_rows(scenario, np.asarray(track_ids, dtype=np.int64))
    now = scenario.current_time_index
    history = _window(scenario, rows, now - HF_HISTORY_STEPS + 1, HF_HISTORY_STEPS)
    out = {
        "history_xy": _xy_list(history["xy"], HF_HISTORY_STEPS),
        "history_velocity": _xy_list(history["velocity"], HF_HISTORY_STEPS),
        "history_heading": _xy_list(history["heading"], HF_HISTORY_STEPS),
        "history_valid": _xy_list(history["valid"], HF_HISTORY_STEPS),
    }
    if future:
        ahead = _window(scenario, rows, now + 1, HF_FUTURE_STEPS)
        out["future_xy"] = _xy_list(ahead["xy"], HF_FUTURE_STEPS)
        out["future_valid"] = _xy_list(ahead["valid"], HF_FUTURE_STEPS)
    if map_radius_m is not None:
        points, polyline, types = map_points(scenario)
        centers = np.asarray(scenario.tracks.position[rows, now, :2], dtype=np.float64)
        out["map_polylines"], out["map_polyline_type"] = _nearby_map(
            points, polyline, types, centers, map_radius_m
        )
    return out


def split_table_batches(
    manifest: pa.Table,
    database: Any,
    *,
    future: bool = False,
    map_radius_m: float | None = None,
    progress: bool = False,
) -> Any:
    """Yield ``pa.RecordBatch`` of the manifest rows with their agents' data, a few scenarios at a time.

    Args:
        manifest: the split's rows, sorted by scenario (as ``load_split`` gives them).
        database: ``get(scenario_id) -> Scenario`` (a checked ``ScenarioDatabase``).
        future: add ``future_xy`` and ``future_valid``.
        map_radius_m: add the map within this radius; None for no map.
        progress: progress bar on stderr.
    """
    if map_radius_m is not None and not map_radius_m > 0:
        raise ConfigError(f"map_radius_m must be positive, got {map_radius_m}")
    sids = manifest.column("scenario_id").to_numpy(zero_copy_only=False).astype(str)
    tids = manifest.column("track_id").to_numpy().astype(np.int64)
    starts = np.flatnonzero(np.r_[True, sids[1:] != sids[:-1]]) if len(sids) else np.zeros(0, dtype=np.int64)
    if len(np.unique(sids[starts])) != len(starts):
        raise ManifestError("manifest rows are not grouped by scenario; sort them by scenario_id first")
    bounds = np.r_[starts, len(sids)]
    with progress_bar(enabled=progress, total=len(starts), desc="to_hf", unit="scenario", leave=False) as bar:
        for first in range(0, len(starts), _SCENARIOS_PER_BATCH):
            pieces: list[dict[str, pa.Array]] = []
            last = min(first + _SCENARIOS_PER_BATCH, len(starts))
            for k in range(first, last):
                lo, hi = int(bounds[k]), int(bounds[k + 1])
                pieces.append(
                    agent_columns(
                        database.get(str(sids[lo])), tids[lo:hi], future=future, map_radius_m=map_radius_m
                    )
                )
                bar.update(1)
            lo, hi = int(bounds[first]), int(bounds[last])
            columns = {
                name: manifest.column(name).slice(lo, hi - lo).combine_chunks()
                for name in manifest.column_names
            }
            for name in pieces[0]:
                columns[name] = pa.concat_arrays([p[name] for p in pieces])
            yield pa.RecordBatch.from_pydict(columns)


def empty_schema(manifest: pa.Table, *, future: bool, map_radius_m: float | None) -> pa.Schema:
    """The schema of the batches ``split_table_batches`` yields, for a split without agents."""
    point = pa.list_(pa.float32(), 2)
    fields = list(manifest.schema)
    fields += [
        pa.field("history_xy", pa.list_(point, HF_HISTORY_STEPS)),
        pa.field("history_velocity", pa.list_(point, HF_HISTORY_STEPS)),
        pa.field("history_heading", pa.list_(pa.float32(), HF_HISTORY_STEPS)),
        pa.field("history_valid", pa.list_(pa.bool_(), HF_HISTORY_STEPS)),
    ]
    if future:
        fields += [
            pa.field("future_xy", pa.list_(point, HF_FUTURE_STEPS)),
            pa.field("future_valid", pa.list_(pa.bool_(), HF_FUTURE_STEPS)),
        ]
    if map_radius_m is not None:
        fields += [
            pa.field("map_polylines", pa.list_(pa.list_(point))),
            pa.field("map_polyline_type", pa.list_(pa.string())),
        ]
    return pa.schema(fields)


def to_hf_dataset(
    manifest: pa.Table,
    database: Any,
    info: datasets.DatasetInfo,
    *,
    future: bool = False,
    map_radius_m: float | None = None,
    out: str | os.PathLike[str] | None = None,
    progress: bool = False,
) -> datasets.Dataset:
    """The rows of ``split_table_batches`` as a ``datasets.Dataset``, in memory or memory-mapped from ``out``."""
    import datasets
    from datasets.table import InMemoryTable

    batches = split_table_batches(
        manifest, database, future=future, map_radius_m=map_radius_m, progress=progress
    )
    if out is None:
        collected = list(batches)
        table = (
            pa.Table.from_batches(collected)
            if collected
            else empty_schema(manifest, future=future, map_radius_m=map_radius_m).empty_table()
        )
        return datasets.Dataset(InMemoryTable(table), info=info)
    target = Path(out)
    with atomic_path(target) as tmp:
        writer = None
        try:
            for batch in batches:
                if writer is None:
                    writer = pa.ipc.new_stream(str(tmp), batch.schema)
                writer.write_batch(batch)
            if writer is None:
                writer = pa.ipc.new_stream(
                    str(tmp), empty_schema(manifest, future=future, map_radius_m=map_radius_m)
                )
        finally:
            if writer is not None:
                writer.close()
    return datasets.Dataset.from_file(str(target), info=info)
