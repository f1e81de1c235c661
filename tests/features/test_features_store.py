"""Feature folders: parquet layout, round trip, sharded resumable jobs, determinism, CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from features_builders import rich_scenario

from longcomp_bench.cli.main import main
from longcomp_bench.errors import ConfigError, ScenarioFormatError
from longcomp_bench.features import (
    FeatureConfig,
    FeatureStoreError,
    characterize_database,
    characterize_scenario,
    characterize_scenarios,
    ego_schema,
    read_features,
    social_schema,
    write_features,
)
from longcomp_bench.io.database import write_database
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor


def scenarios(n: int = 5):
    base = rich_scenario()
    out = []
    for k in range(n):
        tracks = base.tracks
        position = tracks.position.copy()
        position[:, :, 0] += 3.0 * k  # shift the agents along the road
        out.append(replace(base, scenario_id=f"rich{k:02d}", tracks=replace(tracks, position=position)))
    return out


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    return write_database(scenarios(), tmp_path_factory.mktemp("db") / "db", progress=False)


def test_round_trip_and_parquet_types(tmp_path):
    table = characterize_scenarios(scenarios(3), agents="all")
    assert len(table) > 10
    write_features(table, tmp_path / "f", rows_per_part=7)
    parts = sorted((tmp_path / "f").glob("part-*.parquet"))
    assert len(parts) == -(-len(table) // 7)
    schema = pq.read_schema(parts[0])
    assert schema.field("scenario_id").type == pa.string()
    assert schema.field("track_id").type == pa.int64()
    assert schema.field("object_type").type == pa.string()
    assert schema.field("v_e").type == pa.list_(pa.float32(), ego_schema().dim)
    assert schema.field("v_s").type == pa.list_(pa.float32(), social_schema().dim)
    for name in ("kalman_2s", "kalman_4s", "kalman_6s", "kalman_mean"):
        assert schema.field(name).type == pa.float64()
    assert schema.field("difficulty_class").type == pa.string()
    back = read_features(tmp_path / "f")
    for name in (
        "scenario_id",
        "track_id",
        "object_type",
        "ego",
        "social",
        "kalman",
        "kalman_mean",
        "difficulty_class",
    ):
        np.testing.assert_array_equal(getattr(back, name), getattr(table, name))
    assert back.ego_schema == ego_schema() and back.social_schema == social_schema()
    saved = json.loads((tmp_path / "f" / "_schema.json").read_text())
    assert len(saved["ego"]["columns"]) == ego_schema().dim
    # Rewriting with fewer parts leaves no stale part behind.
    write_features(table, tmp_path / "f", rows_per_part=10_000)
    assert len(list((tmp_path / "f").glob("part-*.parquet"))) == 1


def test_keys_are_unique_and_int(database):
    table = characterize_scenarios(scenarios(), agents="all")
    keys = list(zip(table.scenario_id.tolist(), table.track_id.tolist()))
    assert len(set(keys)) == len(keys)
    assert set(table.track_id.tolist()) <= {101, 102, 103, 104, 105, 106, 107, 108, 109, 110}


def test_database_job_is_deterministic_and_resumable(database, tmp_path):
    seq = characterize_database(
        database,
        tmp_path / "seq",
        agents="all",
        executor=SequentialExecutor(progress=False),
        scenarios_per_shard=2,
    )
    par = characterize_database(
        database,
        tmp_path / "par",
        agents="all",
        executor=ProcessExecutor(workers=2, progress=False),
        scenarios_per_shard=2,
    )
    names = sorted(p.name for p in seq.iterdir())
    assert names == sorted(p.name for p in par.iterdir())
    assert [n for n in names if n.endswith(".parquet")] == [
        "part-00000.parquet",
        "part-00001.parquet",
        "part-00002.parquet",
    ]
    for name in names:
        if name != "_characterize.json":
            assert (seq / name).read_bytes() == (par / name).read_bytes(), name
    table = read_features(seq)
    direct = characterize_scenarios(scenarios(), agents="all")
    np.testing.assert_array_equal(table.ego, direct.ego)
    np.testing.assert_array_equal(table.kalman, direct.kalman)

    # Interrupt: one shard lost its marker, another its part file. Only those are redone.
    before = {p.name: p.stat().st_mtime_ns for p in seq.glob("part-*")}
    (seq / "_part-00001.parquet.done.json").unlink()
    (seq / "part-00002.parquet").unlink()
    with pytest.raises(FeatureStoreError, match="not finished"):
        read_features(seq)
    characterize_database(
        database, seq, agents="all", executor=SequentialExecutor(progress=False), scenarios_per_shard=2
    )
    after = {p.name: p.stat().st_mtime_ns for p in seq.glob("part-*")}
    assert after["part-00000.parquet"] == before["part-00000.parquet"]
    assert after["part-00001.parquet"] != before["part-00001.parquet"]
    for name in names:
        if name.startswith("part-"):
            assert (seq / name).read_bytes() == (par / name).read_bytes(), name

    with pytest.raises(ConfigError, match="another job"):
        characterize_database(database, seq, agents="tracks_to_predict", scenarios_per_shard=2)
    with pytest.raises(ConfigError, match="another job"):
        characterize_database(
            database, seq, FeatureConfig(social_radius=40.0), agents="all", scenarios_per_shard=2
        )


def test_malformed_scenario_is_named():
    bad = rich_scenario()
    position = bad.tracks.position.copy()
    position[0, 3, 0] = np.nan
    broken = replace(bad, scenario_id="broken-one", tracks=replace(bad.tracks, position=position))
    with pytest.raises(ScenarioFormatError, match="broken-one"):
        characterize_scenario(broken)
    wrong_rows = replace(
        bad,
        scenario_id="bad-rows",
        tracks_to_predict=np.array([99]),
        tracks_to_predict_difficulty=np.array([0]),
    )
    with pytest.raises(ScenarioFormatError, match="bad-rows"):
        characterize_scenario(wrong_rows)


def test_malformed_file_in_a_database_is_named(tmp_path):
    db = write_database(scenarios(2), tmp_path / "db", progress=False)
    victim = sorted(db.glob("sd_*.pkl"))[1]
    victim.write_bytes(b"not a pickle")
    with pytest.raises(ScenarioFormatError, match=victim.name):
        characterize_database(db, tmp_path / "out", executor=SequentialExecutor(progress=False))


def test_cli(database, tmp_path, capsys):
    assert main(["characterize", "--schema"]) == 0
    text = capsys.readouterr().out
    assert "kinematics.speed.mean" in text and "crossing_left.mttcp.value" in text
    assert f"ego vector: {ego_schema().dim} columns; social vector: {social_schema().dim} columns" in text
    assert main(["characterize", "--schema", "--format", "json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert len(payload["social"]["columns"]) == social_schema().dim
    out = tmp_path / "features"
    assert main(["characterize", str(database), "--out", str(out), "--agents", "all", "--workers", "1"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert str(out) in last and "focal agents" in last
    assert len(read_features(out)) == len(characterize_scenarios(scenarios(), agents="all"))
    assert main(["characterize", str(database)]) == 2


def _shifted(items, dx: float):
    out = []
    for scenario in items:
        position = scenario.tracks.position.copy()
        position[:, :, 0] += dx
        position[:, :, 1] *= 1.5
        out.append(replace(scenario, tracks=replace(scenario.tracks, position=position)))
    return out


def test_resume_rebuilds_the_shards_of_rewritten_scenario_files(tmp_path, capfd):
    """Same file names, new content: the stale shards are rebuilt (and said so), not skipped."""
    db = write_database(scenarios(), tmp_path / "db", progress=False)
    out = characterize_database(
        db, tmp_path / "f", agents="all", executor=SequentialExecutor(progress=False), scenarios_per_shard=2
    )
    first = {p.name: p.read_bytes() for p in out.glob("part-*.parquet")}
    changed = scenarios()
    changed[3:] = _shifted(changed[3:], 40.0)  # the scenarios of shards 1 (one of two) and 2
    write_database(changed, db, progress=False)
    capfd.readouterr()
    characterize_database(
        db, out, agents="all", executor=SequentialExecutor(progress=False), scenarios_per_shard=2
    )
    err = capfd.readouterr().err
    assert "part-00001.parquet" in err and "part-00002.parquet" in err and "part-00000.parquet" not in err
    assert (out / "part-00000.parquet").read_bytes() == first["part-00000.parquet"]
    direct = characterize_scenarios(changed, agents="all")
    got = read_features(out)
    np.testing.assert_array_equal(got.ego, direct.ego)
    np.testing.assert_array_equal(got.social, direct.social)
    np.testing.assert_array_equal(got.kalman, direct.kalman)


def test_parallel_resume_fingerprints_in_the_workers(tmp_path):
    db = write_database(scenarios(), tmp_path / "db", progress=False)
    pool = ProcessExecutor(workers=2, progress=False)
    out = characterize_database(db, tmp_path / "f", agents="all", executor=pool, scenarios_per_shard=2)
    changed = _shifted(scenarios(), 25.0)
    write_database(changed, db, progress=False)
    characterize_database(db, out, agents="all", executor=pool, scenarios_per_shard=2)
    np.testing.assert_array_equal(read_features(out).ego, characterize_scenarios(changed, agents="all").ego)


@pytest.mark.parametrize("writer", ["characterize", "write_features"])
def test_feature_folder_is_a_parquet_dataset_for_pyarrow_and_pandas(database, tmp_path, writer):
    import pandas as pd
    import pyarrow.dataset as ds

    if writer == "characterize":
        out = characterize_database(
            database,
            tmp_path / "f",
            agents="all",
            executor=SequentialExecutor(progress=False),
            scenarios_per_shard=2,
        )
    else:
        out = write_features(
            characterize_scenarios(scenarios(), agents="all"), tmp_path / "f", rows_per_part=9
        )
    expected = read_features(out)
    table = ds.dataset(out, format="parquet").to_table()
    assert table.num_rows == len(expected)
    assert sorted(table.column("scenario_id").to_pylist()) == sorted(expected.scenario_id.tolist())
    frame = pd.read_parquet(out)
    assert len(frame) == len(expected) and set(frame.columns) >= {"scenario_id", "track_id", "v_e", "v_s"}
    assert all(p.name.startswith(("_", ".")) or p.name.startswith("part-") for p in out.iterdir())


def test_old_layout_folders_are_read_but_not_resumed(database, tmp_path):
    out = characterize_database(
        database,
        tmp_path / "f",
        agents="all",
        executor=SequentialExecutor(progress=False),
        scenarios_per_shard=2,
    )
    expected = read_features(out)
    # The layout before side files were hidden: schema.json, characterize.json, part-*.parquet.done.
    (out / "_schema.json").rename(out / "schema.json")
    (out / "_characterize.json").rename(out / "characterize.json")
    for marker in out.glob("_part-*.done.json"):
        marker.rename(out / marker.name[1:].removesuffix(".json"))
    np.testing.assert_array_equal(read_features(out).ego, expected.ego)
    with pytest.raises(FeatureStoreError, match="older layout.*new output folder"):
        characterize_database(database, out, agents="all", scenarios_per_shard=2)


def test_focal_agents_never_observed_are_skipped_and_counted(tmp_path, capsys):
    base = rich_scenario()
    valid = base.tracks.valid.copy()
    position = base.tracks.position.copy()
    valid[7] = False  # a focal agent (tracks_to_predict holds row 7) that is never valid
    position[7] = np.nan
    ghost = replace(base, scenario_id="ghost", tracks=replace(base.tracks, valid=valid, position=position))
    table = characterize_scenario(ghost)
    assert str(ghost.tracks.ids[7]) not in set(map(str, table.track_id.tolist()))
    assert len(table) == len(characterize_scenario(base)) - 1
    db = write_database([ghost, *scenarios(2)], tmp_path / "db", progress=False)
    out = tmp_path / "f"
    assert main(["characterize", str(db), "--out", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "1 focal agent never valid in its history window skipped" in last
    from longcomp_bench.features.pipeline import characterize_report

    assert characterize_report(out)["skipped_unobserved"] == 1
    assert int((read_features(out).scenario_id == "ghost").sum()) == len(table)
