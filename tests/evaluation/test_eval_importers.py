"""``import_predictions`` / ``longcomp import-predictions``: MTR and UniTraj dumps built the way their code builds them.

The dumps follow MTR's ``generate_prediction_dicts`` (``mtr/datasets/waymo/waymo_dataset.py``:
agent-frame decoder output rotated by the agent's heading and shifted to its position; one inner
list per scene, pickled by ``tools/eval_utils/eval_utils.py``) and UniTraj's
``compute_official_evaluation`` (the same transform plus ``map_center``; a flat list with string
track ids and integer types). Ground truth comes from a generated database.
"""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from longcomp_bench.cli.main import main
from longcomp_bench.errors import SubmissionError
from longcomp_bench.evaluation.api import file_sha256
from longcomp_bench.evaluation.importers import import_predictions
from longcomp_bench.io.database import write_database
from longcomp_bench.io.scenario import track_id_to_int
from longcomp_bench.synth import generate

META = dict(
    dataset="longcomp-synth",
    setting="closed_world",
    split="test_unseen",
    method="m",
    manifest_sha256="ab" * 32,
)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Three generated scenarios, their database and manifest, and global-frame forecasts of their focal agents."""
    root = tmp_path_factory.mktemp("import")
    scenarios = list(generate(3, seed=5))
    db = write_database(scenarios, root / "db", progress=False)
    rows = []
    for s in scenarios:
        for r in s.tracks_to_predict.tolist():
            rows.append((s, r))
    n = len(rows)
    manifest = pa.table(
        {
            "scenario_id": [s.scenario_id for s, _ in rows],
            "track_id": pa.array([track_id_to_int(str(s.tracks.ids[r])) for s, r in rows], pa.int64()),
            "object_type": [str(s.tracks.object_types[r]) for s, r in rows],
            "split": ["test_unseen"] * n,
            "c_e": ["V/0"] * n,
            "c_s": ["V/1"] * n,
            "kalman_2s": [0.5] * n,
            "kalman_4s": [1.0] * n,
            "kalman_6s": [2.0] * n,
            "kalman_mean": [1.0] * n,
            "difficulty_class": ["easy"] * n,
        }
    )
    pq.write_table(manifest, root / "m.parquet")
    rng = np.random.default_rng(0)
    gt = np.stack([_gt_trajs(s, r) for s, r in rows])  # (n, 91, 10) as both codebases store it
    now = gt[:, 10, :2]
    # Global forecasts that start near the current position, as a trained model's do.
    steps = np.arange(1, 81)[None, None, :, None] * 0.1
    velocity = rng.normal(0, 5, size=(n, 8, 1, 2))
    forecasts = now[:, None, None, :] + velocity * steps + rng.normal(0, 0.05, size=(n, 8, 80, 2))
    scores = rng.random((n, 8)).astype(np.float32) * 0.3  # softmax over 64 queries, 8 kept: no unit sum
    return {
        "root": root,
        "db": db,
        "rows": rows,
        "gt": gt,
        "forecasts": forecasts.astype(np.float32),
        "scores": scores,
        "manifest": root / "m.parquet",
    }


def _gt_trajs(scenario, row: int) -> np.ndarray:
    """(91, 10) [x, y, z, l, w, h, heading, vx, vy, valid] of one track, as obj_trajs_full holds it."""
    t = scenario.tracks
    out = np.concatenate(
        [
            t.position[row],
            t.size[row],
            t.heading[row][:, None],
            t.velocity[row],
            t.valid[row][:, None].astype(np.float64),
        ],
        axis=1,
    )
    return np.nan_to_num(out).astype(np.float32)


def _to_agent_frame(points: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """What the decoder outputs: global points in each agent's frame at its current step."""
    x0, y0, heading = gt[:, 10, 0], gt[:, 10, 1], gt[:, 10, 6]
    dx, dy = points[..., 0] - x0[:, None, None], points[..., 1] - y0[:, None, None]
    c, s = np.cos(heading)[:, None, None], np.sin(heading)[:, None, None]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def _rotate_points_along_z(points: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """MTR's common_utils.rotate_points_along_z on (N, P, C) points (x, y rotated by +angle)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x, y = points[..., 0], points[..., 1]
    return np.concatenate([np.stack([x * c - y * s, x * s + y * c], -1), points[..., 2:]], axis=-1)


def _decoder_to_world(agent: np.ndarray, gt: np.ndarray, map_center: np.ndarray | None = None) -> np.ndarray:
    """generate_prediction_dicts / compute_official_evaluation: rotate by the heading, add the centre."""
    n, k, t, _ = agent.shape
    center = gt[:, 10]  # center_objects_world
    world = _rotate_points_along_z(agent.reshape(n, k * t, 2), center[:, 6]).reshape(n, k, t, 2)
    world = world + center[:, None, None, 0:2]
    if map_center is not None:
        world = world + map_center[:, None, None, 0:2]
    return world.astype(np.float32)


def mtr_dump(world: dict, path: Path, *, frame: str = "global", steps: int = 80, modes: int = 8) -> Path:
    agent = _to_agent_frame(world["forecasts"].astype(np.float64), world["gt"])[:, :modes, :steps]
    trajs = _decoder_to_world(agent, world["gt"]) if frame == "global" else agent.astype(np.float32)
    scenes: dict[str, list] = {}
    for i, (scenario, row) in enumerate(world["rows"]):
        scenes.setdefault(scenario.scenario_id, []).append(
            {
                "scenario_id": np.str_(scenario.scenario_id),
                "pred_trajs": trajs[i],
                "pred_scores": world["scores"][i, :modes],
                "object_id": np.int64(int(scenario.tracks.ids[row])),
                "object_type": "TYPE_" + str(scenario.tracks.object_types[row]),
                "gt_trajs": world["gt"][i],
                "track_index_to_predict": np.int64(row),
            }
        )
    path.write_bytes(pickle.dumps(list(scenes.values())))
    return path


def unitraj_dump(world: dict, path: Path, *, past_len: int = 11, future_len: int = 80) -> Path:
    n = len(world["rows"])
    gt_full = world["gt"]
    gt = (
        gt_full[:, 10 - (past_len - 1) : 11 + future_len]
        if past_len <= 11
        else np.pad(gt_full, ((0, 0), (past_len - 11, 0), (0, 0)))[:, : past_len + future_len]
    )
    agent = _to_agent_frame(world["forecasts"].astype(np.float64), gt_full)[:, :6, :future_len]
    trajs = _decoder_to_world(agent, gt_full, map_center=np.zeros((n, 3)))
    pred_dicts = [
        {
            "scenario_id": scenario.scenario_id,
            "pred_trajs": trajs[i],
            "pred_scores": world["scores"][i, :6],
            "object_id": str(scenario.tracks.ids[row]),
            "object_type": 1,
            "gt_trajs": gt[i],
            "track_index_to_predict": np.int64(row),
        }
        for i, (scenario, row) in enumerate(world["rows"])
    ]
    path.write_bytes(pickle.dumps(pred_dicts))
    return path


def _expected(world: dict, modes: int) -> tuple[np.ndarray, np.ndarray]:
    """The 6 highest-scoring modes, in descending score, with scores / their sum."""
    scores = world["scores"][:, :modes].astype(np.float64)
    order = np.argsort(-scores, axis=1, kind="stable")[:, :6]
    rows = np.arange(len(scores))[:, None]
    kept = scores[rows, order]
    return world["forecasts"][:, :modes][rows, order], kept / kept.sum(axis=1, keepdims=True)


def test_mtr_result_pkl_becomes_the_submission(world, tmp_path: Path) -> None:
    sub = import_predictions(mtr_dump(world, tmp_path / "result.pkl"), "mtr", **META)
    trajectories, probabilities = _expected(world, 8)
    assert sub.trajectories.shape == (len(world["rows"]), 6, 80, 2) and sub.trajectories.dtype == np.float32
    np.testing.assert_allclose(
        sub.trajectories, trajectories, atol=1e-3
    )  # float32 round trip of the transform
    np.testing.assert_allclose(sub.probabilities, probabilities, rtol=1e-6)
    assert [(s, int(t)) for s, t in zip(sub.scenario_id, sub.track_id)] == [
        (s.scenario_id, int(s.tracks.ids[r])) for s, r in world["rows"]
    ]
    assert sub.meta.extra["imported_from"] == "mtr"
    sub.validate()


def test_unitraj_pred_dicts_become_the_submission(world, tmp_path: Path) -> None:
    sub = import_predictions(unitraj_dump(world, tmp_path / "pred_dicts.pkl"), "unitraj", **META)
    trajectories, probabilities = _expected(world, 6)
    np.testing.assert_allclose(sub.trajectories, trajectories, atol=1e-3)
    np.testing.assert_allclose(sub.probabilities, probabilities, rtol=1e-6)
    assert sub.track_id.tolist() == [track_id_to_int(str(s.tracks.ids[r])) for s, r in world["rows"]]


def test_agent_frame_dumps_are_detected_and_converted(world, tmp_path: Path) -> None:
    dump = mtr_dump(world, tmp_path / "agent.pkl", frame="agent")
    with pytest.raises(SubmissionError, match=r"in each agent's frame, not the global one.*--frame agent"):
        import_predictions(dump, "mtr", **META)
    sub = import_predictions(dump, "mtr", frame="agent", **META)
    np.testing.assert_allclose(sub.trajectories, _expected(world, 8)[0], atol=1e-3)


def test_other_horizons_and_current_steps_are_refused_with_the_settings_to_use(world, tmp_path: Path) -> None:
    with pytest.raises(SubmissionError, match=r"60 future steps.*future_len: 80"):
        import_predictions(unitraj_dump(world, tmp_path / "u60.pkl", future_len=60), "unitraj", **META)
    with pytest.raises(SubmissionError, match=r"current step is 20.*past_len: 11, future_len: 80"):
        import_predictions(unitraj_dump(world, tmp_path / "u21.pkl", past_len=21), "unitraj", **META)
    with pytest.raises(SubmissionError, match="has 5 modes per agent"):
        import_predictions(mtr_dump(world, tmp_path / "k5.pkl", modes=5), "mtr", **META)


def test_a_dump_cannot_run_code_or_smuggle_objects(tmp_path: Path) -> None:
    class Payload:
        def __reduce__(self):
            return (os.system, ("echo owned",))

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps([{"scenario_id": "a", "pred_trajs": Payload()}]))
    with pytest.raises(SubmissionError, match=r"refusing to build .*system"):
        import_predictions(tmp_path / "evil.pkl", "mtr", **META)
    (tmp_path / "dict.pkl").write_bytes(pickle.dumps({"not": "a list"}))
    with pytest.raises(SubmissionError, match="list of per-agent dicts"):
        import_predictions(tmp_path / "dict.pkl", "mtr", **META)


def test_cli_imports_validates_and_the_result_scores(world, tmp_path: Path, capsys) -> None:
    dump = mtr_dump(world, tmp_path / "result.pkl")
    out = tmp_path / "sub.npz"
    args = [
        "import-predictions",
        "--from",
        "mtr",
        str(dump),
        "--setting",
        "closed_world",
        "--split",
        "test_unseen",
        "--manifest",
        str(world["manifest"]),
        "--out",
        str(out),
        "--method",
        "MTR (own code)",
    ]
    assert main(args) == 0
    assert capsys.readouterr().out.strip().endswith(f"imported from 1 mtr dump(s) to {out}")
    results = tmp_path / "r.json"
    assert (
        main(
            [
                "evaluate",
                str(out),
                "--setting",
                "closed_world",
                "--split",
                "test_unseen",
                "--manifest",
                str(world["manifest"]),
                "--db",
                str(world["db"]),
                "--out",
                str(results),
                "--bootstrap",
                "0",
            ]
        )
        == 0
    )
    scored = json.loads(results.read_text())
    assert scored["method"] == "MTR (own code)" and scored["splits"]["test_unseen"]["n_agents"] == len(
        world["rows"]
    )
    # An agent missing from the dump: refused (nothing written) unless --allow-missing.
    world_less = {
        **world,
        "rows": world["rows"][1:],
        "gt": world["gt"][1:],
        "forecasts": world["forecasts"][1:],
        "scores": world["scores"][1:],
    }
    partial = mtr_dump(world_less, tmp_path / "partial.pkl")
    args[3], args[-3] = str(partial), str(tmp_path / "partial.npz")
    assert (
        main(args) == 1 and "missing" in capsys.readouterr().err and not (tmp_path / "partial.npz").exists()
    )
    assert main([*args, "--allow-missing"]) == 0
    assert (
        file_sha256(world["manifest"])
        == np.load(tmp_path / "partial.npz")["meta"].item().split('"manifest_sha256":"')[1][:64]
    )
