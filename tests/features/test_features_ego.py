"""Ego features on hand-made scenarios with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from features_builders import (
    CURRENT,
    DT,
    NUM_STEPS,
    Agent,
    MapSpec,
    column,
    light,
    make_scenario,
    square,
    stop_sign,
    straight_lane,
)

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.features import characterize_scenario, ego_schema
from longcomp_bench.io.scenario import MPH_TO_MPS, Scenario, Tracks


def ego(table, name: str) -> float:
    return float(column(table, "ego", name)[0])


def group_is_zero(table, group: str) -> bool:
    return bool((table.ego[0, table.ego_schema.group_slice(group)] == 0).all())


def test_stop_sign_20_m_ahead():
    scenario = make_scenario(
        [Agent("7", (100.0, -40.0), (8.0, 0.0))], MapSpec(stop_signs=[stop_sign("s", (120.0, -40.0))])
    )
    table = characterize_scenario(scenario)
    assert ego(table, "stop_sign_closest.distance.value") == pytest.approx(20.0)
    assert ego(table, "stop_sign_ahead.distance.value") == pytest.approx(20.0)
    assert ego(table, "stop_sign_ahead.bearing_cos.value") == pytest.approx(1.0)
    assert ego(table, "stop_sign_ahead.bearing_sin.value") == pytest.approx(0.0)
    assert ego(table, "stop_sign_ahead.x.value") == pytest.approx(20.0)
    assert ego(table, "stop_sign_ahead.valid.value") == 1.0
    # Approaching at 8 m/s over 1 s of history: 28 m down to 20 m.
    assert ego(table, "stop_sign_ahead.distance_history.max") == pytest.approx(28.0, abs=1e-4)
    assert ego(table, "stop_sign_ahead.distance_history.slope") == pytest.approx(-8.0, abs=1e-4)
    assert group_is_zero(table, "crosswalk_closest") and group_is_zero(table, "traffic_light_ahead")


def test_closest_and_closest_ahead_differ():
    scenario = make_scenario(
        [Agent("1", (0.0, 0.0), (0.0, 5.0))],  # heading north
        MapSpec(stop_signs=[stop_sign("behind", (0.0, -5.0)), stop_sign("ahead", (3.0, 20.0))]),
    )
    table = characterize_scenario(scenario)
    assert ego(table, "stop_sign_closest.distance.value") == pytest.approx(5.0)
    assert ego(table, "stop_sign_closest.bearing_cos.value") == pytest.approx(-1.0)  # straight behind
    assert ego(table, "stop_sign_closest.bearing_sin.value") == pytest.approx(0.0, abs=1e-7)
    assert ego(table, "stop_sign_ahead.distance.value") == pytest.approx(np.hypot(3.0, 20.0))
    assert ego(table, "stop_sign_ahead.x.value") == pytest.approx(20.0)
    assert ego(table, "stop_sign_ahead.y.value") == pytest.approx(-3.0)  # east of a north-bound agent: right


def test_no_device_ahead():
    scenario = make_scenario(
        [Agent("1", (0.0, 0.0), (5.0, 0.0))], MapSpec(stop_signs=[stop_sign("s", (-10.0, 0.0))])
    )
    table = characterize_scenario(scenario)
    assert ego(table, "stop_sign_closest.valid.value") == 1.0
    assert group_is_zero(table, "stop_sign_ahead")


def test_speed_limit_compliance_plus_five():
    limit_mph = 25.0
    speed = limit_mph * MPH_TO_MPS + 5.0
    lane = straight_lane(
        "L", (-200.0, 0.0), (200.0, 0.0), speed_limit_mph=limit_mph, lane_type="LANE_FREEWAY"
    )
    table = characterize_scenario(
        make_scenario([Agent("1", (0.0, 1.0), (speed, 0.0))], MapSpec(lanes=[lane]))
    )
    assert ego(table, "speed_limit.current_compliance.value") == pytest.approx(5.0, abs=1e-5)
    assert ego(table, "speed_limit.compliance.mean") == pytest.approx(5.0, abs=1e-5)
    assert ego(table, "speed_limit.limit.value") == pytest.approx(limit_mph * MPH_TO_MPS, abs=1e-5)
    assert ego(table, "lane.lane_type.=FREEWAY") == 1.0
    assert ego(table, "lane.lateral_offset.value") == pytest.approx(1.0)
    assert ego(table, "lane.distance_to_lane_end.value") == pytest.approx(200.0)
    assert ego(table, "lane.s.min") == pytest.approx(-speed, abs=1e-4)
    assert ego(table, "lane.d.mean") == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("limit_mph", [float("nan"), 0.0])
def test_unknown_speed_limit_is_an_absent_group(limit_mph: float):
    lane = straight_lane("L", (-200.0, 0.0), (200.0, 0.0), speed_limit_mph=limit_mph)
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (10.0, 0.0))], MapSpec(lanes=[lane])))
    assert ego(table, "lane.valid.value") == 1.0
    assert ego(table, "lane.lane_type.=SURFACE_STREET") == 1.0
    assert group_is_zero(table, "speed_limit")


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        ("LANE_STATE_STOP", "RED"),
        ("LANE_STATE_ARROW_STOP", "RED"),
        ("LANE_STATE_GO", "GREEN"),
        ("LANE_STATE_ARROW_CAUTION", "YELLOW"),
        ("LANE_STATE_UNKNOWN", "UNKNOWN"),
    ],
)
def test_signal_state_of_the_assigned_lane(raw: str, expected: str):
    lanes = [straight_lane("L", (-200.0, 0.0), (200.0, 0.0)), straight_lane("M", (-200.0, 3.5), (200.0, 3.5))]
    spec = MapSpec(
        lanes=lanes, lights=[light("L", raw, (30.0, 0.0)), light("M", "LANE_STATE_GO", (30.0, 3.5))]
    )
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.2), (10.0, 0.0))], spec))
    assert ego(table, f"traffic_light_state.state.={expected}") == 1.0
    assert ego(table, "traffic_light_state.valid.value") == 1.0
    assert (
        sum(ego(table, f"traffic_light_state.state.={c}") for c in ("UNKNOWN", "RED", "YELLOW", "GREEN"))
        == 1.0
    )
    assert ego(table, "traffic_light_ahead.distance.value") == pytest.approx(np.hypot(30.0, 0.2), abs=1e-5)
    assert ego(table, f"traffic_light_ahead.state.={expected}") == 1.0  # the nearer of the two stop points


def test_signal_on_the_lane_after_the_stop_line():
    # As in WOMD, the signal controls the lane that starts at the stop line, not the approach lane.
    lanes = [
        straight_lane("A", (-200.0, 0.0), (0.0, 0.0), exit=("J",)),
        straight_lane("J", (0.0, 0.0), (30.0, 0.0), entry=("A",)),
    ]
    spec = MapSpec(lanes=lanes, lights=[light("J", "LANE_STATE_STOP", (0.0, 0.0))])
    table = characterize_scenario(make_scenario([Agent("1", (-25.0, 0.0), (10.0, 0.0))], spec))
    assert group_is_zero(table, "traffic_light_state")
    assert ego(table, "traffic_light_ahead.distance.value") == pytest.approx(25.0)
    assert ego(table, "traffic_light_ahead.state.=RED") == 1.0
    past = characterize_scenario(make_scenario([Agent("1", (5.0, 0.0), (10.0, 0.0))], spec))
    assert ego(past, "traffic_light_state.state.=RED") == 1.0
    assert group_is_zero(past, "traffic_light_ahead") and ego(past, "traffic_light_closest.state.=RED") == 1.0


def test_signal_elsewhere_only_is_an_absent_state():
    lanes = [
        straight_lane("L", (-200.0, 0.0), (200.0, 0.0)),
        straight_lane("M", (-200.0, 30.0), (200.0, 30.0)),
    ]
    spec = MapSpec(lanes=lanes, lights=[light("M", "LANE_STATE_STOP", (30.0, 30.0))])
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (10.0, 0.0))], spec))
    assert group_is_zero(table, "traffic_light_state")
    assert ego(table, "traffic_light_closest.valid.value") == 1.0


def test_crosswalk_inside_and_ahead():
    spec = MapSpec(
        crosswalks=[square("c1", "CROSSWALK", (0.0, 0.0), 2.0), square("c2", "CROSSWALK", (30.0, 0.0), 2.0)],
        speed_bumps=[square("b", "SPEED_BUMP", (-20.0, 0.0), 1.0)],
    )
    table = characterize_scenario(
        make_scenario([Agent("1", (0.5, 0.0), (1.2, 0.0), object_type="PEDESTRIAN")], spec)
    )
    assert ego(table, "crosswalk_closest.distance.value") == 0.0
    # The agent's own crosswalk has its centre behind it: the one ahead is c2, 27.5 m to its edge.
    assert ego(table, "crosswalk_ahead.distance.value") == pytest.approx(27.5)
    assert ego(table, "speed_bump_closest.distance.value") == pytest.approx(19.5)
    assert group_is_zero(table, "speed_bump_ahead")


def test_kinematics_on_a_circle():
    radius, speed = 20.0, 10.0
    omega = speed / radius
    t = (np.arange(NUM_STEPS) - CURRENT) * DT
    theta = omega * t
    position = np.stack([radius * np.sin(theta), radius * (1 - np.cos(theta)), 0 * t], axis=-1)[None]
    heading = theta[None]
    tracks = Tracks(
        ids=np.array(["5"]),
        object_types=np.array(["VEHICLE"]),
        position=position,
        heading=heading,
        velocity=np.zeros((1, NUM_STEPS, 2)),
        size=np.ones((1, NUM_STEPS, 3)),
        valid=np.ones((1, NUM_STEPS), dtype=bool),
    )
    scenario = Scenario(
        "circle",
        "hand",
        np.arange(NUM_STEPS) * DT,
        CURRENT,
        tracks,
        tracks_to_predict=np.array([0]),
        tracks_to_predict_difficulty=np.array([0]),
    )
    table = characterize_scenario(scenario)
    # Finite differences see chords: central ones (9 inner steps) span 2 steps, one-sided ones (2 ends) 1 step.
    inner = radius * np.sin(omega * DT) / DT
    end = 2 * radius * np.sin(omega * DT / 2) / DT
    assert ego(table, "kinematics.speed.mean") == pytest.approx((9 * inner + 2 * end) / 11, rel=1e-6)
    assert ego(table, "kinematics.yaw_rate.mean") == pytest.approx(omega, rel=1e-6)
    assert ego(table, "kinematics.curvature.mean") == pytest.approx(
        (9 * omega / inner + 2 * omega / end) / 11, rel=1e-6
    )
    assert ego(table, "kinematics.curvature.mean") == pytest.approx(1 / radius, rel=1e-3)
    assert ego(table, "kinematics.heading.min") == pytest.approx(-omega * 1.0, rel=1e-4)
    # A left turn: the circle bends towards its centre on the left, behind as well as ahead.
    assert ego(table, "kinematics.y.max") == pytest.approx(radius * (1 - np.cos(omega * 1.0)), rel=1e-5)
    # Centripetal acceleration v^2 / R, pointing at the centre, seen in the fixed final frame.
    centripetal = 2 * radius * (1 - np.cos(omega * DT)) / DT**2
    history_theta = theta[: CURRENT + 1].copy()
    history_theta[0], history_theta[-1] = (
        history_theta[1],
        history_theta[-2],
    )  # run ends use the inner stencil
    assert centripetal == pytest.approx(speed**2 / radius, rel=1e-3)
    assert ego(table, "kinematics.ay.mean") == pytest.approx(
        centripetal * np.cos(history_theta).mean(), rel=1e-4
    )
    assert ego(table, "kinematics.ax.mean") == pytest.approx(
        -centripetal * np.sin(history_theta).mean(), rel=1e-4
    )
    assert ego(table, "kinematics.path_length.value") == pytest.approx(end * 1.0, rel=1e-5)


def test_stationary_agent_has_no_curvature():
    table = characterize_scenario(make_scenario([Agent("1", (5.0, 5.0), (0.0, 0.0), heading=1.0)]))
    assert ego(table, "kinematics.valid.value") == 1.0
    assert ego(table, "kinematics.curvature.max") == 0.0
    assert ego(table, "kinematics.speed.max") == 0.0


def test_history_gap_is_interpolated():
    valid = np.ones(NUM_STEPS, dtype=bool)
    valid[3:8] = False
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (4.0, 0.0), valid=valid)]))
    full = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (4.0, 0.0))]))
    np.testing.assert_allclose(table.ego, full.ego, atol=1e-5)


def test_short_history_gives_valid_bits_zero():
    valid = np.zeros(NUM_STEPS, dtype=bool)
    valid[CURRENT:] = True  # first seen now
    lane = straight_lane("L", (-100.0, 0.0), (100.0, 0.0), speed_limit_mph=30.0)
    scenario = make_scenario(
        [Agent("1", (0.0, 0.0), (10.0, 0.0), valid=valid), Agent("2", (10.0, 0.0), (10.0, 0.0))],
        MapSpec(lanes=[lane], stop_signs=[stop_sign("s", (20.0, 0.0))]),
    )
    table = characterize_scenario(scenario)
    for group in ("kinematics", "speed_limit"):
        assert group_is_zero(table, group)
    assert ego(table, "lane.valid.value") == 1.0  # the final pose alone places it on the lane
    assert ego(table, "stop_sign_ahead.distance.value") == pytest.approx(20.0)
    social = table.social[0]
    assert (social[table.social_schema.group_slice("leading")] == 0).all()
    assert table.kalman[0].tolist() == [-1.0, -1.0, -1.0]
    assert table.difficulty_class[0] == "none"


def test_not_valid_now_gives_all_zero():
    valid = np.ones(NUM_STEPS, dtype=bool)
    valid[CURRENT] = False
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (10.0, 0.0), valid=valid)]))
    assert (table.ego == 0).all() and (table.social == 0).all()


def test_missing_map_gives_zero_map_groups():
    table = characterize_scenario(make_scenario([Agent("1", (0.0, 0.0), (10.0, 0.0))]))
    for group in ego_schema().groups:
        if group != "kinematics":
            assert group_is_zero(table, group), group
    assert ego(table, "kinematics.valid.value") == 1.0


def test_degenerate_map_elements_do_not_fail():
    from longcomp_bench.io.scenario import Lane, Polygon

    lanes = [
        Lane(id="dot", lane_type="LANE_SURFACE_STREET", polyline=np.zeros((1, 3))),
        Lane(id="dup", lane_type="LANE_SURFACE_STREET", polyline=np.array([[5.0, 0, 0], [5.0, 0, 0]])),
        Lane(
            id="ok",
            lane_type="LANE_UNKNOWN",
            polyline=np.array([[-50.0, 0, 0], [50.0, 0, 0]]),
            entry_lanes=("missing",),
            exit_lanes=("dup",),
        ),
    ]
    spec = MapSpec(
        lanes=lanes,
        crosswalks=[
            Polygon("two", "CROSSWALK", np.array([[1.0, 1, 0], [2.0, 2, 0]])),
            Polygon("none", "CROSSWALK", np.zeros((0, 3))),
        ],
        lights=[light("not-a-lane", "LANE_STATE_GO", (3.0, 0.0))],
    )
    scenario = make_scenario([Agent("1", (0.0, 0.5), (3.0, 0.0))], spec)
    with pytest.raises(ScenarioFormatError, match="'hand'.*crosswalk 'none'"):  # the validator's view
        characterize_scenario(scenario)
    table = characterize_scenario(scenario, validate=False)  # the features' view: no crash
    assert np.isfinite(table.ego).all()
    assert ego(table, "lane.valid.value") == 1.0 and ego(table, "lane.lane_type.=UNDEFINED") == 1.0
    assert ego(table, "lane.s.min") == pytest.approx(-3.0, abs=1e-6)  # the straight 2-point lane, resampled
    assert ego(table, "crosswalk_closest.distance.value") == pytest.approx(np.hypot(1.0, 0.5))
    assert group_is_zero(table, "traffic_light_state")
    assert ego(table, "traffic_light_ahead.state.=GREEN") == 1.0
