"""Ground-truth cache: extraction from hand-built scenarios and databases, labels, hash checks, round trip."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from eval_testdata import SHA, make_gt, make_scenario

from longcomp_bench.errors import ManifestError
from longcomp_bench.evaluation.groundtruth import GroundTruth, build_gt_cache, concat_gt, extract_futures
from longcomp_bench.io.scenario import track_id_to_int
from longcomp_bench.parallel import ProcessExecutor

TRACKS = ["11", "12", "ego"]
TYPES = ["VEHICLE", "PEDESTRIAN", "CYCLIST"]


def _scenarios(n: int = 4, **kwargs):
    return [make_scenario(f"scn{i}", TRACKS, TYPES, seed=i, **kwargs) for i in range(n)]


def _manifest(rows: list[tuple[str, str, str, str]]) -> pa.Table:
    """rows: (scenario_id, track id string, object type, split)."""
    n = len(rows)
    return pa.table(
        {
            "scenario_id": [r[0] for r in rows],
            "track_id": pa.array([track_id_to_int(r[1]) for r in rows], pa.int64()),
            "object_type": [r[2] for r in rows],
            "split": [r[3] for r in rows],
            "c_e": [f"{r[2]}/{i % 2}" for i, r in enumerate(rows)],
            "c_s": [f"{r[2]}/{i % 3}" for i, r in enumerate(rows)],
            "kalman_2s": np.arange(n, dtype=float),
            "kalman_4s": np.arange(n, dtype=float) * 2,
            "kalman_6s": np.arange(n, dtype=float) * 30,
            "kalman_mean": np.arange(n, dtype=float),
            "difficulty_class": ["easy", "medium", "hard", "none"][:1] * n,
        }
    )


def _rows():
    return [
        ("scn2", "ego", "CYCLIST", "test_unseen"),
        ("scn0", "11", "VEHICLE", "test_seen"),
        ("scn0", "12", "PEDESTRIAN", "test_unseen"),
        ("scn3", "11", "VEHICLE", "test_seen"),
    ]


def test_futures_are_the_80_steps_after_the_current_one():
    scenario = make_scenario("a", TRACKS, TYPES, seed=1)
    future, valid, types = extract_futures(scenario, np.array([track_id_to_int("12")]))
    track = 1
    np.testing.assert_array_equal(valid[0], scenario.tracks.valid[track, 11:91])
    expected = scenario.tracks.position[track, 11:91, :2]
    np.testing.assert_array_equal(future[0][valid[0]], expected[valid[0]])
    assert (future[0][~valid[0]] == 0).all()  # NaN at invalid steps became 0
    assert types.tolist() == ["PEDESTRIAN"]


def test_short_log_is_padded_as_invalid():
    scenario = make_scenario("a", TRACKS, TYPES, num_steps=51)
    future, valid, _ = extract_futures(scenario, np.array([11]))
    assert not valid[0, 40:].any() and valid[0, :40].sum() > 0


def test_build_from_scenarios_keeps_manifest_order_and_labels():
    gt = build_gt_cache(_manifest(_rows()), SHA, _scenarios(), setting="closed_world", progress=False)
    assert gt.scenario_id.tolist() == ["scn2", "scn0", "scn0", "scn3"]
    assert gt.track_id.tolist() == [track_id_to_int(r[1]) for r in _rows()]
    assert gt.split.tolist() == [r[3] for r in _rows()]
    np.testing.assert_array_equal(gt.kalman[:, 2], np.arange(4) * 30.0)
    assert gt.c_e.tolist() == ["CYCLIST/0", "VEHICLE/1", "PEDESTRIAN/0", "VEHICLE/1"]
    scn0 = _scenarios()[0]
    np.testing.assert_array_equal(gt.future_valid[1], scn0.tracks.valid[0, 11:91])
    assert gt.manifest_sha256 == SHA and gt.setting == "closed_world"


def test_missing_scenario_or_track_or_wrong_type_is_a_manifest_error():
    with pytest.raises(ManifestError, match="scenario scn9 of the manifest is not in the database"):
        build_gt_cache(_manifest([("scn9", "11", "VEHICLE", "test_seen")]), SHA, _scenarios(), progress=False)
    with pytest.raises(
        ManifestError, match=r"scenario scn1: 1 manifest agents are not tracks of it, e.g. track ids \[99\]"
    ):
        build_gt_cache(_manifest([("scn1", "99", "VEHICLE", "test_seen")]), SHA, _scenarios(), progress=False)
    with pytest.raises(
        ManifestError, match=r"another object type .* \(scn1, 11\) \(manifest CYCLIST, scenario VEHICLE\)"
    ):
        build_gt_cache(_manifest([("scn1", "11", "CYCLIST", "test_seen")]), SHA, _scenarios(), progress=False)


def test_repeated_manifest_agent_is_a_manifest_error():
    with pytest.raises(ManifestError, match="duplicate agent keys"):
        build_gt_cache(_manifest([_rows()[0], _rows()[0]]), SHA, _scenarios(), progress=False)


def test_missing_manifest_column_is_a_manifest_error():
    with pytest.raises(ManifestError, match="lacks the columns c_s"):
        build_gt_cache(_manifest(_rows()).drop(["c_s"]), SHA, _scenarios(), progress=False)


def test_from_a_database_folder_sequential_and_parallel(tmp_path):
    from longcomp_bench.io.database import write_database

    db = write_database(_scenarios(), tmp_path / "db", progress=False)
    direct = build_gt_cache(_manifest(_rows()), SHA, _scenarios(), progress=False)
    sequential = build_gt_cache(_manifest(_rows()), SHA, db, progress=False)
    parallel = build_gt_cache(
        _manifest(_rows()), SHA, db, executor=ProcessExecutor(workers=2, progress=False)
    )
    for gt in (sequential, parallel):
        np.testing.assert_array_equal(gt.future, direct.future)
        np.testing.assert_array_equal(gt.future_valid, direct.future_valid)
        assert gt.extra["database"] == "db"


def _scaled(scenarios, factor: float):
    from dataclasses import replace

    return [replace(s, tracks=replace(s.tracks, position=s.tracks.position * factor)) for s in scenarios]


def test_interrupted_extraction_resumes_from_finished_shards(tmp_path, monkeypatch):
    from longcomp_bench.evaluation import groundtruth
    from longcomp_bench.io.database import write_database

    db = write_database(_scenarios(), tmp_path / "db", progress=False)
    work = tmp_path / "parts"
    first = build_gt_cache(_manifest(_rows()), SHA, db, work_dir=work, progress=False)
    assert len(list(work.glob("shard-*.npz"))) == 1
    # With every shard done and the database unchanged, no scenario is extracted again.
    monkeypatch.setattr(groundtruth, "extract_futures", lambda *a: pytest.fail("a finished shard was redone"))
    again = build_gt_cache(_manifest(_rows()), SHA, db, work_dir=work, progress=False)
    np.testing.assert_array_equal(again.future, first.future)
    # Shards of another manifest are not reused.
    with pytest.raises(ManifestError, match="not in the database"):
        build_gt_cache(_manifest(_rows()), "cd" * 32, {}, work_dir=work, progress=False)


@pytest.mark.parametrize("kind", ["folder", "scenarios"])
def test_resume_rebuilds_shards_built_from_another_database(tmp_path, capfd, kind):
    """Parts built from a database scaled by 1.5, then a run on the original one with the same work folder."""
    from longcomp_bench.io.database import write_database

    scaled, original = _scaled(_scenarios(), 1.5), _scenarios()
    if kind == "folder":
        scaled = write_database(scaled, tmp_path / "db", progress=False)
        build_gt_cache(_manifest(_rows()), SHA, scaled, work_dir=tmp_path / "parts", progress=False)
        original = write_database(original, tmp_path / "db", progress=False)  # same names, new content
    else:
        build_gt_cache(_manifest(_rows()), SHA, scaled, work_dir=tmp_path / "parts", progress=False)
    capfd.readouterr()
    resumed = build_gt_cache(_manifest(_rows()), SHA, original, work_dir=tmp_path / "parts", progress=False)
    fresh = build_gt_cache(_manifest(_rows()), SHA, _scenarios(), progress=False)
    np.testing.assert_array_equal(resumed.future, fresh.future)
    np.testing.assert_array_equal(resumed.future_valid, fresh.future_valid)
    assert "rebuilding it" in capfd.readouterr().err


def test_parallel_resume_checks_the_database_in_the_workers(tmp_path):
    from longcomp_bench.io.database import write_database

    db = write_database(_scaled(_scenarios(), 1.5), tmp_path / "db", progress=False)
    pool = ProcessExecutor(workers=2, progress=False)
    build_gt_cache(_manifest(_rows()), SHA, db, executor=pool, work_dir=tmp_path / "parts", progress=False)
    write_database(_scenarios(), tmp_path / "db", progress=False)
    resumed = build_gt_cache(_manifest(_rows()), SHA, db, executor=pool, work_dir=tmp_path / "parts")
    np.testing.assert_array_equal(
        resumed.future, build_gt_cache(_manifest(_rows()), SHA, _scenarios(), progress=False).future
    )


def test_work_folder_side_files_are_hidden_from_dataset_readers(tmp_path):
    from longcomp_bench.io.database import write_database

    db = write_database(_scenarios(), tmp_path / "db", progress=False)
    build_gt_cache(_manifest(_rows()), SHA, db, work_dir=tmp_path / "parts", progress=False)
    names = sorted(p.name for p in (tmp_path / "parts").iterdir())
    assert [n for n in names if not n.startswith(("_", "."))] == [n for n in names if n.startswith("shard-")]
    assert any(n.startswith("_shard-") and n.endswith(".done.json") for n in names)


def test_saved_cache_bytes_are_deterministic(tmp_path):
    gt = make_gt(20)
    assert gt.save(tmp_path / "a.npz").read_bytes() == gt.save(tmp_path / "b.npz").read_bytes()


def test_save_load_round_trip_and_hash_check(tmp_path):
    gt = make_gt(40)
    path = gt.save(tmp_path / "gt.npz")
    again = GroundTruth.load(path, expected_sha256=SHA)
    for name in (
        "scenario_id",
        "track_id",
        "object_type",
        "split",
        "c_e",
        "c_s",
        "kalman",
        "kalman_mean",
        "difficulty_class",
        "future",
        "future_valid",
    ):
        np.testing.assert_array_equal(getattr(again, name), getattr(gt, name))
    assert (again.setting, again.dataset, again.manifest_sha256) == (
        gt.setting,
        gt.dataset,
        gt.manifest_sha256,
    )
    with pytest.raises(
        ManifestError, match="was built from manifest abababab.*rebuild it with `longcomp gt-cache`"
    ):
        GroundTruth.load(path, expected_sha256="cd" * 32)


def test_load_rejects_files_that_are_not_caches(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ManifestError, match="not a ground-truth cache"):
        GroundTruth.load(tmp_path / "x.npz")


def test_split_subsets_and_concatenation():
    gt = make_gt(30)
    seen, unseen = gt.for_split("test_seen"), gt.for_split("test_unseen")
    assert len(seen) + len(unseen) == len(gt) and seen.splits() == ("test_seen",)
    both = concat_gt([seen, unseen])
    assert both.splits() == ("test_seen", "test_unseen") and len(both) == len(gt)
    with pytest.raises(ManifestError, match="no agents of split 'val'"):
        gt.for_split("val")


def test_agent_lookup():
    gt = make_gt(30)
    sid = np.concatenate([gt.scenario_id[[5, 2]], ["zzz"]])
    rows = gt.index.lookup(sid, np.concatenate([gt.track_id[[5, 2]], [7]]))
    assert rows.tolist() == [5, 2, -1]
    assert gt.has_future.sum() == 28  # make_gt leaves two agents without a valid future step
