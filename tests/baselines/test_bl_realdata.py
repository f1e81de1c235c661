"""The baselines and the cache on real samples (skipped when ../shared/data is absent)."""

from __future__ import annotations

import numpy as np
from conftest import shared_path

from longcomp_bench.baselines.common import InMemoryScenarios
from longcomp_bench.baselines.cv import ConstantVelocity
from longcomp_bench.baselines.kalman import KalmanBaseline
from longcomp_bench.baselines.mtr.data import AgentCentricDataset, build_cache
from longcomp_bench.parallel import SequentialExecutor


def test_womd_scenario_through_every_baseline_input(tmp_path):
    from longcomp_bench.io.womd import read_womd_tfrecord

    scenario = next(iter(read_womd_tfrecord(shared_path("womd_raw", "motion_data_one_scenario.tfrecord"))))
    tid = scenario.tracks.int_ids()[scenario.tracks_to_predict]
    sid = np.full(len(tid), scenario.scenario_id)
    source = InMemoryScenarios((scenario,))
    for forecaster in (ConstantVelocity(), KalmanBaseline()):
        preds = forecaster.predict(source, sid, tid)
        assert np.isfinite(preds.trajectories).all()
        np.testing.assert_allclose(preds.probabilities.sum(1), 1.0, atol=1e-6)
    root = build_cache([scenario], sid, tid, tmp_path / "cache", executor=SequentialExecutor(progress=False))
    ds = AgentCentricDataset(root)
    batch = ds[np.arange(len(ds))]
    assert len(ds) == len(tid) == 3
    for name, value in batch.items():
        assert np.isfinite(value.numpy().astype(np.float64)).all(), name
    # A real WOMD map fills the 512 pieces; every focal agent sits at its own origin.
    assert batch["map_mask"].sum(1).min() == 512
    np.testing.assert_allclose(batch["agent_features"][:, 0, -1, :2].numpy(), 0.0, atol=1e-3)
    assert batch["future_valid"].any(1).all()
    kalman = ds.column("kalman")
    assert ((kalman >= 0) | (kalman == -1)).all()


def test_nuscenes_windows_give_intention_points(tmp_path):
    """nuScenes futures end before 8 s: the intention points use each agent's last valid step."""
    from longcomp_bench.baselines.mtr.model import fit_intention_points
    from longcomp_bench.io.database import read_database

    scenarios = list(read_database(shared_path("unitraj_nuscenes")))
    sid = np.concatenate([np.full(len(s.tracks_to_predict), s.scenario_id) for s in scenarios])
    tid = np.concatenate([s.tracks.int_ids()[s.tracks_to_predict] for s in scenarios])
    root = build_cache(scenarios, sid, tid, tmp_path / "cache", executor=SequentialExecutor(progress=False))
    ds = AgentCentricDataset(root)
    valid = ds.column("future_valid")
    assert not valid[:, -1].any() and valid.any(1).all()  # the case MTR's final-step rule cannot fit
    endpoints, types = ds.endpoints()
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    np.testing.assert_array_equal(endpoints, ds.column("future_xy")[np.arange(len(ds)), last])
    points = fit_intention_points(endpoints, types, 8)
    assert points.shape == (3, 8, 2) and np.isfinite(points).all()
