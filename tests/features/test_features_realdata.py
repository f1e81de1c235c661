"""Every real sample (WOMD TFRecord, ScenarioNet WOMD and nuScenes, UniTraj nuScenes windows) characterizes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path
from features_builders import check_table

from longcomp_bench.features import characterize_database, characterize_scenario, read_features
from longcomp_bench.io.database import read_database
from longcomp_bench.parallel import SequentialExecutor


def test_womd_tfrecord(womd_tfrecord):
    from longcomp_bench.io.womd import read_womd_tfrecord

    (scenario,) = list(read_womd_tfrecord(womd_tfrecord))
    table = characterize_scenario(scenario)
    check_table(table)
    expected = [int(scenario.tracks.ids[r]) for r in scenario.tracks_to_predict]
    assert table.track_id.tolist() == expected
    everyone = characterize_scenario(scenario, agents="all")
    check_table(everyone)
    assert len(everyone) > 30
    # The real map exercises every ego group, and most agents find a lane.
    valid = everyone.ego[:, [i for i, c in enumerate(everyone.ego_schema.columns) if c.kind == "valid"]]
    assert (valid.max(axis=0) == 1).all()
    assert valid[:, everyone.ego_schema.groups.index("lane")].mean() > 0.5
    by_track = dict(zip(everyone.track_id.tolist(), range(len(everyone))))
    for row, track in enumerate(table.track_id.tolist()):
        np.testing.assert_array_equal(table.ego[row], everyone.ego[by_track[track]])
        np.testing.assert_array_equal(table.social[row], everyone.social[by_track[track]])


@pytest.mark.parametrize("folder", ["scenarionet", "unitraj_nuscenes"])
def test_scenarionet_samples(folder: str):
    db = read_database(shared_path(folder))
    rows = 0
    for scenario in db:
        for agents in ("tracks_to_predict", "all"):
            table = characterize_scenario(scenario, agents=agents, validate=False)
            check_table(table)
            rows += len(table)
    assert rows > 0


def test_database_job_on_real_samples(tmp_path):
    root = shared_path("scenarionet")
    out = characterize_database(
        root,
        tmp_path / "features",
        agents="all",
        executor=SequentialExecutor(progress=False),
        scenarios_per_shard=4,
    )
    table = read_features(out)
    check_table(table)
    assert set(table.scenario_id.tolist()) == set(read_database(root).scenario_ids)
