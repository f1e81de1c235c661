"""Atomic file writes: write to a temporary file in the same folder, then rename.

Standard library only, so every stage (and the kernels of ``longcomp_bench.core``) can use it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path


def _default_file_mode() -> int:
    # mkstemp creates files 0600; results get the permissions a plain open() would give them.
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _default_file_mode()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path that replaces ``path`` atomically when the block succeeds.

    On an exception the temporary file is removed and ``path`` is left as it was, so a reader
    never sees a half-written file.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    os.chmod(tmp_name, _FILE_MODE)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically.

    Args:
        path: the file to (re)place.
        data: its new content.
        fsync: flush the data to disk before the rename (default). A writer of many files
            can turn it off and call ``fsync_files`` once for all of them before it publishes
            them (with an index or a done marker written afterwards).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, _FILE_MODE)
        # Written through mkstemp's descriptor: no second open of the temporary file.
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def fsync_files(
    paths: Iterable[str | os.PathLike[str]], folders: Iterable[str | os.PathLike[str]] = ()
) -> None:
    """Flush ``paths`` (their data) and then ``folders`` (their entries, e.g. renames) to disk.

    Files written with ``atomic_write_bytes(..., fsync=False)`` are complete for readers at
    once but may not survive a crash until this returns.
    """
    for path in paths:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    for folder in folders:
        try:
            fd = os.open(folder, os.O_RDONLY)
        except OSError:  # platforms that cannot open a folder (Windows) have nothing to flush
            continue
        # Some file systems refuse fsync on a folder; their renames are then as durable as it gets.
        with contextlib.suppress(OSError):
            os.fsync(fd)
        os.close(fd)
