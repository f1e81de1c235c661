"""Agent-centric inputs for learned models: a sharded, memory-mapped cache and the torch ``Dataset`` over it.

Every sample is one focal agent, in its final frame (origin at its position at the current step,
x along its heading then):

* agents ``(1 + max_neighbors, T_HIST, AGENT_FEATURE_DIM)``: the focal agent first, then up to 64
  neighbours nearest to it (by their last valid history position). Per step: position (2),
  velocity (2), acceleration (2), heading sin/cos (2), size (3), type one-hot (4), timestep
  one-hot (11) and a valid bit; all zero at invalid steps.
* map ``(max_polylines, points_per_polyline)``: the 512 polyline pieces of 20 points whose centre is
  nearest to a point 30 m ahead of the focal agent (MTR's map centre offset), as points (2) plus a
  type index; ``map_point_features`` adds direction (2), type one-hot (20) and the valid bit.
* targets: the 80-step future positions and velocities in the focal frame, their valid mask, the
  2/4/6 s Kalman difficulty (-1 where undefined) and the context latents ``[z_e', z_s']`` (32).

The cache keeps each scenario's tracks and map pieces once and, per sample, only indices into
them, so a split costs a few kilobytes per agent on disk and nothing in memory: each shard folder
holds plain ``.npy`` arrays opened with ``mmap_mode="r"`` and a ``done.json`` marker, and
``cache.json`` lists the shards. Building is resumable and deterministic (same inputs, same
bytes, whatever the worker count): a shard's marker pins it to its agents, their Kalman values
and latents, the config, and the content of its scenarios (their files, hashed in the worker,
for a database folder; the arrays the cache reads, for scenarios in memory), so a rerun reuses a
shard only when all of that is unchanged and rebuilds it, with a note on stderr, otherwise.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
from torch.utils.data import Dataset

from longcomp_bench.baselines.common import (
    AGENT_TYPES,
    DT,
    T_HIST,
    ScenarioSource,
    agent_type_index,
    as_source,
    focal_type_index,
    get_scenario,
    group_keys,
    last_valid_index,
    time_windows,
    to_local,
    track_rows,
)
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.core.shards import Fingerprint, run_shard
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.io.database import require_scenarios
from longcomp_bench.io.scenario import LANE_TYPES, ROAD_EDGE_TYPES, ROAD_LINE_TYPES, Scenario
from longcomp_bench.parallel import Executor, SequentialExecutor
from longcomp_bench.typing import BoolArray, Float32Array, Float64Array, FloatArray, Int64Array, StrArray

CACHE_FORMAT: Final = "longcomp-agent-centric/1"
LATENT_DIM: Final = 32  # [z_e' (16), z_s' (16)]
NUM_KALMAN: Final = 3  # 2, 4 and 6 s
MAP_TYPES: Final = (
    *LANE_TYPES,
    "ROAD_LINE_UNKNOWN",
    *ROAD_LINE_TYPES[1:],
    "ROAD_EDGE_UNKNOWN",
    *ROAD_EDGE_TYPES[1:],
    "STOP_SIGN",
    "CROSSWALK",
    "SPEED_BUMP",
    "DRIVEWAY",
)  # 20 categories of map pieces, the order of the one-hot
AGENT_FEATURE_DIM: Final = 2 + 2 + 2 + 2 + 3 + len(AGENT_TYPES) + T_HIST + 1  # 27
# Channel ranges of the agent and map point features (the layouts of ``agent_features`` and
# ``map_point_features``), for the model's input scaling and its kinematic score prior.
AGENT_POSITION: Final = slice(0, 2)  # metres, focal frame
AGENT_VELOCITY: Final = slice(2, 4)  # m/s
AGENT_ACCELERATION: Final = slice(4, 6)  # m/s^2
AGENT_SIZE: Final = slice(8, 11)  # length, width, height in metres
MAP_POSITION: Final = slice(0, 2)  # metres, focal frame
MAP_FEATURE_DIM: Final = 2 + 2 + len(MAP_TYPES) + 1  # 25
_MAP_TYPE_INDEX: Final = {name: i for i, name in enumerate(MAP_TYPES)}


@dataclass(frozen=True)
class AgentCentricConfig(ConfigBase):
    """How samples are cut out of scenarios (defaults from MTR; ``docs/baselines.md``, "Agent-centric data").

    Attributes:
        max_neighbors: neighbouring agents kept besides the focal one.
        max_polylines: map pieces kept per sample.
        points_per_polyline: points per map piece.
        point_spacing_m: map polylines are resampled at this arc-length spacing (metres) before
            being cut into pieces, so pieces have the same length whatever the source density.
        map_center_offset_m: (x, y) in the focal frame, metres, of the point the nearest pieces
            are chosen around (MTR looks 30 m ahead).
        scenarios_per_shard: scenarios per cache shard (the unit of resumption and parallelism).
    """

    max_neighbors: int = 64
    max_polylines: int = 512
    points_per_polyline: int = 20
    point_spacing_m: float = 0.5
    map_center_offset_m: tuple[float, float] = (30.0, 0.0)
    scenarios_per_shard: int = 64

    def __post_init__(self) -> None:
        if self.max_neighbors < 0 or self.max_polylines < 1 or self.points_per_polyline < 2:
            raise ConfigError(f"invalid AgentCentricConfig {self}")
        if self.point_spacing_m <= 0 or self.scenarios_per_shard < 1:
            raise ConfigError(f"invalid AgentCentricConfig {self}")

    @property
    def num_agents(self) -> int:
        """Agents per sample: the focal agent and its ``max_neighbors`` neighbours."""
        return 1 + self.max_neighbors


# --------------------------------------------------------------------------------------------
# Map pieces
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MapPieces:
    """A scenario's map cut into fixed-length pieces (global frame).

    Attributes:
        points: (S, P, 2) float64 points in metres; zero where invalid.
        valid: (S, P) validity of each point.
        type_index: (S,) index into ``MAP_TYPES``.
        center: (S, 2) mean of the valid points, metres.
    """

    points: Float64Array
    valid: BoolArray
    type_index: Int64Array
    center: Float64Array

    def __len__(self) -> int:
        return int(self.type_index.shape[0])


def _map_polylines(scenario: Scenario) -> tuple[list[np.ndarray], list[int]]:
    """Every map feature as a (M, 2) polyline with its ``MAP_TYPES`` index, in source order."""
    lines: list[np.ndarray] = []
    types: list[int] = []
    for lane in scenario.map.lanes:
        lines.append(lane.polyline[:, :2])
        types.append(_MAP_TYPE_INDEX.get(lane.lane_type, _MAP_TYPE_INDEX["LANE_UNKNOWN"]))
    for line in scenario.map.road_lines:
        lines.append(line.polyline[:, :2])
        types.append(_MAP_TYPE_INDEX.get(line.kind, _MAP_TYPE_INDEX["ROAD_LINE_UNKNOWN"]))
    for edge in scenario.map.road_edges:
        lines.append(edge.polyline[:, :2])
        types.append(_MAP_TYPE_INDEX.get(edge.kind, _MAP_TYPE_INDEX["ROAD_EDGE_UNKNOWN"]))
    for sign in scenario.map.stop_signs:
        lines.append(np.asarray(sign.position, np.float64).reshape(1, -1)[:, :2])
        types.append(_MAP_TYPE_INDEX["STOP_SIGN"])
    for kind, polygons in (
        ("CROSSWALK", scenario.map.crosswalks),
        ("SPEED_BUMP", scenario.map.speed_bumps),
        ("DRIVEWAY", scenario.map.driveways),
    ):
        for polygon in polygons:
            outline = polygon.polygon[:, :2]
            lines.append(np.concatenate([outline, outline[:1]], axis=0))  # closed outline
            types.append(_MAP_TYPE_INDEX[kind])
    return lines, types


def map_pieces(scenario: Scenario, config: AgentCentricConfig = AgentCentricConfig()) -> MapPieces:
    """Resample every map polyline at ``point_spacing_m`` and cut it into pieces of ``points_per_polyline``.

    All features are resampled at once: their points are laid on one arc-length axis (with a gap of
    1 m between features so that no sample falls between two of them) and interpolated together.

    Returns:
        The scenario's map pieces in the global frame, features in source order.
    """
    lines, types = _map_polylines(scenario)
    p = config.points_per_polyline
    lines_ok = [(ln[np.isfinite(ln).all(axis=1)], t) for ln, t in zip(lines, types)]
    lines_ok = [(ln, t) for ln, t in lines_ok if len(ln)]
    if not lines_ok:
        return MapPieces(np.zeros((0, p, 2)), np.zeros((0, p), bool), np.zeros(0, np.int64), np.zeros((0, 2)))
    points = np.concatenate([ln for ln, _ in lines_ok]).astype(np.float64)
    sizes = np.array([len(ln) for ln, _ in lines_ok])
    feature = np.repeat(np.arange(len(sizes)), sizes)
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    step = np.zeros(len(points))
    step[1:] = np.hypot(*(points[1:] - points[:-1]).T)
    step[first] = 0.0
    arc = np.cumsum(step)  # arc length from the start of the whole concatenation
    length = arc[first + sizes - 1] - arc[first]
    offset = np.zeros(len(sizes))
    offset[1:] = np.cumsum(length + 1.0)[:-1]  # each feature starts 1 m after the previous one ends
    axis = arc - arc[first][feature] + offset[feature]
    n_samples = np.floor(length / config.point_spacing_m + 1e-9).astype(np.int64) + 1
    sample_feature = np.repeat(np.arange(len(sizes)), n_samples)
    sample_rank = np.arange(n_samples.sum()) - np.repeat(np.cumsum(n_samples) - n_samples, n_samples)
    target = offset[sample_feature] + sample_rank * config.point_spacing_m
    # The last point at or before each target lies in the target's own feature (features are 1 m apart).
    lo = np.searchsorted(axis, target, side="right") - 1
    hi = np.minimum(lo + 1, len(axis) - 1)
    hi = np.where(feature[hi] == sample_feature, hi, lo)
    span = axis[hi] - axis[lo]
    frac = np.where(span > 1e-9, (target - axis[lo]) / np.where(span > 1e-9, span, 1.0), 0.0)
    sampled = points[lo] + np.clip(frac, 0.0, 1.0)[:, None] * (points[hi] - points[lo])

    pieces_per_feature = -(-n_samples // p)
    piece_of_sample = (
        np.repeat(np.cumsum(pieces_per_feature) - pieces_per_feature, n_samples) + sample_rank // p
    )
    slot = sample_rank % p
    n_pieces = int(pieces_per_feature.sum())
    out = np.zeros((n_pieces, p, 2))
    valid = np.zeros((n_pieces, p), dtype=bool)
    out[piece_of_sample, slot] = sampled
    valid[piece_of_sample, slot] = True
    type_index = np.repeat(np.array([t for _, t in lines_ok], np.int64), pieces_per_feature)
    center = out.sum(axis=1) / valid.sum(axis=1, keepdims=True)
    return MapPieces(out, valid, type_index, center)


# --------------------------------------------------------------------------------------------
# One scenario -> samples
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScenarioSamples:
    """The compact cache record of one scenario's focal agents.

    Track and piece arrays hold only what some sample refers to; sample indices point into them.
    Coordinates are relative to ``origin`` (float32 keeps centimetre precision there).
    """

    origin: Float64Array  # (2,)
    track_xy: Float32Array  # (A, T_HIST, 2)
    track_velocity: Float32Array  # (A, T_HIST, 2)
    track_heading: Float32Array  # (A, T_HIST)
    track_size: Float32Array  # (A, T_HIST, 3)
    track_type: np.ndarray  # (A,) int8 index into AGENT_TYPES
    track_valid: BoolArray  # (A, T_HIST)
    piece_xy: Float32Array  # (S, P, 2)
    piece_valid: BoolArray  # (S, P)
    piece_type: np.ndarray  # (S,) int8 index into MAP_TYPES
    focal_track: np.ndarray  # (F,) int32 rows of the track arrays
    neighbors: np.ndarray  # (F, max_neighbors) int32 rows, -1 padding
    pieces: np.ndarray  # (F, max_polylines) int32 rows of the piece arrays, -1 padding
    pose: Float64Array  # (F, 3) global x, y (metres), heading (radians) of the focal frames
    future_xy: Float32Array  # (F, T_FUT, 2) focal frame, metres
    future_velocity: Float32Array  # (F, T_FUT, 2) focal frame, m/s
    future_valid: BoolArray  # (F, T_FUT)
    focal_type: np.ndarray  # (F,) int8 index into FOCAL_TYPES
    scenario_id: StrArray  # (F,)
    track_id: Int64Array  # (F,)


def scenario_samples(
    scenario: Scenario, track_ids: Int64Array, config: AgentCentricConfig = AgentCentricConfig()
) -> ScenarioSamples:
    """Cut the samples of the focal tracks ``track_ids`` (F,) out of one scenario, vectorized over them.

    Raises:
        ManifestError: a focal track is absent or has no valid history step.
    """
    track_ids = np.asarray(track_ids, dtype=np.int64)
    tracks = scenario.tracks
    focal_rows = track_rows(scenario, track_ids)
    h_steps, h_inside, f_steps, f_inside = time_windows(scenario)
    valid = tracks.valid[:, h_steps] & h_inside[None, :]  # (A, T_HIST)
    xy = tracks.position[:, h_steps, :2].astype(np.float64)
    last = last_valid_index(valid)
    no_history = last[focal_rows] < 0
    if np.any(no_history):
        bad = int(track_ids[np.flatnonzero(no_history)[0]])
        raise ManifestError(
            f"focal track {bad} of scenario {scenario.scenario_id!r} has no valid history step"
        )
    rows_all = np.arange(tracks.num_tracks)
    last_xy = xy[rows_all, np.maximum(last, 0)]  # (A, 2)
    f_last = last[focal_rows]
    pose = np.concatenate(
        [last_xy[focal_rows], tracks.heading[focal_rows, h_steps[f_last]][:, None].astype(np.float64)], axis=1
    )
    pose[:, 2] = np.nan_to_num(pose[:, 2])

    # Neighbours: the nearest other tracks with a valid history step, by their last valid position.
    dist = np.hypot(*(last_xy[None, :, :] - pose[:, None, :2]).transpose(2, 0, 1))  # (F, A)
    dist = np.where((last >= 0)[None, :], dist, np.inf)
    dist[np.arange(len(focal_rows)), focal_rows] = np.inf
    order = np.argsort(dist, axis=1, kind="stable")[:, : config.max_neighbors]
    chosen = np.take_along_axis(dist, order, axis=1)
    neighbors = np.where(np.isfinite(chosen), order, -1)
    if neighbors.shape[1] < config.max_neighbors:
        neighbors = np.pad(
            neighbors, ((0, 0), (0, config.max_neighbors - neighbors.shape[1])), constant_values=-1
        )

    # Map: pieces nearest to the point ahead of each focal agent.
    pieces_all = map_pieces(scenario, config)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    ox, oy = config.map_center_offset_m
    map_center = pose[:, :2] + np.stack([c * ox - s * oy, s * ox + c * oy], axis=1)
    if len(pieces_all):
        pdist = np.hypot(*(pieces_all.center[None, :, :] - map_center[:, None, :]).transpose(2, 0, 1))
        porder = np.argsort(pdist, axis=1, kind="stable")[:, : config.max_polylines]
    else:
        porder = np.zeros((len(focal_rows), 0), dtype=np.int64)
    piece_sel = np.pad(porder, ((0, 0), (0, config.max_polylines - porder.shape[1])), constant_values=-1)

    # Keep only referenced tracks and pieces, and renumber the references.
    used_tracks = np.unique(np.concatenate([focal_rows, neighbors[neighbors >= 0]]))
    track_map = np.full(tracks.num_tracks, -1, dtype=np.int64)
    track_map[used_tracks] = np.arange(len(used_tracks))
    used_pieces = np.unique(piece_sel[piece_sel >= 0])
    piece_map = np.full(len(pieces_all), -1, dtype=np.int64)
    piece_map[used_pieces] = np.arange(len(used_pieces))
    origin = pose[0, :2].copy()

    future_xy = tracks.position[focal_rows][:, f_steps, :2].astype(np.float64)
    future_valid = tracks.valid[focal_rows][:, f_steps] & f_inside[None, :]
    future_local = to_local(future_xy, pose[:, :2], pose[:, 2])
    future_vel = to_local(
        tracks.velocity[focal_rows][:, f_steps, :2].astype(np.float64),
        np.zeros((len(focal_rows), 2)),
        pose[:, 2],
    )
    future_local = np.where(future_valid[..., None], future_local, 0.0)
    future_vel = np.where(future_valid[..., None] & np.isfinite(future_vel), future_vel, 0.0)

    u = used_tracks
    t_valid = valid[u]
    size = tracks.size[u][:, h_steps].astype(np.float64)
    return ScenarioSamples(
        origin=origin,
        track_xy=np.where(t_valid[..., None], xy[u] - origin, 0.0).astype(np.float32),
        track_velocity=np.where(
            t_valid[..., None], np.nan_to_num(tracks.velocity[u][:, h_steps, :2]), 0.0
        ).astype(np.float32),
        track_heading=np.where(t_valid, np.nan_to_num(tracks.heading[u][:, h_steps]), 0.0).astype(np.float32),
        track_size=np.where(t_valid[..., None], np.nan_to_num(size), 0.0).astype(np.float32),
        track_type=agent_type_index(tracks.object_types[u]).astype(np.int8),
        track_valid=t_valid,
        piece_xy=(pieces_all.points[used_pieces] - origin).astype(np.float32)
        * pieces_all.valid[used_pieces][..., None],
        piece_valid=pieces_all.valid[used_pieces],
        piece_type=pieces_all.type_index[used_pieces].astype(np.int8),
        focal_track=track_map[focal_rows].astype(np.int32),
        neighbors=np.where(neighbors >= 0, track_map[np.maximum(neighbors, 0)], -1).astype(np.int32),
        pieces=np.where(piece_sel >= 0, piece_map[np.maximum(piece_sel, 0)], -1).astype(np.int32),
        pose=pose,
        future_xy=future_local.astype(np.float32),
        future_velocity=future_vel.astype(np.float32),
        future_valid=future_valid,
        focal_type=focal_type_index(tracks.object_types[focal_rows]).astype(np.int8),
        scenario_id=np.full(len(focal_rows), scenario.scenario_id),
        track_id=track_ids,
    )


def focal_windows(
    scenario: Scenario, track_ids: Int64Array
) -> tuple[Float64Array, BoolArray, Float64Array, BoolArray]:
    """History and future positions (global frame) of focal tracks, for the Kalman difficulty.

    Returns:
        history (F, T_HIST, 2), history_valid (F, T_HIST), future (F, T_FUT, 2), future_valid (F, T_FUT).
    """
    rows = track_rows(scenario, np.asarray(track_ids, np.int64))
    h_steps, h_inside, f_steps, f_inside = time_windows(scenario)
    tracks = scenario.tracks
    return (
        tracks.position[rows][:, h_steps, :2],
        tracks.valid[rows][:, h_steps] & h_inside[None, :],
        tracks.position[rows][:, f_steps, :2],
        tracks.valid[rows][:, f_steps] & f_inside[None, :],
    )


# --------------------------------------------------------------------------------------------
# The cache on disk
# --------------------------------------------------------------------------------------------

# Per-scenario arrays are concatenated per shard; sample arrays index into the concatenation.
_TRACK_FIELDS: Final = (
    "track_xy",
    "track_velocity",
    "track_heading",
    "track_size",
    "track_type",
    "track_valid",
)
_PIECE_FIELDS: Final = ("piece_xy", "piece_valid", "piece_type")
_SAMPLE_FIELDS: Final = (
    "focal_track",
    "neighbors",
    "pieces",
    "pose",
    "future_xy",
    "future_velocity",
    "future_valid",
    "focal_type",
    "scenario_id",
    "track_id",
    "kalman",
    "latent",
    "scenario_index",
)


@dataclass(frozen=True)
class _ShardJob:
    index: int
    out_dir: str
    source: Any  # a database path or a ScenarioSource (pickled to workers)
    scenario_ids: tuple[str, ...]
    track_ids: tuple[np.ndarray, ...]
    kalman: tuple[np.ndarray | None, ...]
    latent: tuple[np.ndarray, ...]
    config: AgentCentricConfig
    fingerprint: str


@functools.lru_cache(maxsize=4)
def _open_database(path: str) -> ScenarioSource:
    from longcomp_bench.io.database import read_database

    return read_database(path)


def _resolve_source(source: Any) -> ScenarioSource:
    if isinstance(source, (str, os.PathLike)):
        return _open_database(os.fspath(source))
    return source


def _kalman_for(scenario: Scenario, track_ids: Int64Array) -> Float64Array:
    from longcomp_bench.features.difficulty import kalman_difficulty

    history, history_valid, future, future_valid = focal_windows(scenario, track_ids)
    return np.asarray(kalman_difficulty(history, history_valid, future, future_valid), dtype=np.float64)


def shard_name(index: int) -> str:
    """File name of the cache's shard ``index``."""
    return f"shard-{index:05d}"


