"""ScenarioNet databases: writing, reading every layout, merging, fingerprints, bad files."""

from __future__ import annotations

import os
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from io_test_scenarios import full_scenario

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io import (
    MAPPING_FILE,
    SUMMARY_FILE,
    assert_scenarios_equal,
    database_fingerprint,
    is_scenario_file,
    merge_databases,
    read_database,
    scenario_to_sd,
    write_database,
)
from longcomp_bench.io.database import dumps_sd


def scenarios(n: int = 3, prefix: str = "s") -> list:
    return [full_scenario(num_steps=12, scenario_id=f"{prefix}{i:04d}") for i in range(n)]


def _pickle_load(path: Path):
    with open(path, "rb") as fh:
        return pickle.load(fh)


# ------------------------------------------------------------------------------------------
# writing


def test_write_layout_and_plain_pickle(tmp_path: Path):
    items = scenarios(3)
    out = write_database(items, tmp_path / "db", progress=False)
    assert out == tmp_path / "db"
    names = [f"sd_waymo_v1.2_s{i:04d}.pkl" for i in range(3)]
    assert sorted(os.listdir(out)) == sorted([*names, SUMMARY_FILE, MAPPING_FILE])
    summary = _pickle_load(out / SUMMARY_FILE)
    mapping = _pickle_load(out / MAPPING_FILE)
    assert list(summary) == names and mapping == dict.fromkeys(names, "")
    for name, scenario in zip(names, items):
        sd = _pickle_load(out / name)  # plain pickle, as ScenarioNet's read_scenario does
        assert isinstance(sd, dict) and sd["id"] == scenario.scenario_id
        meta = summary[name]
        assert isinstance(meta["ts"], list) and meta["ts"] == sd["metadata"]["ts"].tolist()
        assert meta["object_summary"] == sd["metadata"]["object_summary"]
        assert meta["sdc_id"] == "ego"


def test_write_then_read_is_lossless(tmp_path: Path):
    items = scenarios(3)
    db = read_database(write_database(items, tmp_path / "db", progress=False))
    assert len(db) == 3 and db.scenario_ids == [s.scenario_id for s in items]
    for original, back in zip(items, db):
        assert_scenarios_equal(original, back)


def test_write_is_byte_deterministic(tmp_path: Path):
    first = write_database(scenarios(2), tmp_path / "a", progress=False)
    # The same scenarios, but as read back from disk (other object sharing), written again.
    second = write_database(list(read_database(first)), tmp_path / "b", progress=False)
    for name in os.listdir(first):
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    assert database_fingerprint(first) == database_fingerprint(second)


def test_write_leaves_no_temporary_files_and_no_summary_on_failure(tmp_path: Path):
    def broken():
        yield full_scenario(scenario_id="ok0")
        raise RuntimeError("generator failed")

    with pytest.raises(RuntimeError):
        write_database(broken(), tmp_path / "db", progress=False)
    names = os.listdir(tmp_path / "db")
    assert names == ["sd_waymo_v1.2_ok0.pkl"]  # complete file, no summary, no temporary file


def test_write_rejects_duplicates_and_invalid(tmp_path: Path):
    with pytest.raises(ScenarioFormatError, match="two scenarios"):
        write_database([full_scenario(), full_scenario()], tmp_path / "dup", progress=False)
    bad = replace(full_scenario(), current_time_index=99)
    with pytest.raises(ScenarioFormatError, match="current_time_index"):
        write_database([bad], tmp_path / "bad", progress=False)


def test_float32_database(tmp_path: Path):
    out = write_database(scenarios(1), tmp_path / "db", float_dtype=np.float32, progress=False)
    sd = _pickle_load(out / "sd_waymo_v1.2_s0000.pkl")
    assert sd["tracks"]["101"]["state"]["position"].dtype == np.float32


# ------------------------------------------------------------------------------------------
# reading layouts


def _strip(folder: Path, *names: str) -> None:
    for name in names:
        (folder / name).unlink()


def test_read_without_summary_or_mapping(tmp_path: Path):
    items = scenarios(3)
    for layout, removed in (
        ("mapping_only", (SUMMARY_FILE,)),
        ("summary_only", (MAPPING_FILE,)),
        ("neither", (SUMMARY_FILE, MAPPING_FILE)),
    ):
        folder = write_database(items, tmp_path / layout, progress=False)
        _strip(folder, *removed)
        db = read_database(folder)
        assert db.scenario_ids == [s.scenario_id for s in items], layout
        assert db.get("s0001").scenario_id == "s0001"
        assert db.summary("s0002")["id"] == "s0002"


def test_legacy_numeric_names_sort_numerically(tmp_path: Path):
    folder = tmp_path / "legacy"
    folder.mkdir()
    for i, scenario in enumerate(scenarios(11)):
        (folder / f"{i}.pkl").write_bytes(dumps_sd(scenario_to_sd(scenario)))
    db = read_database(folder)
    assert db.file_names == [f"{i}.pkl" for i in range(11)]
    assert db.scenario_ids == [f"s{i:04d}" for i in range(11)]


