"""A reusable top-down scenario renderer (matplotlib).

The map (lane centre lines, road lines and edges, crosswalks, speed bumps, stop signs, signal stop
points coloured by state) is drawn under the agents at one time step. The focal agent is a large
open circle with its history trail; every other agent is a small filled marker by type.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Final

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import Polygon as PolygonPatch

from longcomp_bench.core.geometry import last_valid_index
from longcomp_bench.errors import LongCompError
from longcomp_bench.io.scenario import (
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_YELLOW,
    Scenario,
    simplify_light_state,
)
from longcomp_bench.typing import Float64Array

if TYPE_CHECKING:
    from matplotlib.axes import Axes

DEFAULT_VIEW_RADIUS_M: Final = 50.0  # half-width of the view around the focal agent, m
_FIT_MARGIN_M: Final = 10.0  # margin around the agents when there is no focal agent, m

AGENT_STYLE: Final = {  # object type -> (marker, colour)
    "VEHICLE": ("o", "#1f77b4"),
    "PEDESTRIAN": ("^", "#ff7f0e"),
    "CYCLIST": ("D", "#2ca02c"),
}
_OTHER_STYLE: Final = ("s", "#7f7f7f")
FOCAL_COLOUR: Final = "#d62728"
LIGHT_COLOURS: Final = {LIGHT_RED: "#d62728", LIGHT_YELLOW: "#e6b800", LIGHT_GREEN: "#2ca02c"}
_LIGHT_UNKNOWN_COLOUR: Final = "#9e9e9e"


class VizError(LongCompError, ValueError):
    """A figure cannot be drawn from the given inputs (unknown focal agent, missing scenario)."""


def focal_row(scenario: Scenario, focal: str | int) -> int:
    """Row of the focal agent in ``scenario.tracks``.

    Args:
        scenario: the scenario.
        focal: a track id string (``"1432"``) or the int64 track identity used in manifests and
            contexts tables (``track_id_to_int``); never a row index.
    """
    tracks = scenario.tracks
    if isinstance(focal, str):
        hits = np.flatnonzero(tracks.ids.astype(str) == focal)
    else:
        hits = np.flatnonzero(tracks.int_ids() == int(focal))
    if hits.size == 0:
        raise VizError(f"scenario {scenario.scenario_id}: no track with id {focal!r}")
    return int(hits[0])


def _lines(ax: Axes, polylines: list[Float64Array], **style: Any) -> None:
    segments = [p[:, :2] for p in polylines if p.shape[0] >= 2]
    if segments:
        ax.add_collection(LineCollection(segments, **style))


def _draw_map(ax: Axes, scenario: Scenario, time_index: int) -> None:
    m = scenario.map
    _lines(ax, [lane.polyline for lane in m.lanes], colors="#c8c8c8", linewidths=0.8, zorder=1)
    for line in m.road_lines:
        yellow = "YELLOW" in line.kind
        _lines(
            ax,
            [line.polyline],
            colors="#e0c050" if yellow else "#a8a8a8",
            linewidths=0.7,
            linestyles="--" if "BROKEN" in line.kind else "-",
            zorder=2,
        )
    _lines(ax, [edge.polyline for edge in m.road_edges], colors="#3c3c3c", linewidths=1.2, zorder=2)
    for crosswalk in m.crosswalks:
        if crosswalk.polygon.shape[0] >= 3:
            ax.add_patch(
                PolygonPatch(
                    crosswalk.polygon[:, :2],
                    closed=True,
                    facecolor="none",
                    edgecolor="#6f6f6f",
                    hatch="////",
                    linewidth=0.6,
                    zorder=2,
                )
            )
    for bump in m.speed_bumps:
        if bump.polygon.shape[0] >= 3:
            ax.add_patch(
                PolygonPatch(
                    bump.polygon[:, :2],
                    closed=True,
                    facecolor="#ff9f40",
                    alpha=0.5,
                    edgecolor="none",
                    zorder=2,
                )
            )
    if m.stop_signs:
        stops = np.array([s.position[:2] for s in m.stop_signs])
        ax.scatter(
            stops[:, 0],
            stops[:, 1],
            marker="8",
            s=60,
            c="#c00000",
            edgecolors="white",
            linewidths=0.6,
            zorder=4,
            label="stop sign",
        )
    for light in scenario.traffic_lights:
        state = simplify_light_state(str(light.states[time_index])) if time_index < len(light.states) else ""
        ax.scatter(
            [light.stop_point[0]],
            [light.stop_point[1]],
            marker="s",
            s=22,
            c=LIGHT_COLOURS.get(state, _LIGHT_UNKNOWN_COLOUR),
            edgecolors="black",
            linewidths=0.4,
            zorder=4,
        )


def plot_scenario(
    scenario: Scenario,
    focal: str | int | None = None,
    ax: Axes | None = None,
    time_index: int | None = None,
    *,
    view_radius: float | None = DEFAULT_VIEW_RADIUS_M,
    title: str | None = None,
    legend: bool = False,
) -> Axes:
    """Draw ``scenario`` top-down at ``time_index``.

    Args:
        scenario: the scenario.
        focal: the focal agent (track id string or int64 track identity), drawn as a large open
            circle with its history trail; None draws no focal agent.
        ax: axes to draw on; None creates a new pyplot figure.
        time_index: step to draw; defaults to the current step (end of the history).
        view_radius: half-width of the square view around the focal agent in metres; None (or
            no focal agent) fits the view to the agents valid at ``time_index``.
        title: axes title; None for none.
        legend: add a legend of the agent types.

    Returns:
        The axes drawn on.

    Raises:
        VizError: ``focal`` is not a track of the scenario, or has no valid step up to ``time_index``.
    """
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(5, 5))
    t = scenario.current_time_index if time_index is None else int(time_index)
    tracks = scenario.tracks
    focal_index = None if focal is None else focal_row(scenario, focal)
    _draw_map(ax, scenario, t)

    valid_now = tracks.valid[:, t]
    xy_now = tracks.position[:, t, :2]
    types = tracks.object_types.astype(str)
    others = valid_now.copy()
    if focal_index is not None:
        others[focal_index] = False
    for object_type in sorted(set(types[others].tolist())):
        marker, colour = AGENT_STYLE.get(object_type, _OTHER_STYLE)
        pick = others & (types == object_type)
        ax.scatter(
            xy_now[pick, 0],
            xy_now[pick, 1],
            marker=marker,
            s=18,
            c=colour,
            edgecolors="none",
            zorder=5,
            label=object_type.lower(),
        )

    centre = xy_now[valid_now].mean(axis=0) if valid_now.any() else np.zeros(2)
    if focal_index is not None:
        step = int(last_valid_index(tracks.valid[focal_index, : t + 1]))
        if step < 0:
            raise VizError(
                f"scenario {scenario.scenario_id}: focal track {tracks.ids[focal_index]} has no valid "
                f"step up to {t}"
            )
        history = tracks.valid[focal_index, : t + 1]
        trail = tracks.position[focal_index, : t + 1, :2][history]
        ax.plot(trail[:, 0], trail[:, 1], color=FOCAL_COLOUR, linewidth=1.5, zorder=6)
        centre = tracks.position[focal_index, step, :2]
        ax.scatter(
            [centre[0]],
            [centre[1]],
            marker="o",
            s=260,
            facecolors="none",
            edgecolors=FOCAL_COLOUR,
            linewidths=2.2,
            zorder=7,
            label="focal",
        )

    if focal_index is not None and view_radius is not None:
        ax.set_xlim(centre[0] - view_radius, centre[0] + view_radius)
        ax.set_ylim(centre[1] - view_radius, centre[1] + view_radius)
    elif valid_now.any():
        lo = xy_now[valid_now].min(axis=0) - _FIT_MARGIN_M
        hi = xy_now[valid_now].max(axis=0) + _FIT_MARGIN_M
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    else:
        ax.autoscale_view()
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)
    if legend:
        ax.legend(loc="upper right", fontsize=6, markerscale=0.6, framealpha=0.8)
    return ax
