"""Constant velocity: exact on constant-velocity motion, fallbacks, split streaming and key order."""

from __future__ import annotations

import numpy as np
import pytest
from bl_scenes import focal_keys, make_scenario

from longcomp_bench.baselines.common import InMemoryScenarios, extract_focal, track_rows
from longcomp_bench.baselines.cv import ConstantVelocity, constant_velocity
from longcomp_bench.errors import ManifestError


def test_exact_on_constant_velocity_agents():
    scenarios = [make_scenario(i, constant_velocity=True) for i in range(3)]
    sid, tid = focal_keys(scenarios)
    preds = ConstantVelocity().predict(InMemoryScenarios(tuple(scenarios)), sid, tid)
    assert preds.trajectories.shape == (len(tid), 6, 80, 2)
    assert preds.trajectories.dtype == np.float32
    np.testing.assert_array_equal(preds.probabilities, np.tile([1, 0, 0, 0, 0, 0], (len(tid), 1)))
    for k, (s, t) in enumerate(zip(sid, tid)):
        scenario = next(x for x in scenarios if x.scenario_id == s)
        row = int(track_rows(scenario, np.array([t]))[0])
        truth = scenario.tracks.position[row, 11:91, :2]
        for mode in range(6):
            np.testing.assert_allclose(preds.trajectories[k, mode], truth, atol=2e-3)


def test_keys_keep_input_order_across_scenarios():
    scenarios = [make_scenario(i) for i in range(3)]
    sid, tid = focal_keys(scenarios)
    order = np.random.default_rng(0).permutation(len(sid))
    source = InMemoryScenarios(tuple(scenarios))
    base = ConstantVelocity().predict(source, sid, tid)
    shuffled = ConstantVelocity().predict(source, sid[order], tid[order])
    np.testing.assert_array_equal(shuffled.scenario_id, sid[order])
    np.testing.assert_array_equal(shuffled.trajectories, base.trajectories[order])


def test_fallback_to_position_differences_and_missing_current_step():
    t = np.arange(11) * 0.1
    xy = np.stack([3.0 * t, -2.0 * t], -1)[None]
    velocity = np.full((1, 11, 2), np.nan)  # no recorded velocity at all
    valid = np.ones((1, 11), bool)
    valid[0, 9:] = False  # last two steps missing: extrapolate from step 8, two steps late
    traj, _ = constant_velocity(xy, velocity, valid)
    expected_first = xy[0, 8] + np.array([3.0, -2.0]) * 0.3
    np.testing.assert_allclose(traj[0, 0, 0], expected_first, atol=1e-6)
    np.testing.assert_allclose(traj[0, 0, -1], xy[0, 8] + np.array([3.0, -2.0]) * 8.2, atol=1e-5)


def test_missing_track_names_scenario_and_track():
    scenario = make_scenario(0)
    with pytest.raises(ManifestError, match=r"track 999 .*scn0000"):
        extract_focal(scenario, np.array([100, 999]))
