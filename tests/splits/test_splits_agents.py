from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from splits_testdata import make_agents, write_inputs

from longcomp_bench.errors import ManifestError
from longcomp_bench.splits.agents import SplitAgents, read_agents


@pytest.fixture(scope="module")
def agents() -> SplitAgents:
    return make_agents(n_scenarios=30, agents_per_scenario=4)


def test_read_agents_joins_shuffled_shards(agents: SplitAgents, tmp_path: Path) -> None:
    feats, ctx = write_inputs(agents, tmp_path)
    got = read_agents(feats, ctx.parent)  # the folder of contexts.parquet works too
    ref = agents.take(agents.canonical_order())
    for name in (
        "scenario_id",
        "track_id",
        "object_type",
        "c_e",
        "c_s",
        "kalman",
        "kalman_mean",
        "difficulty_class",
    ):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))


def test_from_arrays_derives_mean_and_class() -> None:
    kalman = np.array([[1.0, 2.0, 3.0], [10.0, 40.0, -1.0], [-1.0, -1.0, -1.0], [20.0, 40.0, 70.0]])
    a = SplitAgents.from_arrays(["s"] * 4, [1, 2, 3, 4], ["VEHICLE"] * 4, ["e"] * 4, ["s"] * 4, kalman)
    np.testing.assert_allclose(a.kalman_mean, [2.0, 25.0, -1.0, 130.0 / 3.0])
    assert a.difficulty_class.tolist() == ["easy", "none", "none", "hard"]


def test_mismatched_inputs_are_clear_errors(agents: SplitAgents, tmp_path: Path) -> None:
    feats, ctx = write_inputs(agents, tmp_path)
    table = pq.read_table(ctx)
    pq.write_table(table.slice(1), tmp_path / "fewer.parquet")
    with pytest.raises(ManifestError, match="different agents: 1 only in the features"):
        read_agents(feats, tmp_path / "fewer.parquet")
    pq.write_table(pa.concat_tables([table, table.slice(0, 1)]), tmp_path / "dup.parquet")
    with pytest.raises(ManifestError, match="more than once"):
        read_agents(feats, tmp_path / "dup.parquet")
    otype = table.column("object_type").to_pylist()
    otype[0] = "CYCLIST" if otype[0] != "CYCLIST" else "VEHICLE"
    pq.write_table(table.set_column(2, "object_type", pa.array(otype)), tmp_path / "type.parquet")
    with pytest.raises(ManifestError, match="different object types"):
        read_agents(feats, tmp_path / "type.parquet")
    pq.write_table(table.drop_columns(["c_s"]), tmp_path / "nocs.parquet")
    with pytest.raises(ManifestError, match=r"lacks the columns \['c_s'\]"):
        read_agents(feats, tmp_path / "nocs.parquet")
    with pytest.raises(ManifestError, match="does not exist"):
        read_agents(tmp_path / "nowhere", ctx)
    with pytest.raises(ManifestError, match="context labels .* do not exist"):
        read_agents(feats, tmp_path / "nowhere.parquet")


def test_empty_labels_are_rejected() -> None:
    with pytest.raises(ManifestError, match="empty c_e"):
        SplitAgents.from_arrays(["s", "s"], [1, 2], ["VEHICLE"] * 2, ["e", ""], ["x", "y"], np.zeros((2, 3)))


def test_reads_the_files_of_the_real_upstream_writers(agents: SplitAgents, tmp_path: Path) -> None:
    features = pytest.importorskip("longcomp_bench.features")
    ctx_store = pytest.importorskip("longcomp_bench.contexts.store")
    ego, social = features.ego_schema(), features.social_schema()
    n = len(agents)
    table = features.FeatureTable(
        scenario_id=agents.scenario_id,
        track_id=agents.track_id,
        object_type=agents.object_type,
        ego=np.zeros((n, ego.dim), np.float32),
        social=np.zeros((n, social.dim), np.float32),
        kalman=agents.kalman,
        kalman_mean=agents.kalman_mean,
        difficulty_class=agents.difficulty_class,
        ego_schema=ego,
        social_schema=social,
    )
    feats = features.write_features(table, tmp_path / "features", rows_per_part=37)
    contexts = ctx_store.ContextTable(
        scenario_id=agents.scenario_id[::-1],
        track_id=agents.track_id[::-1],
        object_type=agents.object_type[::-1],
        c_e=agents.c_e[::-1],
        c_s=agents.c_s[::-1],
        z_e=np.zeros((n, 16), np.float32),
        z_s=np.zeros((n, 16), np.float32),
    )
    ctx = ctx_store.write_contexts(contexts, tmp_path / "labels")
    got = read_agents(feats, ctx)
    ref = agents.take(agents.canonical_order())
    np.testing.assert_array_equal(got.c_s, ref.c_s)
    np.testing.assert_array_equal(got.kalman, ref.kalman)
