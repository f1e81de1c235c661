"""No future leakage (bit-identical features) and rotation/translation invariance (within 1e-4)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_path
from features_builders import CURRENT, rich_scenario, transform_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.features import characterize_scenario, ego_schema, social_schema
from longcomp_bench.io.scenario import Scenario

TOLERANCE = 1e-4


def scramble_future(scenario: Scenario, seed: int, keep_validity: bool) -> Scenario:
    """Every future step of every agent (and of every signal) replaced by noise."""
    rng = np.random.default_rng(seed)
    tr = scenario.tracks
    future = slice(scenario.current_time_index + 1, None)
    position, heading, velocity = tr.position.copy(), tr.heading.copy(), tr.velocity.copy()
    size, valid = tr.size.copy(), tr.valid.copy()
    position[:, future] = rng.uniform(-1e3, 1e3, position[:, future].shape)
    heading[:, future] = rng.uniform(-np.pi, np.pi, heading[:, future].shape)
    velocity[:, future] = rng.normal(0, 30, velocity[:, future].shape)
    size[:, future] = rng.uniform(0.1, 20, size[:, future].shape)
    if not keep_validity:
        valid[:, future] = rng.random(valid[:, future].shape) > 0.5
    lights = []
    for tl in scenario.traffic_lights:
        states = tl.states.copy()
        states[future] = rng.choice(["LANE_STATE_GO", "LANE_STATE_STOP", ""], size=states[future].shape)
        lights.append(replace(tl, states=states))
    tracks = replace(tr, position=position, heading=heading, velocity=velocity, size=size, valid=valid)
    return replace(scenario, tracks=tracks, traffic_lights=tuple(lights))


def real_scenarios() -> list[Scenario]:
    from longcomp_bench.io.database import read_database

    root = shared_path("scenarionet")
    return [read_database(root / name)[0] for name in ("nuscenes_0", "overpass")]


def assert_invariant(a, b, absolute: frozenset[str] = frozenset()):
    for axis, schema, x, y in (("ego", ego_schema(), a.ego, b.ego), ("social", social_schema(), a.social, b.social)):
        diff = np.abs(x.astype(np.float64) - y.astype(np.float64))
        keep = np.array([c.name not in absolute for c in schema.columns])
        worst = diff[:, keep].max(axis=0) if len(x) else np.zeros(keep.sum())
        bad = np.flatnonzero(worst > TOLERANCE)
        names = np.array(schema.names)[keep]
        assert bad.size == 0, f"{axis} columns not invariant: {[(names[i], float(worst[i])) for i in bad[:5]]}"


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
            assert_invariant(base, characterize_scenario(transform_scenario(scenario, angle, shift), agents="all"))