def _content_fingerprint(job: _ShardJob, source: ScenarioSource) -> tuple[str, list[Scenario] | None]:
    """The job's fingerprint extended with the content of its scenarios.

    Scenarios of a database are pinned by their files (streamed); other sources by the arrays the
    cache reads (tracks, map polylines), so those scenarios are loaded here (and returned).
    """
    fp = Fingerprint("agent-centric-shard", CACHE_FORMAT, job.config.to_dict()).add_text(
        "job", job.fingerprint
    )
    path_of = getattr(source, "path_of", None)
    if path_of is not None:
        return fp.add_files(path_of(sid) for sid in job.scenario_ids).hexdigest(), None
    scenarios = [source.get(sid) for sid in job.scenario_ids]
    for scenario in scenarios:
        tracks = scenario.tracks
        fp.add_json("scenario", [scenario.scenario_id, scenario.current_time_index, scenario.num_steps])
        for name, array in (
            ("ids", tracks.int_ids()),
            ("types", np.asarray(tracks.object_types).astype(str)),
            ("position", tracks.position),
            ("velocity", tracks.velocity),
            ("heading", tracks.heading),
            ("size", tracks.size),
            ("valid", tracks.valid),
        ):
            fp.add_array(name, np.asarray(array))
        lines, types = _map_polylines(scenario)
        fp.add_array("map_types", np.asarray(types, dtype=np.int64))
        for line in lines:
            fp.add_array("map_line", np.asarray(line, dtype=np.float64))
    return fp.hexdigest(), scenarios


