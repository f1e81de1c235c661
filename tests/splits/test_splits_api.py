from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from splits_testdata import CURRENT, FakeDatabase, T, make_agents, make_scenario

from longcomp_bench.errors import ManifestError
from longcomp_bench.splits import SPLITS_ENV, load_split, load_splits
from longcomp_bench.splits.build import write_settings
from longcomp_bench.splits.config import SPLITS


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("splits")
    agents = make_agents(n_scenarios=40, agents_per_scenario=4, n_clusters=4)
    write_settings(agents, root, dataset="toy", command="test")
    by_scn: dict[str, list[int]] = {}
    for sid, tid in zip(agents.scenario_id.tolist(), agents.track_id.tolist()):
        by_scn.setdefault(sid, []).append(tid)
    scenarios = [make_scenario(sid, tids) for sid, tids in sorted(by_scn.items())]
    return root, agents, scenarios


@pytest.fixture
def db(built, tmp_path: Path) -> FakeDatabase:
    return FakeDatabase(tmp_path / "db", built[2])


def test_load_split_basics(built) -> None:
    root, agents, _ = built
    splits = load_splits("closed_world", SPLITS, dataset="toy", splits_dir=root)
    assert sum(len(s) for s in splits.values()) == len(agents)
    test = load_split("closed_world", "test_unseen", dataset="toy", splits_dir=root)
    assert (test.setting, test.split, test.dataset, test.version) == (
        "closed_world",
        "test_unseen",
        "toy",
        "1",
    )
    assert set(test.manifest.column("split").to_pylist()) == {"test_unseen"}
    assert test.sha256 == test.card["sha256"] and len(test.sha256) == 64
    assert len(test.keys) == len(test) and isinstance(test.keys[0], tuple)
    assert test.scenario_ids == sorted({k[0] for k in test.keys})
    assert len(test.to_pandas()) == len(test)
    assert repr(test).startswith("Split(toy v1 closed_world/test_unseen")
    hf = test.to_hf()
    assert hf.num_rows == len(test) and "c_e" in hf.column_names
    assert hf[0]["scenario_id"] == test.keys[0][0]
    # Keys are disjoint across splits.
    keys = [set(s.keys) for s in splits.values()]
    assert sum(len(k) for k in keys) == len(set().union(*keys))


def test_environment_variable_and_not_found(built, monkeypatch, tmp_path: Path) -> None:
    root = built[0]
    monkeypatch.setenv(SPLITS_ENV, os.pathsep.join([str(tmp_path / "nothing_here"), str(root)]))
    assert len(load_split("open_world", "train", dataset="toy")) > 0
    with pytest.raises(ManifestError, match="no split toy/open_world/v9.*available: .*toy/open_world/v1"):
        load_split("open_world", "train", dataset="toy", version=9)
    with pytest.raises(ManifestError, match="no split other/open_world"):
        load_split("open_world", "train", dataset="other", splits_dir=root)


