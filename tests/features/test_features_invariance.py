"""No future leakage (bit-identical features) and rotation/translation invariance (within 1e-4)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_path
from features_builders import CURRENT, assert_invariant, rich_scenario, scramble_future, transform_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.features import characterize_scenario, ego_schema
from longcomp_bench.io.scenario import Scenario


def real_scenarios() -> list[Scenario]:
    """The WOMD TFRecord sample and a nuScenes and a WOMD ScenarioNet scenario."""
    from longcomp_bench.io.database import read_database
    from longcomp_bench.io.womd import read_womd_tfrecord

    root = shared_path("scenarionet")
    found = [read_database(root / name)[0] for name in ("nuscenes_0", "overpass")]
    return found + list(read_womd_tfrecord(shared_path("womd_raw", "motion_data_one_scenario.tfrecord")))


@pytest.mark.parametrize("keep_validity", [True, False])
def test_future_does_not_leak_hand_made(keep_validity: bool):
    scenario = rich_scenario()
    base = characterize_scenario(scenario)
    for seed in range(3):
        other = characterize_scenario(scramble_future(scenario, seed, keep_validity))
        np.testing.assert_array_equal(base.ego, other.ego)
        np.testing.assert_array_equal(base.social, other.social)
    assert not np.array_equal(base.kalman, other.kalman)  # the difficulty label does read the future


def test_future_does_not_leak_real_data():
    for scenario in real_scenarios():
        base = characterize_scenario(scenario, agents="all")
        other = characterize_scenario(scramble_future(scenario, 7, keep_validity=True), agents="all")
        assert len(base) > 0
        np.testing.assert_array_equal(base.ego, other.ego)
        np.testing.assert_array_equal(base.social, other.social)


def test_history_does_matter():
    scenario = rich_scenario()
    tr = scenario.tracks
    position = tr.position.copy()
    position[:, : CURRENT - 2, 0] += 1.0
    moved = replace(scenario, tracks=replace(tr, position=position))
    assert not np.array_equal(characterize_scenario(scenario).ego, characterize_scenario(moved).ego)


@settings(max_examples=12, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), dx=st.floats(-5e3, 5e3), dy=st.floats(-5e3, 5e3))
def test_rotation_translation_invariance_hand_made(angle: float, dx: float, dy: float):
    scenario = rich_scenario()
    base = characterize_scenario(scenario)
    assert (base.ego[:, ego_schema().group_slice("lane")] != 0).any()
    assert_invariant(base, characterize_scenario(transform_scenario(scenario, angle, (dx, dy))))


def test_rotation_translation_invariance_real_data():
    for scenario in real_scenarios():
        base = characterize_scenario(scenario, agents="all")
        for angle, shift in ((0.7, (250.0, -1300.0)), (-2.9, (-4000.0, 75.0))):
            assert_invariant(
                base, characterize_scenario(transform_scenario(scenario, angle, shift), agents="all")
            )
