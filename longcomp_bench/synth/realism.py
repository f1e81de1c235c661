"""Summary statistics of scenarios, to compare synthetic data with real WOMD logs.

The same statistics are computed on any scenarios (synthetic, converted WOMD, ScenarioNet):
the object type mix, speed quantiles per type, the share of stationary tracks,
acceleration and yaw-rate quantiles of moving vehicles, tracks per scenario and map features
per scenario. ``docs/synthetic_data.md`` shows them side by side; the realism test checks
that synthetic values fall within broad bands of the real ones.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

import numpy as np

from longcomp_bench.core.geometry import last_valid_index, wrap_angle
from longcomp_bench.io.scenario import STEP_SECONDS, Scenario

FOCAL: Final = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
SPEED_QUANTILES: Final = (0.1, 0.25, 0.5, 0.75, 0.9, 0.99)
MOTION_QUANTILES: Final = (0.5, 0.9, 0.99)
STATIONARY_M: Final = (
    1.0  # a track moving less than this between its first and last valid state is stationary
)
MOVING_MPS: Final = 2.0  # acceleration and yaw rate are measured on vehicle steps faster than this
MAP_KINDS: Final = ("lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump", "driveway")


def summarize(scenarios: Iterable[Scenario]) -> dict[str, float]:
    """Flat dict of statistics over ``scenarios``.

    Keys: ``scenarios``; ``share.<TYPE>`` (fraction of tracks); ``speed.<TYPE>.q<p>`` (m/s, over
    valid steps); ``stationary.<TYPE>`` (fraction of tracks); ``accel.q<p>`` (|dv/dt| of vehicles,
    m/s^2) and ``yaw_rate.q<p>`` (|dheading/dt|, rad/s), both over consecutive valid steps of
    vehicles moving faster than ``MOVING_MPS``; ``tracks_per_scenario``; ``map.<kind>`` (features
    per scenario). Statistics without samples are NaN.
    """
    count = 0
    tracks_total = 0
    type_count = dict.fromkeys(FOCAL, 0)
    speeds: dict[str, list[np.ndarray]] = {t: [] for t in FOCAL}
    stationary = dict.fromkeys(FOCAL, 0)
    accel: list[np.ndarray] = []
    yaw: list[np.ndarray] = []
    map_total = dict.fromkeys(MAP_KINDS, 0)
    for scenario in scenarios:
        count += 1
        tr = scenario.tracks
        tracks_total += tr.num_tracks
        for kind, value in scenario.map.counts().items():
            if kind in map_total:
                map_total[kind] += value
        dt = np.diff(scenario.timestamps)
        dt = np.where(dt > 0, dt, STEP_SECONDS)
        speed = np.sqrt((tr.velocity**2).sum(axis=-1))
        valid = tr.valid
        both = valid[:, 1:] & valid[:, :-1]
        for kind in FOCAL:
            rows = np.flatnonzero(tr.object_types == kind)
            type_count[kind] += rows.size
            if rows.size == 0:
                continue
            speeds[kind].append(speed[rows][valid[rows]])
            first = np.argmax(valid[rows], axis=1)
            last = last_valid_index(valid[rows], missing=valid.shape[1] - 1)
            seen = valid[rows].any(axis=1)
            move = tr.position[rows, last, :2] - tr.position[rows, first, :2]
            stationary[kind] += int((seen & (np.sqrt((move**2).sum(axis=-1)) < STATIONARY_M)).sum())
        veh = tr.object_types == "VEHICLE"
        fast = both & (speed[:, 1:] > MOVING_MPS) & veh[:, None]
        accel.append(np.abs(np.diff(speed, axis=1) / dt)[fast])
        dh = wrap_angle(np.diff(tr.heading, axis=1))
        yaw.append(np.abs(dh / dt)[fast])
    out: dict[str, float] = {"scenarios": float(count)}
    focal_total = max(sum(type_count.values()), 1)
    for kind in FOCAL:
        out[f"share.{kind}"] = type_count[kind] / focal_total
        values = np.concatenate(speeds[kind]) if speeds[kind] else np.zeros(0)
        for q in SPEED_QUANTILES:
            out[f"speed.{kind}.q{int(q * 100)}"] = (
                float(np.quantile(values, q)) if values.size else float("nan")
            )
        out[f"stationary.{kind}"] = stationary[kind] / type_count[kind] if type_count[kind] else float("nan")
    for name, parts in (("accel", accel), ("yaw_rate", yaw)):
        values = np.concatenate(parts) if parts else np.zeros(0)
        for q in MOTION_QUANTILES:
            out[f"{name}.q{int(q * 100)}"] = float(np.quantile(values, q)) if values.size else float("nan")
    out["tracks_per_scenario"] = tracks_total / max(count, 1)
    for kind in MAP_KINDS:
        out[f"map.{kind}"] = map_total[kind] / max(count, 1)
    return out


def markdown_table(columns: dict[str, dict[str, float]]) -> str:
    """A Markdown table with one row per statistic and one column per named summary."""
    names = list(columns)
    keys = [k for k in next(iter(columns.values())) if k != "scenarios"]
    lines = [
        "| statistic | " + " | ".join(f"{n} ({int(columns[n]['scenarios'])} scen.)" for n in names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for key in keys:
        cells = []
        for n in names:
            value = columns[n].get(key, float("nan"))
            cells.append("–" if not np.isfinite(value) else f"{value:.3g}")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
