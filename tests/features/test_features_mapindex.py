"""Map index: lane assignment thresholds, resampling, Frenet coordinates along the lane graph."""

from __future__ import annotations

import numpy as np
import pytest
from features_builders import Agent, MapSpec, make_scenario, straight_lane

from longcomp_bench.features import FeatureConfig
from longcomp_bench.features.mapindex import MapIndex


def index_of(lanes, config: FeatureConfig = FeatureConfig()) -> MapIndex:
    scenario = make_scenario([Agent("1", (0, 0), (1, 0))], MapSpec(lanes=lanes))
    return MapIndex(scenario, config, history_start=0)


@pytest.mark.parametrize(
    ("offset", "heading_deg", "assigned"),
    [
        (6.4, 0.0, True),
        (-6.4, 0.0, True),
        (6.6, 0.0, False),
        (0.5, 29.0, True),
        (0.5, -29.0, True),
        (0.5, 31.0, False),
        (0.0, 180.0, False),
    ],
)
def test_assignment_thresholds(offset: float, heading_deg: float, assigned: bool):
    index = index_of([straight_lane("a", (-50, 0), (50, 0))])
    result = index.assign_lanes(np.array([[3.2, offset]]), np.array([np.deg2rad(heading_deg)]))
    assert (result.lane[0] == 0) == assigned
    if assigned:
        assert result.s[0] == pytest.approx(53.2)
        assert result.d[0] == pytest.approx(offset)
        assert result.heading_error[0] == pytest.approx(np.deg2rad(heading_deg))


def test_assignment_prefers_the_aligned_lane():
    # The nearer lane runs the other way; the aligned one 2.5 m away wins.
    lanes = [straight_lane("fwd", (-50, 0), (50, 0)), straight_lane("back", (50, 3), (-50, 3))]
    index = index_of(lanes)
    result = index.assign_lanes(np.array([[0.0, 2.5], [0.0, 2.5]]), np.array([0.0, np.pi]))
    assert result.lane.tolist() == [0, 1]
    assert result.d[0] == pytest.approx(2.5)
    assert result.d[1] == pytest.approx(0.5)  # heading -x, the left side is -y: y = 2.5 < 3 is left


def test_sparse_lane_is_resampled():
    index = index_of([straight_lane("a", (0, 0), (200, 0), spacing=200.0)])
    assert np.diff(index.points[:, 0]).max() <= 1.0 + 1e-9
    result = index.assign_lanes(np.array([[100.3, -1.0]]), np.array([0.0]))
    assert result.lane[0] == 0
    assert result.s[0] == pytest.approx(100.3)
    assert result.d[0] == pytest.approx(-1.0)


def test_no_lanes_means_no_assignment():
    index = index_of([])
    assert index.assign_lanes(np.array([[0.0, 0.0]]), np.array([0.0])).lane.tolist() == [-1]


def test_frenet_follows_the_predecessor_around_a_corner():
    # Lane A runs north along x = 0 into the origin; lane B leaves it eastwards.
    lanes = [
        straight_lane("A", (0, -50), (0, 0), exit=("B",)),
        straight_lane("B", (0, 0), (50, 0), entry=("A",)),
    ]
    index = index_of(lanes)
    history = np.array([[[0.0, -5.0], [0.0, -3.0], [0.2, -1.0], [1.0, 0.0], [3.0, 0.5]]])
    assignment = index.assign_lanes(history[:, -1], np.array([0.0]))
    assert assignment.lane[0] == 1 and assignment.s[0] == pytest.approx(3.0)
    s, d, ok = index.frenet(
        assignment.lane, assignment.s, history, np.ones((1, 5), dtype=bool), np.array([20.0])
    )
    assert ok.all()
    np.testing.assert_allclose(s[0], [-8.0, -6.0, -4.0, -2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(d[0], [0.0, 0.0, -0.2, 0.0, 0.5], atol=1e-9)


def test_frenet_extends_past_the_graph_end():
    index = index_of([straight_lane("A", (0, 0), (10, 0))])
    history = np.array([[[-4.0, 1.0], [-2.0, 1.0], [1.0, 1.0]]])
    assignment = index.assign_lanes(history[:, -1], np.array([0.0]))
    s, d, _ = index.frenet(
        assignment.lane, assignment.s, history, np.ones((1, 3), dtype=bool), np.array([10.0])
    )
    np.testing.assert_allclose(s[0], [-5.0, -3.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(d[0], [1.0, 1.0, 1.0], atol=1e-9)


def test_lane_graph_loops_do_not_repeat_lanes():
    lanes = [straight_lane("A", (0, 0), (10, 0), entry=("A",), exit=("A",))]
    index = index_of(lanes)
    chain, _ = index._chain(np.array([0]))
    assert (chain == 0).sum() == 1
    history = np.array([[[2.0, 0.0], [4.0, 0.0]]])
    s, _, ok = index.frenet(
        np.array([0]), np.array([4.0]), history, np.ones((1, 2), dtype=bool), np.array([5.0])
    )
    assert ok.all()
    np.testing.assert_allclose(s[0], [-2.0, 0.0], atol=1e-9)
