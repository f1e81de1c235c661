"""plot_scenario: draws map and agents, marks the focal agent, resolves ids, writes a readable PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch
from viz_scenes import CURRENT, make_scene

from longcomp_bench.io.scenario import track_id_to_int
from longcomp_bench.viz import VizError, focal_row, plot_scenario, save_figure


def _focal_marker(ax) -> PathCollection:
    hits = [c for c in ax.collections if isinstance(c, PathCollection) and c.get_label() == "focal"]
    assert len(hits) == 1
    return hits[0]


def test_focal_is_a_large_open_circle_at_the_current_position() -> None:
    scene = make_scene("s0", [101, 102, 103, 104])
    ax = Figure().subplots()
    plot_scenario(scene, focal="101", ax=ax, legend=True)
    marker = _focal_marker(ax)
    np.testing.assert_allclose(marker.get_offsets()[0], scene.tracks.position[0, CURRENT, :2])
    assert marker.get_facecolors().size == 0 or marker.get_facecolors()[0][3] == 0  # open
    others = [
        c
        for c in ax.collections
        if isinstance(c, PathCollection) and c.get_label() in ("vehicle", "pedestrian", "cyclist")
    ]
    assert sum(len(c.get_offsets()) for c in others) == 3
    assert marker.get_sizes()[0] > 5 * max(c.get_sizes()[0] for c in others)
    # The view is centred on the focal agent.
    centre = scene.tracks.position[0, CURRENT, :2]
    assert np.mean(ax.get_xlim()) == pytest.approx(centre[0]) and np.mean(ax.get_ylim()) == pytest.approx(
        centre[1]
    )


def test_map_elements_are_drawn() -> None:
    scene = make_scene("s0", [1, 2])
    ax = Figure().subplots()
    plot_scenario(scene, ax=ax)
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert sum(len(c.get_segments()) for c in lines) == 4 + 2 + 4  # lanes, road lines, edges
    hatched = [p for p in ax.patches if isinstance(p, PolygonPatch) and p.get_hatch()]
    assert len(hatched) == 1  # the crosswalk
    assert any(c.get_label() == "stop sign" for c in ax.collections)


def test_focal_by_int_identity_and_missing_ids() -> None:
    scene = make_scene("s9", [7, 8, 9])
    assert focal_row(scene, 8) == 1 and focal_row(scene, "9") == 2
    assert focal_row(scene, track_id_to_int("8")) == 1
    with pytest.raises(VizError, match="s9.*12"):
        plot_scenario(scene, focal=12, ax=Figure().subplots())
    with pytest.raises(VizError, match="no valid step"):
        plot_scenario(scene, focal=9, ax=Figure().subplots(), time_index=3)  # track 9 starts at step 5


def test_time_index_moves_the_agents() -> None:
    scene = make_scene("s0", [1, 2])
    ax = Figure().subplots()
    plot_scenario(scene, focal=1, ax=ax, time_index=50)
    np.testing.assert_allclose(_focal_marker(ax).get_offsets()[0], scene.tracks.position[0, 50, :2])


def test_png_is_written_and_opens(tmp_path: Path) -> None:
    fig = Figure(figsize=(4, 4))
    plot_scenario(make_scene("s0", [1, 2, 3, 4, 5]), focal=1, ax=fig.subplots(), title="example")
    path = save_figure(fig, tmp_path / "scene.png")
    assert path.stat().st_size > 1000
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100


def test_without_axes_a_pyplot_figure_is_created() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ax = plot_scenario(make_scene("s0", [1, 2]), focal=2)
    assert ax.figure is not None
    plt.close(ax.figure)