def copy_tree(src: Path, dst: Path) -> Path:
    for p in src.rglob("*"):
        if p.is_file():
            (dst / p.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
            (dst / p.relative_to(src)).write_bytes(p.read_bytes())
    return dst


def test_tampered_manifest_raises(built, tmp_path: Path) -> None:
    root = copy_tree(built[0], tmp_path / "copy")
    path = root / "toy" / "v1" / "open_world.parquet"
    # Relabel one test_unseen agent as train, write a valid parquet: the sha256 catches it.
    table = pq.read_table(path)
    split = table.column("split").to_pylist()
    split[split.index("test_unseen")] = "train"
    pq.write_table(table.set_column(3, table.schema.field("split"), pa.array(split)), path)
    with pytest.raises(ManifestError, match="was modified"):
        load_split("open_world", "test_unseen", dataset="toy", splits_dir=root)
    # A card edited to the new hash disagrees with the registry.
    card_path = path.with_name("open_world.card.json")
    card = json.loads(card_path.read_text())
    card["sha256"] = "0" * 64
    card_path.write_text(json.dumps(card))
    with pytest.raises(ManifestError, match="registry"):
        load_split("open_world", "test_unseen", dataset="toy", splits_dir=root)
    # The other setting is untouched and still loads.
    assert len(load_split("closed_world", "val", dataset="toy", splits_dir=root)) > 0


def test_scenarios_and_missing_ones(built, db: FakeDatabase) -> None:
    split = load_split("closed_world", "val", dataset="toy", splits_dir=built[0])
    got = [s.scenario_id for s in split.scenarios(db)]
    assert got == split.scenario_ids
    db.scenario_ids = [s for s in db.scenario_ids if s not in split.scenario_ids[:2]]
    with pytest.raises(
        ManifestError, match=rf"2 of {len(split.scenario_ids)} scenarios .* missing.*{split.scenario_ids[0]}"
    ):
        split.scenarios(db)


def test_to_scenarionet_points_at_the_users_files(built, db: FakeDatabase, tmp_path: Path) -> None:
    split = load_split("open_world", "test_unseen", dataset="toy", splits_dir=built[0])
    out = split.to_scenarionet(db, tmp_path / "virtual")
    summary = pickle.loads((out / "dataset_summary.pkl").read_bytes())
    mapping = pickle.loads((out / "dataset_mapping.pkl").read_bytes())
    assert list(summary) == list(mapping) and len(summary) == len(split.scenario_ids)
    path_of = dict(zip(db.scenario_ids, db.paths))
    for name, rel in mapping.items():
        file = (out / rel / name).resolve()
        assert file.is_file() and not rel.startswith("/")
        sid = summary[name]["id"]
        assert file == path_of[sid].resolve()
        info = summary[name]["longcomp_split"]
        assert info["split"] == "test_unseen" and info["manifest_sha256"] == split.sha256
        expected = sorted(t for s, t in split.keys if s == sid)
        assert info["track_ids"] == expected and info["object_ids"] == [str(t) for t in expected]
    assert pq.read_table(out / "longcomp_split.parquet").num_rows == len(split)


def test_torch_dataset_items(built, db: FakeDatabase) -> None:
    split = load_split("closed_world", "train", dataset="toy", splits_dir=built[0])
    ds = split.torch_dataset(db)
    assert len(ds) == len(split)
    item = ds[0]
    sid, tid = split.keys[0]
    assert item["scenario_id"] == sid and item["track_id"] == tid and item["split"] == "train"
    assert item["history"].shape == (CURRENT + 1, 2) and item["future"].shape == (T - CURRENT - 1, 2)
    assert item["history"].dtype == torch.float32 and item["future_valid"].dtype == torch.bool
    scenario = db.get(sid)
    row = scenario.tracks.ids.tolist().index(str(tid))
    np.testing.assert_allclose(
        item["future"].numpy(), scenario.tracks.position[row, CURRENT + 1 :, :2], rtol=1e-6
    )
    assert item["kalman"].shape == (3,)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["history"].shape == (4, CURRENT + 1, 2) and len(batch["c_e"]) == 4
    shaped = split.torch_dataset(db, transform=lambda it, scn: (it["track_id"], scn.scenario_id))
    assert shaped[1] == (split.keys[1][1], split.keys[1][0])
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_with_a_real_scenarionet_database(built, tmp_path: Path) -> None:
    database = pytest.importorskip("longcomp_bench.io.database")
    db_path = database.write_database(built[2], tmp_path / "db", progress=False)
    split = load_split("closed_world", "test_unseen", dataset="toy", splits_dir=built[0])
    assert [s.scenario_id for s in split.scenarios(db_path)] == split.scenario_ids
    out = split.to_scenarionet(db_path, tmp_path / "elsewhere" / "virtual")
    virtual = database.read_database(out)
    assert sorted(virtual.scenario_ids) == split.scenario_ids
    assert virtual.get(split.scenario_ids[0]).scenario_id == split.scenario_ids[0]
    item = split.torch_dataset(db_path)[0]
    assert item["scenario_id"] == split.keys[0][0]
