"""Deterministic, pickle-free storage of named numpy arrays (a zip of ``.npy`` entries).

``numpy.savez`` stamps every zip entry with the current time, so two saves of the same arrays
differ in bytes. This writer fixes the timestamps and the entry order, so a saved model is
byte-identical run to run, and ``numpy.load`` still reads it.
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Final

import numpy as np

from longcomp_bench.io.atomic import atomic_write_bytes

_ZIP_EPOCH: Final = (1980, 1, 1, 0, 0, 0)  # the earliest timestamp a zip entry can carry


def save_arrays(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically; entries in sorted name order, fixed timestamps."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(arrays):
            entry = io.BytesIO()
            np.lib.format.write_array(entry, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.external_attr = 0o644 << 16
            archive.writestr(info, entry.getvalue())
    atomic_write_bytes(path, buffer.getvalue())


def load_arrays(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read every array written by ``save_arrays`` (no pickles are ever loaded)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {name: data[name] for name in data.files}