def _build_shard(job: _ShardJob) -> int:
    """Write one shard folder atomically unless built from the same inputs; return its number of samples."""
    target = Path(job.out_dir) / shard_name(job.index)
    source = _resolve_source(job.source)
    # Fingerprinted here, in the worker, so hashing the scenario files parallelizes with the work.
    fingerprint, loaded = _content_fingerprint(job, source)

    def build() -> dict[str, int]:
        scenarios = loaded if loaded is not None else [get_scenario(source, sid) for sid in job.scenario_ids]
        return {"num_samples": _write_shard(job, scenarios, target)}

    outcome = run_shard(target / "done.json", fingerprint, build, outputs=[target], label=str(target))
    return int(outcome.info["num_samples"])


def _write_shard(job: _ShardJob, scenarios: list[Scenario], target: Path) -> int:
    """Compute the samples of a shard's scenarios and write its folder atomically (temporary folder, rename)."""
    records: list[ScenarioSamples] = []
    kalman: list[np.ndarray] = []
    for scenario, tids, kal in zip(scenarios, job.track_ids, job.kalman):
        records.append(scenario_samples(scenario, tids, job.config))
        kalman.append(kal if kal is not None else _kalman_for(scenario, tids))
    arrays: dict[str, np.ndarray] = {}
    track_base = np.cumsum([0] + [len(r.track_type) for r in records])
    piece_base = np.cumsum([0] + [len(r.piece_type) for r in records])
    for name in _TRACK_FIELDS + _PIECE_FIELDS:
        arrays[name] = np.concatenate([getattr(r, name) for r in records])
    arrays["scenario_origin"] = np.stack([r.origin for r in records]).astype(np.float64)
    arrays["focal_track"] = np.concatenate([r.focal_track + track_base[i] for i, r in enumerate(records)])
    arrays["neighbors"] = np.concatenate(
        [np.where(r.neighbors >= 0, r.neighbors + track_base[i], -1) for i, r in enumerate(records)]
    )
    arrays["pieces"] = np.concatenate(
        [np.where(r.pieces >= 0, r.pieces + piece_base[i], -1) for i, r in enumerate(records)]
    )
    for name in ("pose", "future_xy", "future_velocity", "future_valid", "focal_type", "track_id"):
        arrays[name] = np.concatenate([getattr(r, name) for r in records])
    arrays["scenario_id"] = np.concatenate([r.scenario_id for r in records]).astype(str)
    arrays["scenario_index"] = np.concatenate(
        [np.full(len(r.track_id), i, dtype=np.int32) for i, r in enumerate(records)]
    )
    arrays["kalman"] = np.concatenate(kalman).astype(np.float32).reshape(-1, NUM_KALMAN)
    arrays["latent"] = np.concatenate(job.latent).astype(np.float32).reshape(-1, LATENT_DIM)
    arrays["focal_track"] = arrays["focal_track"].astype(np.int32)
    arrays["neighbors"] = arrays["neighbors"].astype(np.int32)
    arrays["pieces"] = arrays["pieces"].astype(np.int32)
    for name in ("track_type", "piece_type", "focal_type"):
        arrays[name] = arrays[name].astype(np.int8)

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        for name, array in arrays.items():
            np.save(tmp / f"{name}.npy", np.ascontiguousarray(array), allow_pickle=False)
        n = int(len(arrays["track_id"]))
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return n


