"""Realism: summary statistics of generated data fall within broad bands of real WOMD logs.

The real samples (``../shared/data``) are one raw WOMD scenario and one ScenarioNet-converted
WOMD log; the test is skipped when they are absent. Bands are broad on purpose: the reference
is two scenes, not the whole dataset.
"""

from __future__ import annotations

import math

import pytest
from conftest import shared_path
from synth_helpers import scenarios

from longcomp_bench.synth.realism import markdown_table, summarize


@pytest.fixture(scope="module")
def real() -> dict[str, float]:
    from longcomp_bench.io.database import read_database
    from longcomp_bench.io.womd import read_womd_tfrecord

    womd = list(read_womd_tfrecord(shared_path("womd_raw", "motion_data_one_scenario.tfrecord")))
    overpass = list(read_database(shared_path("scenarionet", "overpass")))
    return summarize(womd + overpass)


@pytest.fixture(scope="module")
def raw_womd() -> dict[str, float]:
    from longcomp_bench.io.womd import read_womd_tfrecord

    return summarize(read_womd_tfrecord(shared_path("womd_raw", "motion_data_one_scenario.tfrecord")))


@pytest.fixture(scope="module", params=["v1", "v2"])
def synthetic(request: pytest.FixtureRequest) -> dict[str, float]:
    """Both generator versions face the same bands."""
    return summarize(scenarios(48, generator=request.param))


def within(value: float, ref: float, factor: float) -> bool:
    return ref / factor <= value <= ref * factor


def test_type_mix_and_stationary_share(synthetic: dict, raw_womd: dict) -> None:
    # The raw WOMD scene has all three types (the overpass log holds vehicles only).
    for kind, tol in (("VEHICLE", 0.15), ("PEDESTRIAN", 0.12), ("CYCLIST", 0.04)):
        assert abs(synthetic[f"share.{kind}"] - raw_womd[f"share.{kind}"]) < tol, kind
        assert synthetic[f"share.{kind}"] > 0
    assert abs(synthetic["stationary.VEHICLE"] - raw_womd["stationary.VEHICLE"]) < 0.2
    assert abs(synthetic["stationary.PEDESTRIAN"] - raw_womd["stationary.PEDESTRIAN"]) < 0.3


def test_speed_quantiles_per_type(synthetic: dict, real: dict, raw_womd: dict) -> None:
    for q in (75, 90, 99):
        assert within(synthetic[f"speed.VEHICLE.q{q}"], real[f"speed.VEHICLE.q{q}"], 1.6), q
    for q in (25, 50, 75, 90):
        assert within(synthetic[f"speed.PEDESTRIAN.q{q}"], raw_womd[f"speed.PEDESTRIAN.q{q}"], 2.0), q
    for q in (50, 90):
        assert within(synthetic[f"speed.CYCLIST.q{q}"], raw_womd[f"speed.CYCLIST.q{q}"], 3.0), q


def test_acceleration_and_yaw_rate_quantiles(synthetic: dict, real: dict) -> None:
    for name in ("accel", "yaw_rate"):
        for q in (50, 90):
            assert within(synthetic[f"{name}.q{q}"], real[f"{name}.q{q}"], 2.5), (name, q)
        assert within(synthetic[f"{name}.q99"], real[f"{name}.q99"], 4.0), name


def test_agents_and_map_features_per_scenario(synthetic: dict, real: dict) -> None:
    assert within(synthetic["tracks_per_scenario"], real["tracks_per_scenario"], 2.0)
    for kind in ("lane", "road_line", "road_edge", "crosswalk"):
        assert within(synthetic[f"map.{kind}"], real[f"map.{kind}"], 3.0), kind
    for kind in ("stop_sign", "speed_bump", "driveway"):
        assert synthetic[f"map.{kind}"] > 0, kind
        assert within(synthetic[f"map.{kind}"], real[f"map.{kind}"], 10.0), kind


def test_summary_table_renders(synthetic: dict) -> None:
    table = markdown_table({"synthetic": synthetic})
    assert table.startswith("| statistic |") and "speed.VEHICLE.q50" in table
    assert all(math.isfinite(v) for k, v in synthetic.items() if k.startswith(("share", "map", "tracks")))
