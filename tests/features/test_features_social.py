"""Social features on hand-made scenarios: geometry types, conflict points, density."""

from __future__ import annotations

import numpy as np
import pytest
from features_builders import CURRENT, DT, Agent, MapSpec, column, make_scenario, straight_lane

from longcomp_bench.features import GEOMETRY_TYPES, FeatureConfig, characterize_scenario
from longcomp_bench.features.social import conflict_points, geometry_types


def social(table, name: str, row: int = 0) -> float:
    return float(column(table, "social", name)[row])


def present_groups(table, row: int = 0) -> list[str]:
    return [g for g in GEOMETRY_TYPES if social(table, f"{g}.valid.value", row) == 1.0]


def test_leader_in_the_same_lane_is_leading():
    lane = straight_lane("L", (-100.0, 0.0), (100.0, 0.0))
    agents = [Agent("1", (0.0, 0.0), (12.0, 0.0)), Agent("2", (18.0, 0.3), (10.0, 0.0))]
    table = characterize_scenario(make_scenario(agents, MapSpec(lanes=[lane])))
    assert present_groups(table) == ["leading"]
    assert social(table, "leading.current_x.value") == pytest.approx(18.0)
    assert social(table, "leading.current_y.value") == pytest.approx(0.3)
    assert social(table, "leading.current_heading_cos.value") == pytest.approx(1.0)
    assert social(table, "leading.other_type.=VEHICLE") == 1.0
    assert social(table, "leading.current_speed.value") == pytest.approx(10.0)
    # Closing at 2 m/s along x (the 0.3 m lateral offset barely matters).
    assert social(table, "leading.current_closing_speed.value") == pytest.approx(
        2.0 * 18 / np.hypot(18, 0.3), rel=1e-5
    )
    assert social(table, "leading.vx.mean") == pytest.approx(-2.0, abs=1e-5)
    assert social(table, "leading.x.max") == pytest.approx(20.0, abs=1e-4)  # 2 m farther 1 s ago


@pytest.mark.parametrize(
    ("position", "velocity", "expected"),
    [
        ((-15.0, 1.0), (10.0, 0.0), "trailing"),
        ((25.0, -0.5), (-10.0, 0.0), "head_on"),
        ((5.0, 3.6), (10.0, 0.0), "parallel_left"),
        ((-5.0, -3.6), (10.0, 0.5), "parallel_right"),
        ((10.0, 4.0), (-10.0, 0.0), "opposite_left"),
        ((10.0, -7.0), (-9.0, 1.0), "opposite_right"),
        ((10.0, 20.0), (0.0, -10.0), "crossing_left"),
        ((10.0, -20.0), (0.0, 10.0), "crossing_right"),
        ((-10.0, 20.0), (5.0, 5.0), "crossing_left"),  # 45 degrees is neither parallel nor crossing-free
    ],
)
def test_geometry_types(position, velocity, expected):
    agents = [Agent("1", (0.0, 0.0), (10.0, 0.0)), Agent("2", position, velocity)]
    table = characterize_scenario(make_scenario(agents))
    assert present_groups(table) == [expected]


def test_geometry_types_under_any_focal_heading():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-40, 40, 500), rng.uniform(-40, 40, 500)
    dh = rng.uniform(-np.pi, np.pi, 500)
    types = geometry_types(x, y, dh, FeatureConfig())
    tol = np.deg2rad(30)
    for k in range(500):
        same, opposite = abs(dh[k]) < tol, np.pi - abs(dh[k]) < tol
        collinear = abs(y[k]) < 3.25
        if same and collinear:
            want = "leading" if x[k] >= 0 else "trailing"
        elif opposite and collinear:
            want = "head_on"
        elif same:
            want = "parallel_left" if y[k] > 0 else "parallel_right"
        elif opposite:
            want = "opposite_left" if y[k] > 0 else "opposite_right"
        else:
            want = "crossing_left" if y[k] > 0 else "crossing_right"
        assert GEOMETRY_TYPES[types[k]] == want


def brute_force_conflict(p_i, v_i, p_k, v_k):
    """Closest approach on the 0..10 s grid at 0.1 s, by enumeration (ties within 1e-6 m: earliest)."""
    times = np.arange(101) * 0.1
    sep = np.linalg.norm((p_k - p_i) + (v_k - v_i) * times[:, None], axis=1)
    j = int(np.flatnonzero(sep <= sep.min() + 1e-6)[0])
    point = 0.5 * ((p_i + v_i * times[j]) + (p_k + v_k * times[j]))
    t_i = np.linalg.norm(point - p_i) / max(np.linalg.norm(v_i), 0.1)
    t_k = np.linalg.norm(point - p_k) / max(np.linalg.norm(v_k), 0.1)
    return sep[j], times[j], point, abs(t_i - t_k)


