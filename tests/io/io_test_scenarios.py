"""Hand-built scenarios for the io tests: every field of the model set to a known value."""

from __future__ import annotations

import numpy as np

from longcomp_bench.io.scenario import (
    BoundarySegment,
    Lane,
    LaneNeighbor,
    MapFeatures,
    Polygon,
    Polyline,
    Scenario,
    StopSign,
    Tracks,
    TrafficLight,
)
from longcomp_bench.io.scenarionet import SD_TOP_LEVEL_KEY, SD_TRACKS_KEY


def make_tracks(num_steps: int, ids: list[str], types: list[str], seed: int = 0) -> Tracks:
    """Tracks moving on straight lines; track i is valid from step i on (all steps for i = 0)."""
    rng = np.random.default_rng(seed)
    count = len(ids)
    t = np.arange(num_steps, dtype=np.float64) * 0.1
    start = rng.uniform(-50, 50, size=(count, 1, 2))
    speed = rng.uniform(0, 10, size=(count, 1, 2))
    xy = start + speed * t[None, :, None]
    position = np.concatenate([xy, rng.uniform(-1, 1, size=(count, num_steps, 1))], axis=2)
    heading = np.arctan2(speed[..., 1], speed[..., 0]).repeat(num_steps, axis=1)
    velocity = np.broadcast_to(speed, (count, num_steps, 2)).copy()
    size = np.broadcast_to(rng.uniform(0.5, 5, size=(count, 1, 3)), (count, num_steps, 3)).copy()
    valid = np.arange(num_steps)[None, :] >= np.arange(count)[:, None]
    return Tracks(
        ids=np.asarray(ids, dtype=str),
        object_types=np.asarray(types, dtype=str),
        position=position,
        heading=heading,
        velocity=velocity,
        size=size,
        valid=valid,
    )


def full_scenario(num_steps: int = 12, scenario_id: str = "full0001") -> Scenario:
    """A scenario that uses every field of the model, including the round-trip extras."""
    ids = ["101", "7", "ego", "0042"]
    tracks = make_tracks(num_steps, ids, ["VEHICLE", "PEDESTRIAN", "CYCLIST", "UNSET"])
    boundary = BoundarySegment(0, 3, "ROAD_LINE_BROKEN_SINGLE_WHITE", "300")
    lanes = (
        Lane(
            id="200",
            lane_type="LANE_SURFACE_STREET",
            polyline=np.array([[0.0, 0.0, 0.1], [5.0, 0.0, 0.2], [10.0, 0.5, 0.3], [15.0, 1.0, 0.3]]),
            speed_limit_mph=25.0,
            entry_lanes=("201",),
            exit_lanes=("202", "lane-x"),
            left_neighbors=(LaneNeighbor("201", 0, 3, 1, 4, (boundary,)),),
            right_neighbors=(LaneNeighbor("202", 1, 2, 0, 1),),
            left_boundaries=(boundary,),
            right_boundaries=(BoundarySegment(0, 3, "UNKNOWN", "400"),),
            interpolating=True,
            extra={"width": np.full((4, 2), 1.75, dtype=np.float32), "polygon": [[0.0, 1.0], [15.0, 2.0]]},
        ),
        Lane(id="201", lane_type="LANE_FREEWAY", polyline=np.array([[0.0, 3.0, 0.0], [9.0, 3.0, 0.0]])),
        Lane(
            id="202",
            lane_type="LANE_SURFACE_UNSTRUCTURE",
            polyline=np.array([[0.0, -3.0, 0.0], [9.0, -3.0, 0.0]]),
            extra={"speed_limit_kmh": 100},
        ),
        Lane(
            id="lane-x",
            lane_type="LANE_BIKE_LANE",
            polyline=np.array([[20.0, 0.0, 0.0]]),
            speed_limit_mph=0.0,
        ),
    )
    road_lines = (
        Polyline("300", "ROAD_LINE_BROKEN_SINGLE_WHITE", np.array([[0.0, 1.5, 0.0], [15.0, 1.5, 0.0]])),
        Polyline("301", "UNKNOWN", np.array([[0.0, 9.0, 0.0], [1.0, 9.0, 0.0]]), extra={"note": "enum 0"}),
    )
    road_edges = (
        Polyline("400", "ROAD_EDGE_BOUNDARY", np.array([[0.0, -5.0, 0.0], [15.0, -5.0, 0.0]])),
        Polyline("401", "UNKNOWN", np.array([[0.0, 8.0, 0.0], [3.0, 8.0, 1.0]])),
    )
    square = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    scenario = Scenario(
        scenario_id=scenario_id,
        dataset="waymo",
        version="v1.2",
        timestamps=np.arange(num_steps, dtype=np.float64) * 0.1 + 0.0001,
        current_time_index=3,
        tracks=tracks,
        map=MapFeatures(
            lanes=lanes,
            road_lines=road_lines,
            road_edges=road_edges,
            stop_signs=(StopSign("500", np.array([14.0, 0.5, 0.2]), ("200", "lane-x")),),
            crosswalks=(Polygon("600", "CROSSWALK", square + 20),),
            speed_bumps=(Polygon("601", "SPEED_BUMP", square + 30, extra={"height_m": 0.1}),),
            driveways=(Polygon("602", "DRIVEWAY", square + 40),),
            other=(
                Polygon("700", "ROAD_EDGE_SIDEWALK", square + 50),
                Polyline("701", "GUARDRAIL", np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])),
                Polyline("702", "ROAD_LINE_SOLID_SINGLE_WHITE", np.array([[1.0, 1.0, 1.0]])),
            ),
        ),
        traffic_lights=(
            TrafficLight(
                lane_id="200",
                stop_point=np.array([14.5, 0.5, 0.2]),
                states=np.array(["LANE_STATE_STOP"] * 4 + [""] * 4 + ["LANE_STATE_GO"] * (num_steps - 8)),
            ),
            TrafficLight(
                lane_id="201",
                stop_point=np.array([9.0, 3.0, 0.0]),
                states=np.array(["TRAFFIC_LIGHT_RED"] * num_steps),
                extra={"metadata": {"source": "hand"}, "sd_key": "signal-201"},
            ),
        ),
        sdc_index=2,
        tracks_to_predict=np.array([0, 1], dtype=np.int64),
        tracks_to_predict_difficulty=np.array([2, 0], dtype=np.int64),
        objects_of_interest=("101", "ego"),
        extra_metadata={
            "source_file": "training.tfrecord-00000-of-01000",
            "coordinate": "right-handed",  # differs from the writer's default for waymo
            "nested": {"a": [1, 2.5, None, True], "b": np.arange(3)},
            SD_TRACKS_KEY: {
                "7": {
                    "metadata": {"type": "human.pedestrian.adult", "original_id": "abc"},
                    "state": {"steering": np.linspace(0, 1, num_steps)},
                },
            },
            SD_TOP_LEVEL_KEY: {"converter": "hand"},
        },
    )
    return scenario
