"""The generator's scenarios: structural invariants, no future leakage, invariance."""

from __future__ import annotations

import numpy as np
from features_builders import transform_scenario
from test_features_invariance import assert_invariant, scramble_future
from test_features_realdata import check_table

from longcomp_bench.features import characterize_scenario, characterize_scenarios
from longcomp_bench.synth import generate


def test_synthetic_scenarios():
    scenarios = list(generate(4, seed=3))
    for agents in ("tracks_to_predict", "all"):
        table = characterize_scenarios(scenarios, agents=agents)
        check_table(table)
        assert len(table) >= len(scenarios)
    scenario = scenarios[0]
    base = characterize_scenario(scenario, agents="all")
    other = characterize_scenario(scramble_future(scenario, 1, keep_validity=True), agents="all")
    np.testing.assert_array_equal(base.ego, other.ego)
    np.testing.assert_array_equal(base.social, other.social)
    assert_invariant(
        base, characterize_scenario(transform_scenario(scenario, 2.1, (-700.0, 3100.0)), agents="all")
    )
