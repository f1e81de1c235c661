"""End to end on a frozen setting: train, predict, write submissions, evaluate; the CLI verbs."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch
from bl_fixtures import MICRO_DATA, micro_model
from bl_scenes import focal_keys, make_scenario

from longcomp_bench.baselines.mtr.train import TrainConfig
from longcomp_bench.baselines.runner import RunConfig, predict_run, preset, read_run, run_baseline
from longcomp_bench.cli.main import main
from longcomp_bench.errors import ConfigError

# These splits are registered under the shipped name on purpose (the CLI defaults find them).
pytestmark = pytest.mark.filterwarnings("ignore::longcomp_bench.errors.ShadowedSplitWarning")

N_SCENARIOS = 100


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A database, a feature store and a closed-world setting over 100 hand-built scenarios."""
    from longcomp_bench.features.schema import Column, VectorSchema
    from longcomp_bench.features.store import write_features
    from longcomp_bench.features.table import FeatureTable
    from longcomp_bench.io.database import write_database
    from longcomp_bench.splits.agents import SplitAgents
    from longcomp_bench.splits.build import write_settings

    root = tmp_path_factory.mktemp("runner")
    scenarios = [make_scenario(i) for i in range(N_SCENARIOS)]
    sid, tid = focal_keys(scenarios)
    types = np.concatenate([s.tracks.object_types[s.tracks_to_predict] for s in scenarios]).astype(str)
    n = len(sid)
    rng = np.random.default_rng(0)
    pop = 1.0 / np.arange(1, 8)
    k_e = rng.choice(7, n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (k_e * 3) % 7, rng.choice(7, n, p=pop / pop.sum()))
    k2 = (rng.uniform(1, 20, 7)[k_e] + rng.uniform(1, 20, 7)[k_s]) * rng.lognormal(0, 0.5, n) * 0.3
    kalman = np.stack([k2, 2.2 * k2, 3.5 * k2], 1)
    agents = SplitAgents.from_arrays(
        sid,
        tid,
        types,
        np.char.add(np.char.add(types, "/"), k_e.astype(str)),
        np.char.add(np.char.add(types, "/"), k_s.astype(str)),
        kalman,
    )
    write_settings(
        agents, root / "splits", settings=("closed_world",), dataset="longcomp-synth", allow_shadowing=True
    )  # under the benchmark's name on purpose: the CLI defaults find it
    db = write_database(scenarios, root / "db", progress=False)
    ego = VectorSchema("ego", tuple(Column("g", f"e{i}", "value", "continuous") for i in range(6)))
    social = VectorSchema("social", tuple(Column("g", f"s{i}", "value", "continuous") for i in range(5)))
    table = FeatureTable(
        scenario_id=sid,
        track_id=tid,
        object_type=types,
        ego=(rng.normal(size=(n, 6)) + k_e[:, None]).astype(np.float32),
        social=(rng.normal(size=(n, 5)) + k_s[:, None]).astype(np.float32),
        kalman=kalman,
        kalman_mean=kalman.mean(1),
        difficulty_class=np.full(n, "easy"),
        ego_schema=ego,
        social_schema=social,
    )
    features = write_features(table, root / "features")
    return {"root": root, "db": db, "splits": root / "splits", "features": features}


def _config(method: str) -> RunConfig:
    variant = method if method.startswith("mtr") else "mtr"
    return RunConfig(
        method=method,
        setting="closed_world",
        data=MICRO_DATA,
        model=micro_model(variant),
        train=TrainConfig(epochs=1, batch_size=16, max_steps=2, device="cpu", eval_batch_size=64),
    )