def _fingerprint(
    scenario_ids: StrArray,
    track_ids: Int64Array,
    kalman: np.ndarray | None,
    latent: np.ndarray | None,
    config: AgentCentricConfig,
) -> str:
    digest = hashlib.sha256()
    digest.update(CACHE_FORMAT.encode())
    digest.update(json.dumps(config.to_dict(), sort_keys=True).encode())
    digest.update("\n".join(np.asarray(scenario_ids).astype(str).tolist()).encode())
    digest.update(np.ascontiguousarray(track_ids, dtype=np.int64).tobytes())
    for extra in (kalman, latent):
        digest.update(b"-" if extra is None else np.ascontiguousarray(extra, dtype=np.float64).tobytes())
    return digest.hexdigest()


def build_cache(
    source: ScenarioSource | Sequence[Scenario] | str | os.PathLike[str],
    scenario_ids: StrArray,
    track_ids: Int64Array,
    out_dir: str | os.PathLike[str],
    *,
    config: AgentCentricConfig = AgentCentricConfig(),
    kalman: FloatArray | None = None,
    latent: FloatArray | None = None,
    executor: Executor | None = None,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Build the agent-centric cache of a split's focal agents.

    Samples are stored grouped by scenario (scenarios in order of first appearance, agents in their
    input order within a scenario); ``AgentCentricDataset.scenario_id/track_id`` give that order.

    Args:
        source: the scenario database: a folder path (opened in each worker), a ``ScenarioSource``
            or a sequence of scenarios.
        scenario_ids: (N,) scenario id of each focal agent.
        track_ids: (N,) int64 track identity of each focal agent.
        out_dir: cache folder; finished shards already there are kept (resumable).
        config: sample geometry.
        kalman: (N, 3) Kalman difficulty at 2/4/6 s in metres (-1 undefined), e.g. the manifest's
            ``kalman_2s/4s/6s`` columns; computed from the scenarios when omitted.
        latent: (N, 32) ``[z_e', z_s']`` context latents from contexts refit on the train split;
            zeros (and ``has_latent = False``) when omitted.
        executor: runs the shards (default: sequential with a progress bar).
        metadata: extra JSON-able facts recorded in ``cache.json`` (setting, split, manifest sha).

    Returns:
        ``out_dir``.

    Raises:
        ManifestError: (before any shard is built) the source lacks scenarios of the keys, named.
    """
    scenario_ids = np.asarray(scenario_ids).astype(str)
    track_ids = np.asarray(track_ids, dtype=np.int64)
    n = len(track_ids)
    if len(scenario_ids) != n:
        raise ManifestError(f"{len(scenario_ids)} scenario ids for {n} track ids")
    if kalman is not None:
        kalman = np.asarray(kalman, dtype=np.float64).reshape(n, NUM_KALMAN)
    if latent is not None:
        latent = np.asarray(latent, dtype=np.float32)
        if latent.shape != (n, LATENT_DIM):
            raise ConfigError(f"latents have shape {latent.shape}, expected ({n}, {LATENT_DIM})")
    out = Path(out_dir)
    fingerprint = _fingerprint(scenario_ids, track_ids, kalman, latent, config)
    meta_path = out / "cache.json"
    # No shortcut on cache.json: every shard checks, in its worker, that its scenarios are unchanged.
    if not isinstance(source, (str, os.PathLike)):
        source = as_source(source)
    require_scenarios(_resolve_source(source), scenario_ids, needed_by=f"the {n} agents of cache {out}")
    groups = group_keys(scenario_ids, track_ids)
    zeros_latent = np.zeros((n, LATENT_DIM), dtype=np.float32)
    latent_all = latent if latent is not None else zeros_latent
    jobs = []
    per = config.scenarios_per_shard
    for shard, start in enumerate(range(0, len(groups), per)):
        block = groups[start : start + per]
        jobs.append(
            _ShardJob(
                index=shard,
                out_dir=str(out),
                source=source,
                scenario_ids=tuple(g[0] for g in block),
                track_ids=tuple(g[2] for g in block),
                kalman=tuple(None if kalman is None else kalman[g[1]] for g in block),
                latent=tuple(latent_all[g[1]] for g in block),
                config=config,
                fingerprint=f"{fingerprint}:{shard}",
            )
        )
    executor = executor or SequentialExecutor()
    counts = list(executor.map(_build_shard, jobs, desc=f"cache {out.name}"))
    meta = {
        "format": CACHE_FORMAT,
        "fingerprint": fingerprint,
        "config": config.to_dict(),
        "num_samples": int(sum(counts)),
        "shards": [{"name": shard_name(j.index), "num_samples": c} for j, c in zip(jobs, counts)],
        "has_latent": latent is not None,
        "agent_feature_dim": AGENT_FEATURE_DIM,
        "map_feature_dim": MAP_FEATURE_DIM,
        "map_types": list(MAP_TYPES),
        "agent_types": list(AGENT_TYPES),
        "metadata": metadata or {},
    }
    atomic_write_text(meta_path, json.dumps(meta, indent=1))
    return out


# --------------------------------------------------------------------------------------------
# Reading: features computed at load time, vectorized over a batch
# --------------------------------------------------------------------------------------------


def agent_features(
    xy: FloatArray,
    velocity: FloatArray,
    heading: FloatArray,
    size: FloatArray,
    type_index: np.ndarray,
    valid: BoolArray,
    pose: FloatArray,
) -> Float32Array:
    """Per-step agent features in the focal frames, for a batch at once.

    Args:
        xy: (B, A, T, 2) global positions in metres.
        velocity: (B, A, T, 2) global velocities in m/s.
        heading: (B, A, T) global yaw in radians.
        size: (B, A, T, 3) length, width, height in metres.
        type_index: (B, A) index into ``AGENT_TYPES``.
        valid: (B, A, T) validity.
        pose: (B, 3) focal frames: global x, y (metres) and heading (radians).

    Returns:
        (B, A, T, 27) float32: position, velocity, acceleration (m/s^2), heading sin/cos, size, type
        one-hot, timestep one-hot, valid bit; zero at invalid steps.
    """
    b, a, t = valid.shape
    local_xy = to_local(xy.reshape(b, a * t, 2), pose[:, :2], pose[:, 2]).reshape(b, a, t, 2)
    local_v = to_local(velocity.reshape(b, a * t, 2), np.zeros((b, 2)), pose[:, 2]).reshape(b, a, t, 2)
    accel = np.zeros_like(local_v)
    pair = valid[..., 1:] & valid[..., :-1]
    accel[..., 1:, :] = np.where(pair[..., None], (local_v[..., 1:, :] - local_v[..., :-1, :]) / DT, 0.0)
    rel_heading = heading - pose[:, None, None, 2]
    type_onehot = np.eye(len(AGENT_TYPES), dtype=np.float64)[type_index]  # (B, A, 4)
    time_onehot = np.eye(t, dtype=np.float64)
    features = np.concatenate(
        [
            local_xy,
            local_v,
            accel,
            np.sin(rel_heading)[..., None],
            np.cos(rel_heading)[..., None],
            size,
            np.broadcast_to(type_onehot[:, :, None, :], (b, a, t, len(AGENT_TYPES))),
            np.broadcast_to(time_onehot, (b, a, t, t)),
            np.ones((b, a, t, 1)),
        ],
        axis=-1,
    )
    return np.where(valid[..., None], features, 0.0).astype(np.float32)


def map_point_features(points: torch.Tensor, valid: torch.Tensor, type_index: torch.Tensor) -> torch.Tensor:
    """Per-point map features from the compact cache form (runs on the model's device).

    Args:
        points: (B, S, P, 2) points in the focal frame, metres.
        valid: (B, S, P) validity.
        type_index: (B, S) int64 index into ``MAP_TYPES``.

    Returns:
        (B, S, P, 25): point (2), unit direction to the next point (2; the last valid point repeats
        the previous direction), type one-hot (20), valid bit; zero at invalid points.
    """
    delta = torch.zeros_like(points)
    delta[..., :-1, :] = points[..., 1:, :] - points[..., :-1, :]
    has_next = torch.zeros_like(valid)
    has_next[..., :-1] = valid[..., 1:] & valid[..., :-1]
    prev = torch.zeros_like(delta)
    prev[..., 1:, :] = delta[..., :-1, :]
    has_prev = torch.zeros_like(valid)
    has_prev[..., 1:] = has_next[..., :-1]
    direction = torch.where(
        has_next[..., None], delta, torch.where(has_prev[..., None], prev, torch.zeros_like(delta))
    )
    direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    onehot = torch.nn.functional.one_hot(type_index.clamp_min(0), len(MAP_TYPES)).to(points.dtype)
    onehot = onehot[:, :, None, :].expand(*points.shape[:-1], len(MAP_TYPES))
    features = torch.cat([points, direction, onehot, valid[..., None].to(points.dtype)], dim=-1)
    return features * valid[..., None].to(points.dtype)


class AgentCentricDataset(Dataset):
    """A torch ``Dataset`` over an agent-centric cache; nothing but metadata is held in memory.

    ``dataset[i]`` returns one sample, ``dataset[[i, j, ...]]`` a batch computed at once; use a
    ``DataLoader`` with ``batch_size=None`` over a sampler of index lists for fast batching.
    Each item is a dict of tensors (batched shapes; a single sample drops the leading ``B``):

    * ``agent_features`` (B, A, 11, 27) float32, ``agent_valid`` (B, A, 11) bool,
      ``agent_position`` (B, A, 2) float32 (last valid position), ``agent_mask`` (B, A) bool;
    * ``map_points`` (B, S, 20, 2) float32, ``map_valid`` (B, S, 20) bool, ``map_type`` (B, S)
      int64, ``map_mask`` (B, S) bool;
    * ``focal_type`` (B,) int64, ``future_xy`` / ``future_velocity`` (B, 80, 2) float32,
      ``future_valid`` (B, 80) bool, ``kalman`` (B, 3) float32, ``latent`` (B, 32) float32,
      ``pose`` (B, 3) float64, ``index`` (B,) int64.
    """

    def __init__(self, cache_dir: str | os.PathLike[str]) -> None:
        self.root = Path(cache_dir)
        meta_path = self.root / "cache.json"
        if not meta_path.is_file():
            raise ManifestError(f"{meta_path} not found: build the cache with build_cache first")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text())
        if self.meta.get("format") != CACHE_FORMAT:
            raise ManifestError(
                f"{meta_path} has format {self.meta.get('format')!r}, expected {CACHE_FORMAT!r}"
            )
        self.config = AgentCentricConfig.from_dict(self.meta["config"])
        self.shard_names: list[str] = [s["name"] for s in self.meta["shards"]]
        counts = np.array([s["num_samples"] for s in self.meta["shards"]], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.has_latent: bool = bool(self.meta["has_latent"])
        self._arrays: dict[int, dict[str, np.ndarray]] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_arrays"] = {}  # memory maps are reopened in each worker
        return state

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _shard(self, index: int) -> dict[str, np.ndarray]:
        arrays = self._arrays.get(index)
        if arrays is None:
            folder = self.root / self.shard_names[index]
            if not (folder / "done.json").is_file():
                raise ManifestError(f"cache shard {folder} is incomplete: rebuild the cache")
            arrays = {
                p.stem: np.load(p, mmap_mode="r", allow_pickle=False) for p in sorted(folder.glob("*.npy"))
            }
            self._arrays[index] = arrays
        return arrays

    def column(self, name: str) -> np.ndarray:
        """A per-sample cache column (``track_id``, ``future_xy``, ``kalman``, ...) over all shards, in order."""
        if name not in _SAMPLE_FIELDS:
            raise KeyError(f"{name!r} is not a per-sample column; expected one of {_SAMPLE_FIELDS}")
        parts = [np.asarray(self._shard(i)[name]) for i in range(len(self.shard_names))]
        return np.concatenate(parts) if parts else np.zeros(0)

    @property
    def scenario_id(self) -> StrArray:
        """(N,) scenario id of each sample, in cache order."""
        return self.column("scenario_id").astype(str)

    @property
    def track_id(self) -> Int64Array:
        """(N,) track identity of each sample, in cache order."""
        return self.column("track_id").astype(np.int64)

    def __getitem__(self, index: int | Sequence[int] | np.ndarray) -> dict[str, torch.Tensor]:
        if isinstance(index, (int, np.integer)):
            batch = self.batch(np.array([int(index)]))
            return {k: v[0] for k, v in batch.items()}
        return self.batch(np.asarray(index, dtype=np.int64))

    def batch(self, indices: Int64Array) -> dict[str, torch.Tensor]:
        """The samples ``indices`` (B,) as one batch; see the class docstring for the fields."""
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size == 0:
            raise IndexError(f"an empty batch was requested from {self.root}")
        if indices.min() < 0 or indices.max() >= len(self):
            raise IndexError(f"sample index out of range [0, {len(self)}) in {self.root}")
        shard_of = np.searchsorted(self.offsets, indices, side="right") - 1
        parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        for shard in np.unique(shard_of):
            where = np.flatnonzero(shard_of == shard)
            parts.append((where, self._read(int(shard), indices[where] - self.offsets[shard])))
        out: dict[str, np.ndarray] = {}
        for name in parts[0][1]:
            first = parts[0][1][name]
            full = np.zeros((len(indices), *first.shape[1:]), dtype=first.dtype)
            for where, arrays in parts:
                full[where] = arrays[name]
            out[name] = full
        out["index"] = indices
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in out.items()}

    def _read(self, shard: int, rows: Int64Array) -> dict[str, np.ndarray]:
        arr = self._shard(shard)
        order = np.argsort(rows, kind="stable")  # memory maps read faster in ascending order
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        rows_sorted = rows[order]
        pose = np.asarray(arr["pose"][rows_sorted])[inverse]
        origin = np.asarray(arr["scenario_origin"])[np.asarray(arr["scenario_index"][rows_sorted])[inverse]]
        agent_rows = np.concatenate(
            [
                np.asarray(arr["focal_track"][rows_sorted])[inverse][:, None],
                np.asarray(arr["neighbors"][rows_sorted])[inverse],
            ],
            axis=1,
        )
        agent_ok = agent_rows >= 0
        safe = np.where(agent_ok, agent_rows, 0)
        flat = safe.reshape(-1)
        uniq, inv = np.unique(flat, return_inverse=True)

        def gather_tracks(name: str) -> np.ndarray:
            values = np.asarray(arr[name][uniq])[inv]
            return values.reshape(*safe.shape, *values.shape[1:])

        valid = gather_tracks("track_valid") & agent_ok[..., None]
        xy = gather_tracks("track_xy").astype(np.float64) + origin[:, None, None, :]
        feats = agent_features(
            xy,
            gather_tracks("track_velocity").astype(np.float64),
            gather_tracks("track_heading").astype(np.float64),
            gather_tracks("track_size").astype(np.float64),
            gather_tracks("track_type").astype(np.int64),
            valid,
            pose,
        )
        last = last_valid_index(valid.reshape(-1, valid.shape[-1])).reshape(valid.shape[:2])
        position = np.take_along_axis(feats[..., :2], np.maximum(last, 0)[..., None, None], axis=2)[:, :, 0]

        piece_rows = np.asarray(arr["pieces"][rows_sorted])[inverse]
        piece_ok = piece_rows >= 0
        psafe = np.where(piece_ok, piece_rows, 0)
        puniq, pinv = np.unique(psafe.reshape(-1), return_inverse=True)
        pxy = np.asarray(arr["piece_xy"][puniq])[pinv].reshape(*psafe.shape, -1, 2).astype(np.float64)
        pvalid = np.asarray(arr["piece_valid"][puniq])[pinv].reshape(*psafe.shape, -1) & piece_ok[..., None]
        ptype = np.asarray(arr["piece_type"][puniq])[pinv].reshape(psafe.shape).astype(np.int64)
        b, s, p = pvalid.shape
        local = to_local((pxy + origin[:, None, None, :]).reshape(b, s * p, 2), pose[:, :2], pose[:, 2])
        local = np.where(pvalid[..., None], local.reshape(b, s, p, 2), 0.0)

        def sample(name: str) -> np.ndarray:
            return np.asarray(arr[name][rows_sorted])[inverse]

        return {
            "agent_features": feats,
            "agent_valid": valid,
            "agent_position": position.astype(np.float32),
            "agent_mask": valid.any(axis=-1),
            "map_points": local.astype(np.float32),
            "map_valid": pvalid,
            "map_type": np.where(piece_ok, ptype, 0),
            "map_mask": pvalid.any(axis=-1),
            "focal_type": sample("focal_type").astype(np.int64),
            "future_xy": sample("future_xy").astype(np.float32),
            "future_velocity": sample("future_velocity").astype(np.float32),
            "future_valid": sample("future_valid").astype(bool),
            "kalman": sample("kalman").astype(np.float32),
            "latent": sample("latent").astype(np.float32),
            "pose": pose.astype(np.float64),
        }

    def endpoints(self) -> tuple[Float32Array, Int64Array]:
        """Ground-truth endpoints for the intention points: each sample's last valid future step.

        MTR takes the final step (8 s); samples whose track ends earlier (common outside WOMD,
        e.g. nuScenes windows) use their last valid step instead, the same endpoint that picks
        their positive query. Samples without any valid future step are left out.

        Returns:
            endpoints (M, 2) in the focal frames, metres, and their focal type index (M,).
        """
        future = self.column("future_xy")
        valid = self.column("future_valid")
        types = self.column("focal_type").astype(np.int64)
        keep = valid.any(axis=1)
        last = last_valid_index(valid, missing=0)
        rows = np.flatnonzero(keep)
        return future[rows, last[rows]].astype(np.float32), types[rows]


@dataclass(frozen=True)
class IndexBatches:
    """Batches of sample indices for one epoch: a seeded permutation, sharded over data-parallel ranks.

    The global batch of ``batch_size`` samples is split evenly over ``world_size`` ranks. With
    several ranks every rank gets the same number of equally sized batches (the permutation wraps
    around to fill the last one), which DDP needs.
    """

    num_samples: int
    batch_size: int
    seed: int = 0
    epoch: int = 0
    shuffle: bool = True
    rank: int = 0
    world_size: int = 1

    def batches(self) -> list[Int64Array]:
        """The index arrays of this rank, in order."""
        if self.batch_size < 1 or self.batch_size % self.world_size:
            raise ConfigError(
                f"batch size {self.batch_size} is not a positive multiple of {self.world_size} processes"
            )
        if self.shuffle:
            perm = np.random.default_rng([self.seed, self.epoch]).permutation(self.num_samples)
        else:
            perm = np.arange(self.num_samples)
        n_batches = -(-self.num_samples // self.batch_size)
        if self.world_size > 1 and self.num_samples:
            perm = np.resize(perm, n_batches * self.batch_size)
        chunks = [perm[b * self.batch_size : (b + 1) * self.batch_size] for b in range(n_batches)]
        return [c[self.rank :: self.world_size].astype(np.int64) for c in chunks]

    def __iter__(self) -> Iterator[Int64Array]:
        return iter(self.batches())

    def __len__(self) -> int:
        return -(-self.num_samples // self.batch_size)