def test_crossing_from_the_left_at_an_intersection():
    # Focal agent 20 m west of the junction heading east at 10 m/s; the other 30 m north heading south.
    lanes = [
        straight_lane("EW", (-100.0, 0.0), (100.0, 0.0)),
        straight_lane("NS", (0.0, 100.0), (0.0, -100.0)),
    ]
    agents = [Agent("1", (-20.0, 0.0), (10.0, 0.0)), Agent("2", (0.0, 30.0), (0.0, -10.0))]
    table = characterize_scenario(make_scenario(agents, MapSpec(lanes=lanes)))
    assert present_groups(table) == ["crossing_left"]
    p_i, v_i = np.array([-20.0, 0.0]), np.array([10.0, 0.0])
    p_k, v_k = np.array([0.0, 30.0]), np.array([0.0, -10.0])
    sep, time, point, dttcp = brute_force_conflict(p_i, v_i, p_k, v_k)
    # By hand: closest at t = 2.5 s, positions (5, 0) and (0, 5), midpoint (2.5, 2.5).
    assert time == pytest.approx(2.5) and sep == pytest.approx(np.sqrt(50.0))
    np.testing.assert_allclose(point, [2.5, 2.5])
    assert dttcp == pytest.approx(abs(np.hypot(22.5, 2.5) - np.hypot(2.5, 27.5)) / 10.0)
    assert social(table, "crossing_left.conflict_time.value") == pytest.approx(time)
    assert social(table, "crossing_left.conflict_separation.value") == pytest.approx(sep, rel=1e-6)
    assert social(table, "crossing_left.conflict_x.value") == pytest.approx(point[0] - p_i[0], rel=1e-6)
    assert social(table, "crossing_left.conflict_y.value") == pytest.approx(point[1] - p_i[1], rel=1e-6)
    bearing = np.arctan2(2.5, 22.5)
    assert social(table, "crossing_left.conflict_bearing_cos.value") == pytest.approx(
        np.cos(bearing), rel=1e-6
    )
    assert social(table, "crossing_left.conflict_bearing_sin.value") == pytest.approx(
        np.sin(bearing), rel=1e-6
    )
    assert social(table, "crossing_left.delta_ttcp.value") == pytest.approx(dttcp, rel=1e-5)
    # mTTCP: the same construction from every history step, minimum.
    per_step = [
        brute_force_conflict(p_i + v_i * (t - CURRENT) * DT, v_i, p_k + v_k * (t - CURRENT) * DT, v_k)[3]
        for t in range(CURRENT + 1)
    ]
    assert social(table, "crossing_left.mttcp.value") == pytest.approx(min(per_step), rel=1e-5)
    assert social(table, "crossing_left.current_heading_sin.value") == pytest.approx(-1.0)


@pytest.mark.parametrize("seed", range(5))
def test_conflict_points_match_brute_force(seed: int):
    rng = np.random.default_rng(seed)
    p_i, p_k = rng.uniform(-60, 60, (200, 2)), rng.uniform(-60, 60, (200, 2))
    v_i, v_k = rng.normal(0, 8, (200, 2)), rng.normal(0, 8, (200, 2))
    v_k[:20] = v_i[:20]  # parallel motion: constant separation, the earliest time wins
    v_k[30:40] = v_i[30:40] + rng.normal(0, 1e-9, (10, 2))  # nearly parallel: a plateau up to rounding
    v_i[20:30] = 0.0  # standing focal agent: speed floor
    got = conflict_points(p_i, v_i, p_k, v_k, FeatureConfig())
    for n in range(200):
        sep, time, point, dttcp = brute_force_conflict(p_i[n], v_i[n], p_k[n], v_k[n])
        assert got["separation"][n] == pytest.approx(sep, abs=1e-9)
        assert got["time"][n] == pytest.approx(time, abs=1e-9)
        np.testing.assert_allclose(got["point"][n], point, atol=1e-9)
        assert got["delta_ttcp"][n] == pytest.approx(dttcp, abs=1e-7)