def test_simple_baselines_write_scored_submissions(world, tmp_path):
    from longcomp_bench.evaluation import Submission

    for method in ("constant_velocity", "kalman"):
        run_json = run_baseline(
            _config(method), tmp_path / method, world["db"], splits_dir=world["splits"], progress=False
        )
        record = json.loads(run_json.read_text())
        assert record["num_parameters"] == 0 and record["config"]["method"] == method
        result = json.loads((tmp_path / method / "evaluation.json").read_text())
        assert set(record["predictions"]) == {"test_seen", "test_unseen"}
        sub = Submission.read(tmp_path / method / "predictions" / "test_unseen.npz")
        assert sub.meta.method == method and sub.meta.split == "test_unseen"
        assert len(sub) == record["split_sizes"]["test_unseen"]
        assert result  # scored by the evaluator
    cv = json.loads((tmp_path / "constant_velocity" / "run.json").read_text())["headline"]
    kalman = json.loads((tmp_path / "kalman" / "run.json").read_text())["headline"]
    assert cv.keys() == kalman.keys()
    # The micro world holds too few agents per class for a balanced headline (it may be null), so
    # the two methods are told apart by their plain per-agent means.
    means = {
        m: json.loads((tmp_path / m / "evaluation.json").read_text())["splits"]["test_seen"]["overall"]
        for m in ("constant_velocity", "kalman")
    }
    assert means["constant_velocity"] != means["kalman"]


def test_learned_run_trains_predicts_and_repredicts(world, tmp_path):
    from longcomp_bench.evaluation import Submission

    run = tmp_path / "mtr"
    run_baseline(_config("mtr"), run, world["db"], splits_dir=world["splits"], progress=False)
    config, record = read_run(run)
    assert config.model.variant == "mtr" and record["num_parameters"] > 0
    assert (run / record["checkpoint"]).is_file() and (run / "intention_points.npy").is_file()
    again = predict_run(run, "test_seen", tmp_path / "again.npz", splits_dir=world["splits"], progress=False)
    a = Submission.read(run / "predictions" / "test_seen.npz")
    b = Submission.read(again)
    np.testing.assert_array_equal(a.track_id, b.track_id)
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-4)


def test_tmn_variant_refits_contexts_on_train(world, tmp_path):
    from longcomp_bench.contexts import ContextConfig

    small = dataclasses.replace(
        ContextConfig(), size="small", pretrain_epochs=2, dec_epochs=1, n_clusters=3, n_fits=1
    )
    with pytest.raises(ConfigError, match="features"):
        run_baseline(
            _config("mtr_both"),
            tmp_path / "no_features",
            world["db"],
            splits_dir=world["splits"],
            progress=False,
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # small types fall back to PCA with a warning
        run_baseline(
            _config("mtr_both"),
            tmp_path / "both",
            world["db"],
            features=world["features"],
            splits_dir=world["splits"],
            context_config=small,
            progress=False,
        )
    assert (tmp_path / "both" / "contexts" / "done.json").is_file()
    from longcomp_bench.baselines.mtr.data import AgentCentricDataset

    train_cache = AgentCentricDataset(tmp_path / "both" / "cache" / "closed_world-train")
    assert train_cache.has_latent and np.abs(train_cache.column("latent")).sum() > 0


def test_cli_train_and_predict(world, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(
        [
            "train",
            "--model",
            "kalman",
            "--setting",
            "closed_world",
            "--db",
            str(world["db"]),
            "--splits-dir",
            str(world["splits"]),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert "evaluation.json" in capsys.readouterr().out.strip().splitlines()[-1]
    code = main(
        [
            "predict",
            "--run",
            str(out),
            "--split",
            "val",
            "--out",
            str(tmp_path / "val.npz"),
            "--splits-dir",
            str(world["splits"]),
        ]
    )
    assert code == 0 and (tmp_path / "val.npz").is_file()


def test_presets_keep_the_architecture():
    paper = preset("paper", "mtr_both", "open_world")
    cpu = preset("cpu", "mtr_both", "open_world")
    assert paper.model == cpu.model and paper.model.variant == "mtr_both"
    assert paper.train.batch_size == 192 and paper.train.epochs == 30 and paper.data.max_polylines == 512
    assert cpu.data.max_polylines < paper.data.max_polylines
    assert RunConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(ConfigError):
        preset("huge", "mtr", "open_world")
