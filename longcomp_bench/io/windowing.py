"""Cut long logs (ScenarioNet's 20 s WOMD logs, nuScenes scenes) into WOMD-like windows.

A window of ``length`` steps starting at step ``start`` of the source keeps:
    * id ``f"{source_id}_w{start:03d}"``; ``current_time_index = history - 1``;
    * timestamps sliced and shifted to start at 0 (the offset is recorded);
    * the tracks valid at least once in the window (plus the SDC), in source order;
    * the source's ``tracks_to_predict`` that are usable in the window (valid at the current
      step and at least once in the future); when none is, up to ``max_tracks_to_predict``
      tracks are derived: focal types (vehicle, pedestrian, cyclist) valid at the current step
      and at every future step, objects of interest first, then by distance travelled in the
      window (longest first), then source order; their difficulty is 0 (unknown);
    * ``objects_of_interest`` that remain in the window;
    * traffic lights with at least one state in the window, states sliced;
    * the whole (static) map.
``extra_metadata["window"]`` records ``source_id``, ``start``, ``source_num_steps``,
``time_offset_s`` and ``tracks_to_predict`` (``"source"`` or ``"derived"``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.io.scenario import (
    FOCAL_TYPES,
    WOMD_HISTORY_STEPS,
    WOMD_NUM_STEPS,
    Scenario,
    Tracks,
    TrafficLight,
)
from longcomp_bench.io.scenarionet import CURRENT_INDEX_FLAG_KEY, SD_TRACKS_KEY
from longcomp_bench.typing import BoolArray, Int64Array

__all__ = [
    "MAX_TRACKS_TO_PREDICT",
    "WINDOW_KEY",
    "WINDOW_STRIDE_STEPS",
    "derive_tracks_to_predict",
    "window_scenario",
    "window_starts",
]

WINDOW_STRIDE_STEPS: Final = WOMD_NUM_STEPS  # default stride, steps: windows do not share steps
MAX_TRACKS_TO_PREDICT: Final = 8  # WOMD's cap on tracks_to_predict per scenario
WINDOW_KEY: Final = "window"  # extra_metadata key describing the window


def window_starts(
    num_steps: int, *, length: int = WOMD_NUM_STEPS, stride: int = WINDOW_STRIDE_STEPS
) -> list[int]:
    """Start steps of the full windows of a ``num_steps``-step log (none when it is shorter)."""
    if length < 1 or stride < 1:
        raise ConfigError(f"window length and stride must be >= 1, got length={length}, stride={stride}")
    return list(range(0, num_steps - length + 1, stride))


def derive_tracks_to_predict(scenario: Scenario, *, max_tracks: int = MAX_TRACKS_TO_PREDICT) -> Int64Array:
    """Rows of up to ``max_tracks`` tracks to forecast when a scenario has none.

    Candidates: focal object types, valid at the current step and at every future step.
    Order: objects of interest first, then distance travelled (sum of valid-to-valid steps,
    m, longest first), then row order.

    Returns:
        (K,) int64 rows, K <= max_tracks.
    """
    tr = scenario.tracks
    now = scenario.current_time_index
    candidates = np.isin(tr.object_types, FOCAL_TYPES) & tr.valid[:, now] & tr.valid[:, now + 1 :].all(axis=1)
    if scenario.num_future_steps == 0:
        candidates &= False
    rows = np.flatnonzero(candidates)
    if rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    xy = tr.position[rows, :, :2]
    valid = tr.valid[rows]
    step = np.linalg.norm(np.diff(xy, axis=1), axis=-1)
    travelled = np.where(valid[:, 1:] & valid[:, :-1], step, 0.0).sum(axis=1)
    interest = np.isin(tr.ids[rows], np.asarray(scenario.objects_of_interest, dtype=str))
    # lexsort: last key is primary.
    order = np.lexsort((rows, -travelled, ~interest))
    return rows[order[:max_tracks]].astype(np.int64)


def _usable_rows(valid: BoolArray, rows: Int64Array, now: int) -> BoolArray:
    """(K,) whether each row is valid at ``now`` and at least once after it."""
    if rows.size == 0:
        return np.zeros(0, dtype=bool)
    return valid[rows, now] & valid[rows, now + 1 :].any(axis=1)


def _slice_state(leftover: Any, steps: int, start: int, stop: int) -> Any:
    """Slice the per-step ``state`` entries (``steps`` long) of a leftover SD dict."""
    if not isinstance(leftover, dict) or not isinstance(leftover.get("state"), dict):
        return leftover
    state = {
        k: v[start:stop] if isinstance(v, (np.ndarray, list, tuple)) and len(v) == steps else v
        for k, v in leftover["state"].items()
    }
    return {**leftover, "state": state}


def _window(scenario: Scenario, start: int, length: int, history: int, max_tracks: int) -> Scenario:
    stop = start + length
    now = history - 1
    tr = scenario.tracks
    steps = scenario.num_steps
    valid = tr.valid[:, start:stop]
    keep = np.asarray(valid.any(axis=1))
    if scenario.sdc_index >= 0:
        keep[scenario.sdc_index] = True
    kept_rows = np.flatnonzero(keep)
    new_row = np.full(tr.num_tracks, -1, dtype=np.int64)
    new_row[kept_rows] = np.arange(kept_rows.size)
    tracks = Tracks(
        ids=tr.ids[kept_rows],
        object_types=tr.object_types[kept_rows],
        position=np.ascontiguousarray(tr.position[kept_rows, start:stop]),
        heading=np.ascontiguousarray(tr.heading[kept_rows, start:stop]),
        velocity=np.ascontiguousarray(tr.velocity[kept_rows, start:stop]),
        size=np.ascontiguousarray(tr.size[kept_rows, start:stop]),
        valid=np.ascontiguousarray(valid[kept_rows]),
    )
    ids_kept = set(tracks.ids.tolist())

    source_rows = scenario.tracks_to_predict
    mapped = new_row[source_rows] if source_rows.size else np.zeros(0, dtype=np.int64)
    present = mapped >= 0
    usable = present.copy()
    usable[present] = _usable_rows(tracks.valid, mapped[present], now)
    t2p = mapped[usable].astype(np.int64)
    difficulty = scenario.tracks_to_predict_difficulty[usable].astype(np.int64)
    t2p_source = "source"

    timestamps = scenario.timestamps[start:stop]
    offset = float(timestamps[0])
    extra = {
        k: v for k, v in scenario.extra_metadata.items() if k not in (CURRENT_INDEX_FLAG_KEY, SD_TRACKS_KEY)
    }
    leftovers = scenario.extra_metadata.get(SD_TRACKS_KEY, {})
    kept_leftovers = {
        tid: _slice_state(v, steps, start, stop) for tid, v in leftovers.items() if tid in ids_kept
    }
    if kept_leftovers:
        extra[SD_TRACKS_KEY] = kept_leftovers

    lights = []
    for light in scenario.traffic_lights:
        states = light.states[start:stop]
        if (states != "").any():
            lights.append(
                TrafficLight(
                    lane_id=light.lane_id,
                    stop_point=light.stop_point,
                    states=states,
                    extra=_slice_state(light.extra, steps, start, stop),
                )
            )

    window = replace(
        scenario,
        scenario_id=f"{scenario.scenario_id}_w{start:03d}",
        timestamps=timestamps - offset,
        current_time_index=now,
        tracks=tracks,
        traffic_lights=tuple(lights),
        sdc_index=int(new_row[scenario.sdc_index]) if scenario.sdc_index >= 0 else -1,
        tracks_to_predict=t2p,
        tracks_to_predict_difficulty=difficulty,
        objects_of_interest=tuple(t for t in scenario.objects_of_interest if t in ids_kept),
        extra_metadata=extra,
    )
    if t2p.size == 0:
        derived = derive_tracks_to_predict(window, max_tracks=max_tracks)
        window = replace(
            window,
            tracks_to_predict=derived,
            tracks_to_predict_difficulty=np.zeros(derived.size, dtype=np.int64),
        )
        t2p_source = "derived"
    window.extra_metadata[WINDOW_KEY] = {
        "source_id": scenario.scenario_id,
        "start": int(start),
        "source_num_steps": int(steps),
        "time_offset_s": offset,
        "tracks_to_predict": t2p_source,
    }
    return window


def window_scenario(
    scenario: Scenario,
    *,
    length: int = WOMD_NUM_STEPS,
    history: int = WOMD_HISTORY_STEPS,
    stride: int = WINDOW_STRIDE_STEPS,
    max_tracks_to_predict: int = MAX_TRACKS_TO_PREDICT,
) -> list[Scenario]:
    """Cut ``scenario`` into ``length``-step windows, ``stride`` steps apart.

    A scenario of at most ``length`` steps is returned unchanged, as the only element (logs at
    other lengths, such as 81-step nuScenes windows, are accepted as they come). A longer one
    gives one window per start in ``window_starts`` (see the module docstring for what a window
    keeps); trailing steps that do not fill a window are dropped.

    Args:
        scenario: the source log.
        length: window length in steps (91 = 9.1 s at 10 Hz).
        history: history steps including the current one (11); ``current_time_index`` of
            each window is ``history - 1``.
        stride: steps between window starts (default 91: windows share no step).
        max_tracks_to_predict: cap on derived ``tracks_to_predict``.

    Returns:
        The windows in start order.

    Raises:
        ConfigError: ``history`` not in ``[1, length]`` or a non-positive length/stride.
    """
    if not 1 <= history <= length:
        raise ConfigError(f"window history must be in [1, {length}], got {history}")
    starts = window_starts(scenario.num_steps, length=length, stride=stride)
    if scenario.num_steps <= length:
        return [scenario]
    return [_window(scenario, start, length, history, max_tracks_to_predict) for start in starts]