def test_closest_of_each_type_and_filters():
    agents = [
        Agent("1", (0.0, 0.0), (10.0, 0.0)),
        Agent("2", (30.0, 0.0), (10.0, 0.0)),  # leading, farther
        Agent("3", (12.0, 0.5), (9.0, 0.0)),  # leading, closest
        Agent("4", (5.0, 0.2), (0.0, 0.0), heading=0.0),  # stationary: counted, never a partner
        Agent("5", (60.0, 0.0), (10.0, 0.0)),  # beyond 50 m
        Agent("6", (-8.0, 2.0), (0.0, 1.4), object_type="PEDESTRIAN"),  # crossing on the left
        Agent("7", (3.0, -6.0), (0.0, 0.0), object_type="CYCLIST"),
    ]
    table = characterize_scenario(make_scenario(agents))
    assert present_groups(table) == ["leading", "crossing_left"]
    assert social(table, "leading.current_distance.value") == pytest.approx(np.hypot(12.0, 0.5))
    assert social(table, "crossing_left.other_type.=PEDESTRIAN") == 1.0
    assert social(table, "global.count_vehicle.value") == 3.0
    assert social(table, "global.count_pedestrian.value") == 1.0
    assert social(table, "global.count_cyclist.value") == 1.0
    assert social(table, "global.count_moving.value") == 3.0
    assert social(table, "global.scene_agents.value") == 6.0
    assert social(table, "global.density.value") == pytest.approx(5 / (np.pi * 50.0**2 / 1e4), rel=1e-6)


def test_standing_focal_agent_keeps_density_only():
    agents = [Agent("1", (0.0, 0.0), (0.0, 0.0)), Agent("2", (10.0, 0.0), (5.0, 0.0))]
    table = characterize_scenario(make_scenario(agents))
    # A standing focal agent still has a velocity (zero), so its partners are described.
    assert present_groups(table) == ["leading"]
    assert social(table, "leading.current_closing_speed.value") == pytest.approx(-5.0)


def test_every_focal_agent_is_characterized_at_once():
    agents = [
        Agent("1", (0.0, 0.0), (10.0, 0.0)),
        Agent("2", (15.0, 0.0), (10.0, 0.0)),
        Agent("3", (15.0, 30.0), (0.0, -8.0)),
    ]
    together = characterize_scenario(make_scenario(agents, tracks_to_predict=(0, 1, 2)))
    for row in range(3):
        alone = characterize_scenario(make_scenario(agents, tracks_to_predict=(row,)))
        np.testing.assert_array_equal(together.social[row], alone.social[0])
        np.testing.assert_array_equal(together.ego[row], alone.ego[0])
    assert present_groups(together, 1) == ["trailing", "crossing_left"]


def test_pairs_without_a_partner_are_zero_and_the_others_as_in_a_full_grid():
    """Only pairs with a partner are computed; that must equal assembling every (agent, type) pair."""
    from longcomp_bench.features import social as social_module
    from longcomp_bench.features.history import AgentHistory
    from longcomp_bench.features.pipeline import select_focal_agents
    from longcomp_bench.features.vectors import GEOMETRY_GROUPS, GLOBAL, assemble_group, group_columns
    from longcomp_bench.synth import generate

    config = FeatureConfig()
    for scenario in generate(4, seed=3):
        history = AgentHistory.from_scenario(scenario, config)
        focal = select_focal_agents(scenario, "all")
        got = social_module.social_vectors(history, focal, config)
        # The full grid: every (focal agent, geometry type) pair, partner or not, assembled with its mask.
        captured = {}
        original = social_module._pair_features

        def spy(h, f, p, c, _original=original, _captured=captured):
            _captured["partner_rows"] = p
            return _original(h, f, p, c)

        social_module._pair_features = spy
        try:
            social_module.social_vectors(history, focal, config)
        finally:
            social_module._pair_features = original
        n, g = len(focal), len(GEOMETRY_TYPES)
        width = len(group_columns(GEOMETRY_GROUPS[0]))
        present = got[:, len(group_columns(GLOBAL)) :].reshape(n, g, width)[..., -1] == 1.0
        partner = np.zeros((n, g), dtype=np.int64)
        partner[present] = captured["partner_rows"]
        full = assemble_group(
            GEOMETRY_GROUPS[0],
            original(history, np.repeat(focal, g), partner.reshape(-1), config),
            present.reshape(-1),
            config.step_seconds,
        ).reshape(n, -1)
        np.testing.assert_array_equal(got[:, len(group_columns(GLOBAL)) :], full)
