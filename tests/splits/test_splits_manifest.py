from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from splits_testdata import make_agents

from longcomp_bench.errors import ManifestError
from longcomp_bench.splits.build import build_setting, write_settings
from longcomp_bench.splits.config import SPLITS, SplitConfig
from longcomp_bench.splits.manifest import (
    CARD_FORMAT,
    MANIFEST_COLUMNS,
    MANIFEST_SCHEMA,
    content_sha256,
    manifest_bytes,
    parse_manifest,
    read_card,
    read_manifest,
    sha256_file,
)


@pytest.fixture(scope="module")
def agents():
    return make_agents(n_scenarios=120, agents_per_scenario=6, n_clusters=6)


@pytest.mark.parametrize("setting", ["closed_world", "open_world"])
def test_manifest_bytes_do_not_depend_on_row_order(agents, setting: str) -> None:
    a = manifest_bytes(build_setting(agents, setting).table)
    perm = np.random.default_rng(5).permutation(len(agents))
    b = manifest_bytes(build_setting(agents.take(perm), setting).table)
    assert a == b
    assert a == manifest_bytes(build_setting(agents, setting).table)


def test_manifest_table_is_sorted_and_typed(agents) -> None:
    table = build_setting(agents, "closed_world").table
    assert table.schema.equals(MANIFEST_SCHEMA)
    sid = table.column("scenario_id").to_pylist()
    tid = table.column("track_id").to_pylist()
    assert list(zip(sid, tid)) == sorted(zip(sid, tid))
    assert set(table.column("split").to_pylist()) == set(SPLITS)
    # The manifest carries the inputs unchanged.
    order = agents.canonical_order()
    np.testing.assert_array_equal(table.column("kalman_6s").to_numpy(), agents.kalman[order, 2])
    np.testing.assert_array_equal(table.column("c_s").to_numpy(zero_copy_only=False), agents.c_s[order])


def test_written_files_are_byte_identical_and_cards_complete(agents, tmp_path: Path) -> None:
    paths_a = write_settings(agents, tmp_path / "a", command="cmd", db_fingerprint="f" * 64, dataset="toy")
    paths_b = write_settings(
        agents.take(np.arange(len(agents))[::-1]),
        tmp_path / "b",
        command="cmd",
        db_fingerprint="f" * 64,
        dataset="toy",
    )
    for setting in ("closed_world", "open_world"):
        pa_, pb = paths_a[setting], paths_b[setting]
        assert pa_.read_bytes() == pb.read_bytes()
        card_a = pa_.with_name(f"{setting}.card.json")
        assert card_a.read_bytes() == pb.with_name(f"{setting}.card.json").read_bytes()
        card = read_card(card_a)
        assert card["format"] == CARD_FORMAT
        assert card["dataset"] == "toy" and card["setting"] == setting and card["version"] == "1"
        assert card["sha256"] == sha256_file(pa_)
        assert card["source"]["database_fingerprint"] == "f" * 64
        assert card["source"]["agents"] == len(agents)
        assert card["config"] == SplitConfig().to_dict()
        assert card["command"] == "cmd"
        assert card["counts"]["total"] == len(agents)
        assert sum(card["counts"][s] for s in SPLITS) == len(agents)
        assert len(card["invariants_checked"]) >= 5
        assert "package_version" in card
        assert card["holdout"]["unseen_pairs"]
        assert pa_.relative_to(tmp_path / "a").as_posix() == f"toy/v1/{setting}.parquet"
    # No timestamps, no pandas or Arrow schema metadata in the parquet file.
    meta = pq.read_metadata(paths_a["open_world"])
    assert meta.metadata is None


def test_content_hash_ignores_the_encoding(agents, tmp_path: Path) -> None:
    table = build_setting(agents, "open_world").table
    other = tmp_path / "other.parquet"
    pq.write_table(table, other, compression="snappy", row_group_size=100)
    reread = pq.read_table(other).replace_schema_metadata(None)
    assert reread.num_rows == table.num_rows and reread.column("track_id").num_chunks > 1
    assert content_sha256(reread) == content_sha256(table)
    assert content_sha256(table.slice(10, 50)) == content_sha256(
        pa.Table.from_pylist(table.slice(10, 50).to_pylist(), schema=MANIFEST_SCHEMA)
    )
    assert content_sha256(table.slice(0, 0)) != content_sha256(table)
    changed = table.set_column(4, "c_e", pa.array(["X"] * table.num_rows))
    assert content_sha256(changed) != content_sha256(table)


def test_schema_errors_name_the_source(agents) -> None:
    table = build_setting(agents, "open_world").table
    with pytest.raises(ManifestError, match="columns"):
        manifest_bytes(table.drop_columns(["c_e"]))
    wrong = table.set_column(
        1, pa.field("track_id", pa.int32(), nullable=False), table.column("track_id").cast(pa.int32())
    )
    with pytest.raises(ManifestError, match="track_id has type int32"):
        manifest_bytes(wrong)
    with pytest.raises(ManifestError, match="not a readable parquet file"):
        parse_manifest(b"not parquet", "x.parquet")
    assert tuple(MANIFEST_COLUMNS)[3] == "split"


def test_read_manifest_checks_sha(agents, tmp_path: Path) -> None:
    paths = write_settings(agents, tmp_path, settings=["open_world"], dataset="toy")
    path = paths["open_world"]
    table = read_manifest(path, expected_sha256=sha256_file(path))
    assert table.num_rows == len(agents)
    with pytest.raises(ManifestError, match="was modified"):
        read_manifest(path, expected_sha256="0" * 64)
    with pytest.raises(ManifestError, match="does not exist"):
        read_manifest(tmp_path / "missing.parquet")
    card = json.loads(path.with_name("open_world.card.json").read_text())
    assert card["manifest"] == "open_world.parquet"
