"""A split folder must not pose as a shipped frozen benchmark: refused, or allowed, warned and recorded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from splits_testdata import FakeDatabase, make_agents, make_scenario, write_inputs

from longcomp_bench.cli.main import main
from longcomp_bench.errors import ManifestError, ShadowedSplitWarning
from longcomp_bench.evaluation.api import evaluate, resolve_ground_truth, validate_submission
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import GroundTruth
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.leaderboard import make_entry, validate_entry, write_entry
from longcomp_bench.splits import SPLITS_ENV, load_setting, load_split
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.build import write_settings
from longcomp_bench.splits.config import SplitConfig
from longcomp_bench.splits.registry import shipped_entry

SHIPPED = "longcomp-synth"
SETTING = "closed_world"
TESTS = ("test_seen", "test_unseen")


def _foreign() -> SplitAgents:
    """Hand-made agents (all vehicles, as the hand-made scenarios' tracks): not the shipped build."""
    a = make_agents(n_scenarios=40, agents_per_scenario=4, n_clusters=4)
    vehicle = np.full(len(a), "VEHICLE")

    def relabel(labels: np.ndarray) -> np.ndarray:
        return np.char.add("VEHICLE/", np.array([x.split("/")[1] for x in labels.tolist()]))

    return SplitAgents.from_arrays(
        a.scenario_id, a.track_id, vehicle, relabel(a.c_e), relabel(a.c_s), a.kalman
    )


def _scenarios(agents: SplitAgents) -> list:
    by_scn: dict[str, list[int]] = {}
    for sid, tid in zip(agents.scenario_id.tolist(), agents.track_id.tolist()):
        by_scn.setdefault(sid, []).append(tid)
    return [make_scenario(sid, tids) for sid, tids in sorted(by_scn.items())]


def _undeclared_shadow(out: Path) -> Path:
    """A folder registering a foreign build as longcomp-synth v1, as make-splits wrote before this check."""
    with pytest.warns(ShadowedSplitWarning):
        write_settings(_foreign(), out, settings=(SETTING,), dataset=SHIPPED, allow_shadowing=True)
    card_path = next(out.rglob("*.card.json"))
    card = json.loads(card_path.read_text())
    del card["shadows"]
    card_path.write_text(json.dumps(card))
    return out


def _shipped_agents() -> SplitAgents:
    table, _, _ = load_setting(SETTING, version="1")
    c = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    return SplitAgents.from_arrays(
        c["scenario_id"].astype(str),
        c["track_id"],
        c["object_type"].astype(str),
        c["c_e"].astype(str),
        c["c_s"].astype(str),
        np.stack([c["kalman_2s"], c["kalman_4s"], c["kalman_6s"]], axis=1),
    )


def test_make_splits_refuses_a_shipped_name_it_does_not_reproduce(tmp_path: Path) -> None:
    out = tmp_path / "splits"
    with pytest.raises(
        ManifestError, match=r"longcomp-synth closed_world v1 .*ships that split.*another dataset"
    ):
        write_settings(_foreign(), out, settings=(SETTING,), dataset=SHIPPED)
    assert not list(out.rglob("*.parquet")) and not (out / "registry.json").exists()
    # Under a version the package does not ship, the same build is fine.
    write_settings(_foreign(), out, settings=(SETTING,), dataset=SHIPPED, version="7")
    assert load_split(SETTING, "test_unseen", SHIPPED, "7", splits_dir=out).shadowed is None


def test_make_splits_may_write_the_shipped_name_when_it_reproduces_it(tmp_path: Path, recwarn) -> None:
    out = tmp_path / "splits"
    # Built with the shipped card's own config (v1: the alternate closed-world rule).
    config = SplitConfig.from_dict(load_split(SETTING, "train", version="1").card["config"])
    paths = write_settings(
        _shipped_agents(), out, settings=(SETTING,), config=config, dataset=SHIPPED, version="1"
    )
    shipped = shipped_entry(SHIPPED, SETTING, "1")
    assert shipped is not None
    assert (
        paths[SETTING].read_bytes()
        == (Path(load_split(SETTING, "train", version="1").manifest_path)).read_bytes()
    )
    split = load_split(SETTING, "test_unseen", splits_dir=out)
    assert split.shadowed is None and split.sha256 == shipped.sha256
    assert not [w for w in recwarn if issubclass(w.category, ShadowedSplitWarning)]


def test_cli_make_splits_refuses_unless_allowed_and_then_the_card_records_it(tmp_path: Path, capsys) -> None:
    feats, ctx = write_inputs(_foreign(), tmp_path / "inputs")
    base = [
        "make-splits",
        "--features",
        str(feats),
        "--contexts",
        str(ctx),
        "--setting",
        SETTING,
        "--dataset",
        SHIPPED,
        "--out",
        str(tmp_path / "splits"),
    ]
    assert main(base) == 1
    assert "would pose as the frozen benchmark" in capsys.readouterr().err
    with pytest.warns(ShadowedSplitWarning, match="SHADOWED SPLIT"):
        assert main([*base, "--allow-shadowing"]) == 0
    card = json.loads(next((tmp_path / "splits").rglob("*.card.json")).read_text())
    assert card["shadows"]["shipped_sha256"] == shipped_entry(SHIPPED, SETTING, "1").sha256


@pytest.mark.parametrize("how", ["env", "splits_dir"])
def test_a_folder_shadowing_a_shipped_split_is_refused_unless_allowed(
    tmp_path: Path, monkeypatch, how
) -> None:
    out = _undeclared_shadow(tmp_path / "splits")
    kwargs = {}
    if how == "env":
        monkeypatch.setenv(SPLITS_ENV, str(out))
    else:
        kwargs["splits_dir"] = out
    with pytest.raises(ManifestError, match=rf"splits folder {out} holds longcomp-synth closed_world v1"):
        load_split(SETTING, "test_unseen", **kwargs)
    with pytest.warns(ShadowedSplitWarning, match="SHADOWED SPLIT"):
        split = load_split(SETTING, "test_unseen", allow_shadowing=True, **kwargs)
    assert split.shadowed["shipped_sha256"] == shipped_entry(SHIPPED, SETTING, "1").sha256
    assert split.shadowed["manifest_sha256"] == split.sha256
    # The shipped split itself is still what an unshadowed search path gives.
    monkeypatch.delenv(SPLITS_ENV, raising=False)
    assert load_split(SETTING, "test_unseen").shadowed is None


def _perfect(truth: GroundTruth, split: str) -> Submission:
    rows = np.flatnonzero(truth.split == split)
    traj = np.repeat(truth.future[rows][:, None], 6, axis=1)
    return Submission.from_arrays(
        truth.scenario_id[rows],
        truth.track_id[rows],
        traj,
        np.full((len(rows), 6), 1 / 6),
        dataset=truth.dataset,
        setting=truth.setting,
        split=split,
        method="perfect",
        manifest_sha256=truth.manifest_sha256,
    )


def test_a_shadowed_split_is_recorded_in_results_and_entries_and_refused_by_validate(
    tmp_path: Path, monkeypatch
) -> None:
    agents = _foreign()
    out = _undeclared_shadow(tmp_path / "splits")
    db = FakeDatabase(tmp_path / "db", _scenarios(agents))
    monkeypatch.setenv(SPLITS_ENV, str(out))
    with pytest.raises(ManifestError, match="pose as the frozen benchmark"):
        resolve_ground_truth(list(TESTS), setting=SETTING, db=db)
    with pytest.warns(ShadowedSplitWarning):
        truth = resolve_ground_truth(list(TESTS), setting=SETTING, db=db, allow_shadowing=True)
    assert truth.extra["shadowed_split"]["dataset"] == SHIPPED
    subs = [_perfect(truth, s) for s in TESTS]
    with pytest.raises(ManifestError, match="pose as the frozen benchmark"):
        evaluate(subs, setting=SETTING, db=db, config=EvalConfig(n_bootstrap=0))
    with pytest.warns(ShadowedSplitWarning):
        result = evaluate(
            subs, setting=SETTING, db=db, config=EvalConfig(n_bootstrap=0), allow_shadowing=True
        )
    assert result.shadowed_split["shipped_sha256"] == shipped_entry(SHIPPED, SETTING, "1").sha256
    saved = EvalResult.load(result.save(tmp_path / "results.json"))
    assert saved.shadowed_split == result.shadowed_split and "SHADOWED SPLIT" in result.table()

    # A ground-truth cache keeps the record: scoring against it later says so again.
    cache = truth.save(tmp_path / "gt.npz")
    with pytest.warns(ShadowedSplitWarning):
        again = evaluate(subs, gt=cache, config=EvalConfig(n_bootstrap=0))
    assert again.shadowed_split is not None
    with pytest.warns(ShadowedSplitWarning):
        [report] = validate_submission(subs[1], split="test_unseen", allow_shadowing=True)
    assert report.shadowed_split is not None and "SHADOWS" in report.summary()

    with pytest.warns(ShadowedSplitWarning):
        entry = make_entry(result, command="longcomp evaluate ...")
    assert entry["shadowed_split"]["manifest_sha256"] == result.manifest_sha256
    assert any(
        "shadows the shipped longcomp-synth/closed_world/v1" in m
        for m in validate_entry(entry, check_manifest=False)
    )
    board = tmp_path / "board"
    write_entry(entry, board)
    assert main(["leaderboard", "validate", str(board)]) == 1
    # Without the record (an entry written by hand or by an older version) the hash gives it away.
    del entry["shadowed_split"]
    assert any("shadows the frozen benchmark" in m for m in validate_entry(entry, check_manifest=False))


def test_a_cache_claiming_a_shipped_split_with_another_manifest_is_refused(tmp_path: Path) -> None:
    from longcomp_bench.evaluation.groundtruth import ground_truth_from_arrays

    table = pa.table(
        {
            "scenario_id": ["a"],
            "track_id": pa.array([1], pa.int64()),
            "object_type": ["VEHICLE"],
            "split": ["test_unseen"],
            "c_e": ["VEHICLE/0"],
            "c_s": ["VEHICLE/0"],
            "kalman_2s": [1.0],
            "kalman_4s": [2.0],
            "kalman_6s": [3.0],
            "kalman_mean": [2.0],
            "difficulty_class": ["easy"],
        }
    )
    truth = ground_truth_from_arrays(
        table,
        "ab" * 32,
        np.zeros((1, 80, 2)),
        np.ones((1, 80), bool),
        setting=SETTING,
        dataset=SHIPPED,
        version="1",
    )
    cache = truth.save(tmp_path / "gt.npz")
    sub = _perfect(truth, "test_unseen")
    with pytest.raises(
        ManifestError, match=rf"ground-truth cache {cache} holds longcomp-synth closed_world v1"
    ):
        evaluate(sub, gt=cache, config=EvalConfig(n_bootstrap=0))
    with pytest.warns(ShadowedSplitWarning):
        assert evaluate(sub, gt=cache, config=EvalConfig(n_bootstrap=0), allow_shadowing=True).shadowed_split


def test_shipped_leaderboard_and_splits_are_not_shadows(monkeypatch) -> None:
    from longcomp_bench.leaderboard import validate_leaderboard
    from longcomp_bench.resources import leaderboard_dir

    monkeypatch.delenv(SPLITS_ENV, raising=False)
    report = validate_leaderboard(leaderboard_dir(), check_manifest=False)
    assert report.ok, [str(p) for p in report.problems]