def test_nested_sub_databases_and_scan_order(tmp_path: Path):
    root = tmp_path / "root"
    write_database(scenarios(2, "b"), root / "zeta", progress=False)
    write_database(scenarios(1, "a"), root / "alpha", progress=False)
    write_database(
        scenarios(1, "c"), root / "alpha" / "inner", progress=False
    )  # under a database: not scanned
    (root / "loose").mkdir()
    (root / "loose" / "sd_x_y_loose1.pkl").write_bytes(
        dumps_sd(scenario_to_sd(full_scenario(scenario_id="l1")))
    )
    (root / ".hidden").mkdir()
    write_database(scenarios(1, "h"), root / ".hidden" / "db", progress=False)
    (root / "notes.txt").write_text("not a scenario")
    (root / "sd_top_top_t1.pkl").write_bytes(dumps_sd(scenario_to_sd(full_scenario(scenario_id="t1"))))
    db = read_database(root)
    assert db.scenario_ids == ["t1", "a0000", "l1", "b0000", "b0001"]


def test_merge_databases(tmp_path: Path):
    root = tmp_path / "merged"
    subs = [write_database(scenarios(2, f"w{i}_"), root / f"worker_{i}", progress=False) for i in (1, 0)]
    merge_databases(root, subs)
    mapping = _pickle_load(root / MAPPING_FILE)
    assert list(mapping.values()) == ["worker_1", "worker_1", "worker_0", "worker_0"]
    db = read_database(root)
    assert db.scenario_ids == ["w1_0000", "w1_0001", "w0_0000", "w0_0001"]
    assert db.paths[2] == root / "worker_0" / "sd_waymo_v1.2_w0_0000.pkl"
    summary_bytes = (root / SUMMARY_FILE).read_bytes()
    merge_databases(root, subs)
    assert (root / SUMMARY_FILE).read_bytes() == summary_bytes
    # Layout does not change the fingerprint; content does.
    flat = write_database(list(db), tmp_path / "flat", progress=False)
    assert database_fingerprint(flat) == database_fingerprint(root)
    changed = write_database(
        [*list(db)[:3], full_scenario(num_steps=13, scenario_id="w0_0001")],
        tmp_path / "changed",
        progress=False,
    )
    assert database_fingerprint(changed) != database_fingerprint(root)


def test_merge_rejects_duplicate_file_names(tmp_path: Path):
    a = write_database(scenarios(1), tmp_path / "a", progress=False)
    b = write_database(scenarios(1), tmp_path / "b", progress=False)
    with pytest.raises(ScenarioFormatError, match="sd_waymo_v1.2_s0000.pkl"):
        merge_databases(tmp_path, [a, b])


def test_sequence_protocol(tmp_path: Path):
    db = read_database(write_database(scenarios(4), tmp_path / "db", progress=False))
    assert db[-1].scenario_id == "s0003"
    sub = db[1:3]
    assert len(sub) == 2 and sub.scenario_ids == ["s0001", "s0002"] and sub[0].scenario_id == "s0001"
    assert [s.scenario_id for s in db] == db.scenario_ids
    assert db.index_of("s0002") == 2
    with pytest.raises(IndexError):
        db[4]
    with pytest.raises(KeyError, match="nope"):
        db.get("nope")
    assert len(db.paths) == 4 and all(p.is_file() for p in db.paths)


def test_is_scenario_file():
    assert is_scenario_file("sd_waymo_v1.2_x.pkl") and is_scenario_file("12.pkl")
    assert (
        not is_scenario_file(SUMMARY_FILE)
        and not is_scenario_file("x.pkl")
        and not is_scenario_file("sd_x.json")
    )


# ------------------------------------------------------------------------------------------
# bad files


def _db_with(tmp_path: Path, payload: bytes) -> Path:
    folder = write_database(scenarios(1), tmp_path / "db", progress=False)
    (folder / "sd_waymo_v1.2_s0000.pkl").write_bytes(payload)
    return folder


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [
        (b"not a pickle at all", "cannot unpickle"),
        (b"\x80\x04\x95", "cannot unpickle"),  # truncated
        (pickle.dumps([1, 2, 3]), "expected a scenario dict"),
        (pickle.dumps({"id": "s0000"}), "field tracks: missing"),
    ],
)
def test_malformed_file_names_the_file(tmp_path: Path, payload: bytes, fragment: str):
    db = read_database(_db_with(tmp_path, payload))
    with pytest.raises(ScenarioFormatError) as info:
        db[0]
    assert "sd_waymo_v1.2_s0000.pkl" in str(info.value) and fragment in str(info.value)


