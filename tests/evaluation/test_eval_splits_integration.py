"""Against real frozen splits (``longcomp_bench.splits``): gt-cache, validate and evaluate, Seen vs Unseen."""

from __future__ import annotations

import math

import numpy as np
import pytest
from eval_testdata import make_scenario

from longcomp_bench.cli.main import main
from longcomp_bench.evaluation.api import evaluate
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import GroundTruth
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.io.scenario import track_id_to_int

# These splits are registered under the shipped name on purpose (the CLI defaults find them).
pytestmark = pytest.mark.filterwarnings("ignore::longcomp_bench.errors.ShadowedSplitWarning")

TRACKS = [str(100 + 7 * k) for k in range(6)]
OFFSET = {"test_seen": 0.5, "test_unseen": 0.8}  # metres, on both axes


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from longcomp_bench.io.database import write_database
    from longcomp_bench.splits.agents import SplitAgents
    from longcomp_bench.splits.build import write_settings

    root = tmp_path_factory.mktemp("eval_splits")
    rng = np.random.default_rng(0)
    scenarios = [make_scenario(f"scn{i:04d}", TRACKS, ["VEHICLE"] * len(TRACKS), seed=i) for i in range(200)]
    sid = np.repeat([s.scenario_id for s in scenarios], len(TRACKS))
    tid = np.tile([track_id_to_int(t) for t in TRACKS], len(scenarios))
    n = len(sid)
    # Uneven, difficulty-bearing contexts, so the greedy holdout finds pairs to hold out.
    pop = 1.0 / np.arange(1, 12)
    k_e = rng.choice(11, n, p=pop / pop.sum())
    k_s = np.where(rng.random(n) < 0.5, (k_e * 3) % 11, rng.choice(11, n, p=pop / pop.sum()))
    k2 = (rng.uniform(1, 20, 11)[k_e] + rng.uniform(1, 20, 11)[k_s]) * rng.lognormal(0, 0.5, n) * 0.3
    agents = SplitAgents.from_arrays(
        sid,
        tid,
        np.array(["VEHICLE"] * n),
        np.char.add("VEHICLE/", k_e.astype(str)),
        np.char.add("VEHICLE/", k_s.astype(str)),
        np.stack([k2, 2.2 * k2, 3.5 * k2], 1),
    )
    splits_dir = root / "splits"
    write_settings(
        agents, splits_dir, settings=("closed_world",), dataset="longcomp-synth", allow_shadowing=True
    )  # under the benchmark's name on purpose: the CLI defaults find it
    db = write_database(scenarios, root / "db", progress=False)
    return {"root": root, "splits_dir": splits_dir, "db": db, "by_id": {s.scenario_id: s for s in scenarios}}


def _submission(world, split: str) -> Submission:
    from longcomp_bench.splits import load_split

    frozen = load_split("closed_world", split, splits_dir=world["splits_dir"])
    sid = np.asarray(frozen.manifest.column("scenario_id").to_pylist())
    tid = frozen.manifest.column("track_id").to_numpy()
    future = []
    for s, t in zip(sid, tid):
        tracks = world["by_id"][s].tracks
        row = int(np.flatnonzero(tracks.int_ids() == t)[0])
        future.append(np.nan_to_num(tracks.position[row, 11:91, :2]))
    traj = np.repeat(np.asarray(future)[:, None], 6, axis=1) + OFFSET[split]
    return Submission.from_arrays(
        sid,
        tid,
        traj,
        np.full((len(sid), 6), 1 / 6),
        dataset=frozen.dataset,
        setting="closed_world",
        split=split,
        method="offset",
        manifest_sha256=frozen.sha256,
    )


def test_seen_vs_unseen_on_frozen_splits(world):
    subs = [_submission(world, s) for s in ("test_seen", "test_unseen")]
    result = evaluate(
        subs,
        setting="closed_world",
        db=world["by_id"],
        splits_dir=world["splits_dir"],
        config=EvalConfig(n_bootstrap=50),
    )
    seen, unseen = result.splits["test_seen"].headline, result.splits["test_unseen"].headline
    # Every mode is off by (d, d) at every step: ADE = FDE = d * sqrt(2), Brier adds (1 - 1/6)^2.
    for split, values in (("test_seen", seen), ("test_unseen", unseen)):
        d = OFFSET[split] * math.sqrt(2.0)
        assert values["min_ade"] == pytest.approx(d, abs=1e-4)
        assert values["brier_min_fde"] == pytest.approx(d + (5 / 6) ** 2, abs=1e-4)
    rel = result.comparison.relative_unseen
    assert rel["min_ade"] == pytest.approx(0.6, abs=1e-4) and rel["min_fde"] == pytest.approx(0.6, abs=1e-4)
    brier = (0.8 * math.sqrt(2) + (5 / 6) ** 2) / (0.5 * math.sqrt(2) + (5 / 6) ** 2) - 1
    assert result.comparison.gap == pytest.approx((0.6 + 0.6 + brier) / 3, abs=1e-4)


def test_cli_gt_cache_validate_evaluate(world, capsys):
    root, splits_dir = world["root"], str(world["splits_dir"])
    gt_path = root / "gt.npz"
    assert (
        main(
            [
                "gt-cache",
                "--setting",
                "closed_world",
                "--split",
                "test_seen",
                "test_unseen",
                "--db",
                str(world["db"]),
                "--splits-dir",
                splits_dir,
                "--out",
                str(gt_path),
            ]
        )
        == 0
    )
    gt = GroundTruth.load(gt_path)
    assert gt.splits() == ("test_seen", "test_unseen")
    paths = [
        _submission(world, s).write(root / f"{s}.npz", overwrite=True) for s in ("test_seen", "test_unseen")
    ]
    assert (
        main(
            [
                "validate",
                str(paths[1]),
                "--setting",
                "closed_world",
                "--split",
                "test_unseen",
                "--splits-dir",
                splits_dir,
            ]
        )
        == 0
    )
    out = root / "results.json"
    assert (
        main(
            [
                "evaluate",
                *map(str, paths),
                "--setting",
                "closed_world",
                "--gt",
                str(gt_path),
                "--splits-dir",
                splits_dir,
                "--out",
                str(out),
                "--bootstrap",
                "20",
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith(f"to {out}")
    # A submission made for another version of the split is refused.
    other = _submission(world, "test_unseen")
    stale = Submission(
        other.scenario_id,
        other.track_id,
        other.trajectories,
        other.probabilities,
        type(other.meta)(other.meta.dataset, "closed_world", "test_unseen", "x", "0" * 64),
    )
    stale_path = stale.write(root / "stale.npz", overwrite=True)
    assert (
        main(
            [
                "validate",
                str(stale_path),
                "--setting",
                "closed_world",
                "--split",
                "test_unseen",
                "--splits-dir",
                splits_dir,
            ]
        )
        == 1
    )
    assert "is not the manifest hash" in capsys.readouterr().err
