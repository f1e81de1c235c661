"""The WOMD conversion job and its CLI: determinism, resuming, errors, the real sample."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import pytest
from womd_test_protos import make_scenario_proto

from longcomp_bench.cli.main import main
from longcomp_bench.core.shards import read_marker
from longcomp_bench.errors import ConfigError, ScenarioFormatError, TFRecordError
from longcomp_bench.io.database import INCOMPLETE_MARKER, read_database
from longcomp_bench.io.tfrecord import write_records
from longcomp_bench.io.validate import scenario_differences
from longcomp_bench.io.womd import DONE_MARKER, convert_womd, read_womd_tfrecord
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor


def _inputs(folder: Path, files: int = 3, per_file: int = 2) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in range(files):
        path = folder / f"training.tfrecord-{f:05d}-of-{files:05d}"
        protos = [
            make_scenario_proto(f"{f:02d}{i:02d}feedbeef0000", 10 * f + i, num_tracks=4, steps=11)
            for i in range(per_file)
        ]
        write_records(path, [m.SerializeToString() for m in protos])
        paths.append(path)
    return paths


def _tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root``."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_worker_count_does_not_change_the_bytes(tmp_path: Path) -> None:
    inputs = _inputs(tmp_path / "raw")
    one = convert_womd(inputs, tmp_path / "one", SequentialExecutor(progress=False), progress=False)
    # Inputs in another order and two processes: the same database, byte for byte.
    two = convert_womd(
        inputs[::-1], tmp_path / "two", ProcessExecutor(workers=2, progress=False), progress=False
    )
    assert _tree(one) == _tree(two)
    tree = _tree(one)
    assert sum(name.endswith(DONE_MARKER) for name in tree) == 3
    assert "dataset_summary.pkl" in tree and "dataset_mapping.pkl" in tree

    db = read_database(one)
    assert db.scenario_ids == [f"{f:02d}{i:02d}feedbeef0000" for f in range(3) for i in range(2)]
    with open(one / "dataset_mapping.pkl", "rb") as fh:
        mapping = pickle.load(fh)
    assert set(mapping.values()) == {p.name for p in inputs}
    expected = list(read_womd_tfrecord(inputs[1]))
    for got, want in zip([db.get(s.scenario_id) for s in expected], expected):
        assert scenario_differences(got, want) == []


def test_resume_skips_done_shards_and_redoes_unfinished_ones(tmp_path: Path) -> None:
    inputs = _inputs(tmp_path / "raw")
    out = tmp_path / "db"
    convert_womd(inputs, out, progress=False)
    before = _tree(out)

    # Leave shard 1 as an interrupted run would: no done marker, a stray half-written file.
    shard1 = out / inputs[1].name
    (shard1 / DONE_MARKER).unlink()
    (shard1 / "sd_waymo_v1.2_stray.pkl").write_bytes(b"partial")
    convert_womd(inputs, out, progress=False)
    assert _tree(out) == before

    marker = read_marker(out / inputs[2].name / DONE_MARKER)
    assert marker is not None
    assert marker["info"] == {"num_scenarios": 2, "source_file": inputs[2].name, "version": "v1.2"}


def test_resume_checks_the_content_of_each_finished_input(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    inputs = _inputs(tmp_path / "raw")
    out = tmp_path / "db"
    convert_womd(inputs, out, progress=False)
    # New content of the same size and name (other scenario ids): the shard is rebuilt, not reused.
    replacement = [
        make_scenario_proto(f"99{i:02d}feedbeef0000", 70 + i, num_tracks=4, steps=11) for i in range(2)
    ]
    write_records(inputs[0], [m.SerializeToString() for m in replacement])
    capfd.readouterr()
    convert_womd(inputs, out, progress=False)
    assert f"{inputs[0].name}: rebuilding it" in capfd.readouterr().err
    assert read_database(out).scenario_ids[:2] == ["9900feedbeef0000", "9901feedbeef0000"]
    # Bit rot in a finished shard's input (same size): the resumed run notices and names the file.
    raw = bytearray(inputs[1].read_bytes())
    raw[40] ^= 0xFF
    inputs[1].write_bytes(bytes(raw))
    with pytest.raises(TFRecordError, match=inputs[1].name):
        convert_womd(inputs, out, progress=False)


def test_a_killed_conversion_is_refused_by_readers_with_how_to_resume(tmp_path: Path) -> None:
    from longcomp_bench.features.pipeline import characterize_database

    inputs = _inputs(tmp_path / "raw")
    out = tmp_path / "db"
    convert_womd(inputs, out, progress=False)
    # As a SIGKILL during shard 2 of a run of the version before the job marker leaves it:
    # no root summary or mapping, one shard without its done marker and summary.
    for name in ("dataset_summary.pkl", "dataset_mapping.pkl"):
        (out / name).unlink()
    for name in (DONE_MARKER, "dataset_summary.pkl", "dataset_mapping.pkl"):
        (out / inputs[2].name / name).unlink()
    for reader in (lambda: read_database(out), lambda: characterize_database(out, tmp_path / "features")):
        with pytest.raises(
            ScenarioFormatError, match=rf"{out}.*unfinished.*2 of 3 shards.*longcomp convert womd"
        ):
            reader()
    convert_womd(inputs, out, progress=False)  # resuming completes it
    assert len(read_database(out)) == 6


def test_a_conversion_killed_at_any_point_leaves_an_output_readers_refuse(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from longcomp_bench.io import womd

    inputs = _inputs(tmp_path / "raw")
    out = tmp_path / "db"
    real = womd._convert_shard

    def dies_on_the_last(task: object) -> object:
        if str(getattr(task, "source", "")).endswith(inputs[2].name):
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(womd, "_convert_shard", dies_on_the_last)
    with pytest.raises(KeyboardInterrupt):
        convert_womd(inputs, out, progress=False)
    with pytest.raises(ScenarioFormatError, match=rf"{out}: an unfinished `longcomp convert womd`"):
        read_database(out)
    monkeypatch.setattr(womd, "_convert_shard", real)
    convert_womd(inputs, out, progress=False)
    assert len(read_database(out)) == 6 and not (out / INCOMPLETE_MARKER).exists()


def test_an_input_without_records_is_refused_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    inputs = _inputs(tmp_path / "raw")
    empty = tmp_path / "raw" / "training.tfrecord-empty"
    empty.write_bytes(b"")
    with pytest.raises(ConfigError, match=rf"{empty.name}.*no records"):
        convert_womd([*inputs, empty], tmp_path / "db", progress=False)
    assert not (tmp_path / "db" / empty.name / DONE_MARKER).exists()
    assert (
        main(
            [
                "convert",
                "womd",
                "--input",
                str(tmp_path / "raw" / "training.tfrecord-*"),
                "--output",
                str(tmp_path / "db2"),
            ]
        )
        == 1
    )
    assert empty.name in capsys.readouterr().err


def test_a_scenario_id_too_long_for_a_file_name_is_named(tmp_path: Path) -> None:
    path = tmp_path / "raw" / "long.tfrecord"
    path.parent.mkdir()
    long_id = "a" * 300
    write_records(path, [make_scenario_proto(long_id, 1, num_tracks=4, steps=11).SerializeToString()])
    with pytest.raises(
        ScenarioFormatError, match=r"long\.tfrecord.*scenario 'a{20}.*300 characters.*file name"
    ):
        convert_womd([path], tmp_path / "db", progress=False)


def test_a_damaged_input_fails_naming_it_and_keeps_finished_shards(tmp_path: Path) -> None:
    inputs = _inputs(tmp_path / "raw")
    raw = bytearray(inputs[2].read_bytes())
    raw[-10] ^= 0x01
    inputs[2].write_bytes(bytes(raw))
    out = tmp_path / "db"
    with pytest.raises(
        TFRecordError, match=rf"{inputs[2].name}: record 1 at byte offset \d+: corrupt payload"
    ):
        convert_womd(inputs, out, progress=False)
    assert (out / inputs[0].name / DONE_MARKER).is_file()
    assert not (out / inputs[2].name / DONE_MARKER).exists()


def test_bad_input_lists(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no input files"):
        convert_womd([], tmp_path / "db")
    with pytest.raises(ConfigError, match="not found"):
        convert_womd([tmp_path / "missing.tfrecord"], tmp_path / "db")
    a = _inputs(tmp_path / "a", files=1)
    b = _inputs(tmp_path / "b", files=1)
    with pytest.raises(ConfigError, match="share the file name"):
        convert_womd(a + b, tmp_path / "db")


def test_cli_convert_womd(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _inputs(tmp_path / "raw", files=2, per_file=1)
    out = tmp_path / "db"
    assert (
        main(
            [
                "convert",
                "womd",
                "--input",
                str(tmp_path / "raw" / "training.tfrecord-*"),
                "--output",
                str(out),
            ]
        )
        == 0
    )
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"wrote 2 scenarios from 2 WOMD file(s) to {out}"
    assert main(["convert", "womd", "--input", str(tmp_path / "nothing-*"), "--output", str(out)]) == 1
    assert "matches no file" in capsys.readouterr().err


def test_real_sample_converts(womd_tfrecord: Path, tmp_path: Path) -> None:
    out = convert_womd([womd_tfrecord], tmp_path / "db", progress=False)
    db = read_database(out)
    assert db.scenario_ids == ["637f20cafde22ff8"]
    scenario = db[0]
    assert scenario.tracks.num_tracks == 83 and scenario.map.counts()["lane"] == 199
    assert scenario.extra_metadata["source_file"] == womd_tfrecord.name
    summary = db.summary("637f20cafde22ff8")
    assert summary["dataset"] == "waymo" and summary["track_length"] == 91