def test_wrong_shape_names_file_and_field(tmp_path: Path):
    sd = scenario_to_sd(full_scenario(scenario_id="s0000"))
    sd["tracks"]["7"]["state"]["velocity"] = np.zeros((12, 3))
    db = read_database(_db_with(tmp_path, dumps_sd(sd)))
    with pytest.raises(ScenarioFormatError) as info:
        db.get("s0000")
    message = str(info.value)
    assert "sd_waymo_v1.2_s0000.pkl" in message and "tracks['7'].state.velocity" in message


def test_summary_id_mismatch(tmp_path: Path):
    other = dumps_sd(scenario_to_sd(full_scenario(scenario_id="other")))
    db = read_database(_db_with(tmp_path, other))
    with pytest.raises(ScenarioFormatError, match="summary lists 's0000'"):
        db[0]


def test_missing_listed_file_and_bad_index_files(tmp_path: Path):
    folder = write_database(scenarios(2), tmp_path / "db", progress=False)
    (folder / "sd_waymo_v1.2_s0001.pkl").unlink()
    with pytest.raises(ScenarioFormatError, match="sd_waymo_v1.2_s0001.pkl"):
        read_database(folder)
    (folder / SUMMARY_FILE).write_bytes(b"garbage")
    with pytest.raises(ScenarioFormatError, match=SUMMARY_FILE):
        read_database(folder)
    (folder / SUMMARY_FILE).write_bytes(pickle.dumps({"x.txt": {}}))
    with pytest.raises(ScenarioFormatError, match="not a scenario file name"):
        read_database(folder)
    with pytest.raises(ScenarioFormatError, match="no scenario files"):
        read_database(_empty(tmp_path))
    with pytest.raises(ScenarioFormatError, match="no such"):
        read_database(tmp_path / "absent")


def _empty(tmp_path: Path) -> Path:
    folder = tmp_path / "empty"
    folder.mkdir()
    return folder


def test_duplicate_ids_across_folders(tmp_path: Path):
    write_database(scenarios(1), tmp_path / "root" / "a", progress=False)
    write_database(
        [replace(full_scenario(scenario_id="s0000"), version="v2")], tmp_path / "root" / "b", progress=False
    )
    db = read_database(tmp_path / "root")
    assert len(db) == 2
    with pytest.raises(ScenarioFormatError, match="appears in both"):
        db.get("s0000")


# ------------------------------------------------------------------------------------------
# real samples


def test_real_scenarionet_root_finds_every_variant():
    db = read_database(shared_path("scenarionet"))
    ids = db.scenario_ids
    assert len(db) == 11
    # Folder order: nuscenes_0 (mapping only), _1 (summary only), _2 (0.pkl, 1.pkl), _3 (neither), _4, overpass.
    assert ids[:2] == ["scene-0061", "scene-0103"] and ids[-1] == "eb4b91b10ca94ff2"
    assert [p.name for p in db.paths][4:6] == ["0.pkl", "1.pkl"]
    for scenario in db:
        assert scenario.num_steps in (191, 196, 199, 201)
    assert db.summary("scene-0553")["map"] == "boston-seaport"  # from nuscenes_1's summary
    assert db.summary("scene-0916")["id"] == "scene-0916"  # no summary there: read from the file


def test_real_unitraj_parent_and_database_folder_agree():
    parent = read_database(shared_path("unitraj_nuscenes"))
    folder = read_database(shared_path("unitraj_nuscenes", "nuscenes_7"))
    summary = _pickle_load(shared_path("unitraj_nuscenes", "nuscenes_7", SUMMARY_FILE))
    assert parent.scenario_ids == folder.scenario_ids == [m["id"] for m in summary.values()]
    assert parent.paths == folder.paths


def test_real_data_rewrite_roundtrip(tmp_path: Path):
    source = read_database(shared_path("scenarionet", "nuscenes_2"))
    out = write_database(source, tmp_path / "copy", progress=False)
    for original, back in zip(source, read_database(out)):
        assert_scenarios_equal(original, back)


def test_dumps_rejects_non_plain_values():
    with pytest.raises(ScenarioFormatError, match="object"):
        dumps_sd({"x": object()})
    with pytest.raises(ScenarioFormatError, match="object arrays"):
        dumps_sd({"x": np.array([None, 1], dtype=object)})


def test_bytes_do_not_depend_on_hash_seed(tmp_path: Path):
    import subprocess
    import sys

    script = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r});"
        "from io_test_scenarios import full_scenario;"
        "from longcomp_bench.io import write_database;"
        "write_database([full_scenario()], sys.argv[1], progress=False)"
    )
    outs = []
    for seed in ("1", "2"):
        out = tmp_path / f"seed{seed}"
        env = {**os.environ, "PYTHONHASHSEED": seed}
        subprocess.run([sys.executable, "-c", script, str(out)], check=True, env=env)
        outs.append(out)
    for name in os.listdir(outs[0]):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
