"""Atomic writes and the flush to disk that a database write does once, before its summary."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from io_test_scenarios import full_scenario

from longcomp_bench.io import SUMMARY_FILE, database, write_database
from longcomp_bench.io.atomic import atomic_write_bytes, fsync_files


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "file.bin"
    atomic_write_bytes(target, b"first")
    atomic_write_bytes(target, b"second", fsync=False)
    assert target.read_bytes() == b"second"
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"second"
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.bin"]


def test_fsync_files_flushes_files_and_folders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    paths = [tmp_path / f"{i}.bin" for i in range(3)]
    for path in paths:
        atomic_write_bytes(path, b"x", fsync=False)
    synced: list[int] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    fsync_files(paths, [tmp_path])
    assert len(synced) == 4


def test_database_write_flushes_every_file_before_the_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[tuple[list[Path], list[Path], bool]] = []
    real = database.fsync_files

    def recording(paths: list[Path], folders: list[Path] = ()) -> None:
        paths, folders = list(paths), list(folders)
        calls.append((paths, folders, (tmp_path / "db" / SUMMARY_FILE).exists()))
        real(paths, folders)

    monkeypatch.setattr(database, "fsync_files", recording)
    items = [full_scenario(scenario_id=f"f{i:03d}") for i in range(3)]
    out = write_database(items, tmp_path / "db", progress=False)
    scenario_files = sorted(p for p in out.iterdir() if p.name.startswith("sd_"))
    # First call: all scenario files and the folder, while no summary exists yet.
    assert sorted(calls[0][0]) == scenario_files and calls[0][1] == [out] and calls[0][2] is False
    # Last call: the folder again, for the renames of the mapping and summary.
    assert calls[-1][0] == [] and calls[-1][1] == [out]


def test_a_scratch_database_write_never_waits_for_the_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(fd: int) -> None:
        raise AssertionError("fsync called with durable=False")

    monkeypatch.setattr(os, "fsync", refuse)
    out = write_database([full_scenario()], tmp_path / "db", progress=False, durable=False)
    assert (out / SUMMARY_FILE).is_file()


def test_atomic_files_get_ordinary_permissions(tmp_path) -> None:
    import os
    import stat

    from longcomp_bench.io.atomic import atomic_path, atomic_write_bytes

    umask = os.umask(0)
    os.umask(umask)
    atomic_write_bytes(tmp_path / "a.bin", b"x")
    with atomic_path(tmp_path / "b.bin") as tmp:
        tmp.write_bytes(b"y")
    for name in ("a.bin", "b.bin"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask
