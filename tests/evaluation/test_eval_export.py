"""The Argoverse 2 exports, read back by av2's own ``ChallengeSubmission.from_parquet`` of each layout's version.

av2 0.3.x is installed in the test environment (``make install``, ``--no-deps``); av2 0.2.x lives in
``$VENV/av2-0.2`` and is run in a subprocess with that folder first on ``PYTHONPATH``. Both are
skipped when absent.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from eval_testdata import make_gt, predictions_for

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.export import AV2_COLUMNS, export_av2
from longcomp_bench.evaluation.submission import Submission

AV2_02_DIR = Path(sys.prefix) / "av2-0.2"
# av2 0.3.6 sorts with pandas' deprecated inplace=True; that is av2's business, not a failure here.
pytestmark = pytest.mark.filterwarnings("ignore:The inplace keyword")


def _av2_03():
    module = pytest.importorskip("av2.datasets.motion_forecasting.eval.submission")
    version = importlib.metadata.version("av2")
    if not version.startswith("0.3."):
        pytest.skip(f"av2 {version} is installed, the av2-0.3 layout is read by av2 0.3.x")
    return module.ChallengeSubmission


def _with_probabilities(sub: Submission, probabilities: np.ndarray) -> Submission:
    return Submission(
        sub.scenario_id, sub.track_id, sub.trajectories, probabilities.astype(np.float32), sub.meta
    )


def _shared_per_scenario(sub: Submission, total: float = 0.9995, seed: int = 3) -> Submission:
    """Every agent of a scenario gets its scenario's vector: distinct values summing to ``total``
    (inside this package's 1e-3 tolerance, outside av2's)."""
    names, inverse = np.unique(sub.scenario_id, return_inverse=True)
    rng = np.random.default_rng(seed)
    per_scenario = rng.random((len(names), 6)) + 0.05
    per_scenario = per_scenario / per_scenario.sum(axis=1, keepdims=True) * total
    return _with_probabilities(sub, per_scenario[inverse])


def _expected(sub: Submission) -> tuple[np.ndarray, np.ndarray]:
    """What av2 must give back: probabilities / their float64 sum and trajectories[:, :, :60], both
    in descending probability."""
    p = sub.probabilities.astype(np.float64)
    p = p / p.sum(axis=1, keepdims=True)
    order = np.argsort(-p, axis=1, kind="stable")
    rows = np.arange(len(sub))[:, None]
    return p[rows, order], sub.trajectories.astype(np.float64)[rows, order, :60]


def test_av2_0_3_layout_is_rebuilt_exactly_by_av2_0_3(tmp_path):
    challenge_submission = _av2_03()
    sub = _shared_per_scenario(predictions_for(make_gt(30), None))
    assert not np.allclose(sub.probabilities.astype(np.float64).sum(axis=1), 1.0)  # av2 alone would refuse
    # Batches of 4 agents split scenarios (3 agents each) across batches.
    out = export_av2(sub.write(tmp_path / "parts", shard_size=7), tmp_path / "av2.parquet", batch_agents=4)
    table = pq.read_table(out)
    assert tuple(table.column_names) == AV2_COLUMNS and table.num_rows == len(sub) * 6
    read = challenge_submission.from_parquet(out)  # runs av2's own shape and sum checks
    probabilities, trajectories = _expected(sub)
    assert sorted(read.predictions) == sorted(set(sub.scenario_id))
    for row, (scenario_id, track_id) in enumerate(zip(sub.scenario_id, sub.track_id)):
        scenario_probabilities, tracks = read.predictions[scenario_id]
        np.testing.assert_array_equal(scenario_probabilities, probabilities[row])
        np.testing.assert_array_equal(tracks[str(track_id)], trajectories[row])
    assert sum(len(tracks) for _, tracks in read.predictions.values()) == len(sub)


def test_av2_0_3_refuses_scenarios_whose_agents_differ_and_writes_nothing(tmp_path):
    sub = _shared_per_scenario(predictions_for(make_gt(30), None))
    p = sub.probabilities.copy()
    p[7] = p[7][::-1]  # agent 7 (scenario scn00002) now disagrees with its scenario's other agents
    bad = _with_probabilities(sub, p)
    with pytest.raises(
        SubmissionError, match=r"1 scenarios have agents with different probabilities.*scn00002.*av2-0\.2"
    ):
        export_av2(bad, tmp_path / "av2.parquet", batch_agents=4)
    assert not (tmp_path / "av2.parquet").exists() and not list(tmp_path.iterdir())
    p[8] = p[8][::-1]  # also across a batch boundary: rows 7 (batch 1) and 8 (batch 2) vs row 6
    with pytest.raises(SubmissionError, match="scn00002"):
        export_av2(_with_probabilities(sub, p), tmp_path / "av2.parquet", batch_agents=7)


def test_av2_0_3_refuses_equal_probabilities_only_where_tracks_would_be_paired(tmp_path):
    challenge_submission = _av2_03()
    gt = make_gt(9)  # scenarios scn00000..scn00002, three agents each
    sub = predictions_for(gt, None)
    uniform = _with_probabilities(sub, np.full((len(sub), 6), 1 / 6))
    with pytest.raises(SubmissionError, match="equal probabilities for two modes"):
        export_av2(uniform, tmp_path / "av2.parquet")
    # One agent per scenario: equal values are harmless, each mode keeps its own probability.
    single = uniform.take(np.array([0, 3, 6]))
    out = export_av2(single, tmp_path / "single.parquet")
    read = challenge_submission.from_parquet(out)
    for row in range(len(single)):
        probabilities, tracks = read.predictions[single.scenario_id[row]]
        np.testing.assert_allclose(probabilities, 1 / 6, rtol=0, atol=1e-15)
        got = tracks[str(single.track_id[row])]
        want = single.trajectories[row, :, :60].astype(np.float64)
        # Same set of six trajectories (av2's unstable sort may order equal-probability modes freely).
        assert sorted(map(bytes, got)) == sorted(map(bytes, want))


def test_av2_0_2_layout_is_rebuilt_exactly_by_av2_0_2(tmp_path):
    if not (AV2_02_DIR / "av2").is_dir():
        pytest.skip(f"av2 0.2.x is not installed in {AV2_02_DIR} (make install puts it there)")
    pytest.importorskip("pandas")
    pytest.importorskip("upath")  # not needed by av2 0.2, but proves the main environment's reader deps
    sub = predictions_for(make_gt(30), None)  # every agent its own probabilities
    p = sub.probabilities.astype(np.float64) * 0.9995
    sub = _with_probabilities(sub, p)
    out = export_av2(sub, tmp_path / "av2.parquet", layout="av2-0.2", batch_agents=5)
    code = (
        "import json, sys, av2, numpy as np\n"
        "from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission\n"
        "read = ChallengeSubmission.from_parquet(sys.argv[1])\n"
        "rows = [(s, t, trajs.tolist(), probs.tolist()) for s, tracks in read.predictions.items()\n"
        "        for t, (trajs, probs) in tracks.items()]\n"
        "print(json.dumps({'av2': av2.__file__, 'rows': rows}))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(AV2_02_DIR), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", code, str(out)], capture_output=True, text=True, env=env, check=True
    )
    result = json.loads(done.stdout)
    assert Path(result["av2"]).is_relative_to(AV2_02_DIR)  # av2 0.2's reader, not the installed 0.3
    probabilities, trajectories = _expected(sub)
    by_key = {(s, int(t)): (np.array(trajs), np.array(probs)) for s, t, trajs, probs in result["rows"]}
    assert len(by_key) == len(sub)
    for row, key in enumerate(zip(sub.scenario_id, sub.track_id.tolist())):
        trajs, probs = by_key[key]
        np.testing.assert_array_equal(probs, probabilities[row])
        np.testing.assert_array_equal(trajs, trajectories[row])


def test_only_the_60_step_horizon_and_known_layouts_are_written(tmp_path):
    sub = predictions_for(make_gt(6), None)
    with pytest.raises(ConfigError, match=r"exactly 60 future steps.*horizon 80"):
        export_av2(sub, tmp_path / "av2.parquet", layout="av2-0.2", horizon=80)
    with pytest.raises(ConfigError, match="unknown av2 layout"):
        export_av2(sub, tmp_path / "av2.parquet", layout="av2-0.1")
    assert not (tmp_path / "av2.parquet").exists()
    out = export_av2(sub, tmp_path / "av2.parquet", layout="av2-0.2")
    assert len(pq.read_table(out).column("predicted_trajectory_x")[0].as_py()) == 60
