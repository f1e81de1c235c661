"""Reading arrays of an ``.npz`` archive in row ranges, with bounded memory.

``np.load`` reads a whole member through the zip layer, which copies it several times and checks
its CRC-32. Members written by ``np.savez`` are stored uncompressed, so their bytes sit at a fixed
offset in the file: this module reads row ranges straight into numpy buffers from there (one copy,
like a plain ``read``). Compressed members (``np.savez_compressed``) are streamed through the zip
layer instead. Numpy and the standard library only.

Every member's CRC-32 is checked on every path: the fast path folds each block it reads into a
running CRC-32 (``zlib.crc32``) and compares it with the archive's record before it hands out
the member's last block, so a reader that reads a member to its end never gets the data of a
corrupt one without a ``ValueError`` naming the member. (A reader that stops early has not read,
and so not verified, the rest.)
"""

from __future__ import annotations

import io
import os
import struct
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Final

import numpy as np

_LOCAL_HEADER: Final = b"PK\x03\x04"
_FIXED_DATE: Final = (1980, 1, 1, 0, 0, 0)  # zip member timestamp, fixed so equal arrays give equal bytes
_LOCAL_HEADER_BYTES: Final = 30  # fixed part of a zip local file header


def _read_header(fh: IO[bytes]) -> tuple[tuple[int, ...], bool, np.dtype]:
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f".npy format version {version} is not supported (1.0 or 2.0)")
    if dtype.hasobject:
        raise ValueError("holds Python objects (pickled); store plain numeric or str arrays")
    return tuple(int(s) for s in shape), bool(fortran), dtype


class NpyMember:
    """One array of an ``.npz`` archive.

    Args:
        path: the archive.
        name: the array name (the member is ``name.npy``).

    Attributes:
        shape, dtype, fortran_order: from the member's ``.npy`` header.

    Raises:
        KeyError: no such member.
        ValueError: a malformed member (messages name what is wrong, not the file: callers add it).
    """

    def __init__(self, path: str | os.PathLike[str], name: str) -> None:
        self.path = Path(path)
        self.name = name
        with zipfile.ZipFile(self.path) as zf:
            info = zf.getinfo(f"{name}.npy")
            self._stored = info.compress_type == zipfile.ZIP_STORED
            self._expected_crc = info.CRC
            self._member_bytes = info.file_size
            if not self._stored:
                with zf.open(info) as fh:
                    self.shape, self.fortran_order, self.dtype = _read_header(fh)
                return
        with open(self.path, "rb") as fh:
            fh.seek(info.header_offset)
            local = fh.read(_LOCAL_HEADER_BYTES)
            if len(local) != _LOCAL_HEADER_BYTES or local[:4] != _LOCAL_HEADER:
                raise ValueError(f"member {name}.npy has a corrupt zip header")
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            self._member_offset = info.header_offset + _LOCAL_HEADER_BYTES + name_len + extra_len
            fh.seek(self._member_offset)
            self.shape, self.fortran_order, self.dtype = _read_header(fh)
            self._data_offset = fh.tell()
            # The .npy header is part of the member: its bytes start the running CRC-32.
            fh.seek(self._member_offset)
            self._header_crc = zlib.crc32(fh.read(self._data_offset - self._member_offset))

    def _crc_error(self, got: int) -> ValueError:
        return ValueError(
            f"member {self.name}.npy fails its CRC-32 check (the archive records {self._expected_crc:08x}, "
            f"its bytes give {got:08x}): the file is corrupt"
        )

    def _read_member(self) -> bytes:
        """The member's bytes through the zip layer, which checks the CRC-32 at the end."""
        try:
            with zipfile.ZipFile(self.path) as zf, zf.open(f"{self.name}.npy") as fh:
                return fh.read()
        except zipfile.BadZipFile as exc:
            raise ValueError(
                f"member {self.name}.npy fails its CRC-32 check ({exc}): the file is corrupt"
            ) from exc

    @property
    def num_rows(self) -> int:
        """Rows of the member: its first dimension (1 for a 0-d array)."""
        return self.shape[0] if self.shape else 1

    def _row_bytes(self) -> int:
        return int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize

    def read(self) -> np.ndarray:
        """The whole array (its CRC-32 checked)."""
        if self.fortran_order or not self.shape or not self.num_rows:
            # Small or hand-made members: read whole through the zip layer.
            return np.lib.format.read_array(io.BytesIO(self._read_member()), allow_pickle=False)
        return next(self.iter_rows(self.num_rows))

    def iter_rows(self, batch_rows: int) -> Iterator[np.ndarray]:
        """Consecutive row blocks of at most ``batch_rows`` rows (C order; read-only for compressed members).

        Raises:
            ValueError: the member is truncated or fails its CRC-32 check (raised before the last
                block is yielded).
        """
        if self.fortran_order:
            # Fortran-ordered members cannot be cut into row blocks; they come from small hand-made files.
            whole = self.read()
            for start in range(0, self.num_rows, batch_rows):
                yield np.ascontiguousarray(whole[start : start + batch_rows])
            return
        row_bytes = self._row_bytes()
        if self._stored:
            with open(self.path, "rb") as fh:
                fh.seek(self._data_offset)
                crc = self._header_crc
                for start in range(0, self.num_rows, batch_rows):
                    count = min(batch_rows, self.num_rows - start)
                    out = np.empty((count, *self.shape[1:]), dtype=self.dtype)
                    view = out.data.cast("B") if out.nbytes else b""
                    got = fh.readinto(view) if out.nbytes else 0
                    if got != out.nbytes:
                        raise ValueError(f"member {self.name}.npy is truncated ({got} of {out.nbytes} bytes)")
                    crc = zlib.crc32(view, crc)
                    if start + count == self.num_rows:
                        # Bytes after the array data (none in files numpy writes) belong to the member too.
                        rest = (
                            self._member_bytes
                            - (self._data_offset - self._member_offset)
                            - self.num_rows * row_bytes
                        )
                        if rest > 0:
                            crc = zlib.crc32(fh.read(rest), crc)
                        if crc != self._expected_crc:
                            raise self._crc_error(crc)
                    yield out
            return
        try:
            with zipfile.ZipFile(self.path) as zf, zf.open(f"{self.name}.npy") as fh:
                _read_header(fh)
                for start in range(0, self.num_rows, batch_rows):
                    count = min(batch_rows, self.num_rows - start)
                    data = fh.read(count * row_bytes)
                    if len(data) != count * row_bytes:
                        raise ValueError(f"member {self.name}.npy is truncated")
                    if start + count == self.num_rows:
                        fh.read()  # to the end of the member, where the zip layer checks the CRC-32
                    yield np.frombuffer(data, dtype=self.dtype).reshape((count, *self.shape[1:]))
        except zipfile.BadZipFile as exc:
            raise ValueError(
                f"member {self.name}.npy fails its CRC-32 check ({exc}): the file is corrupt"
            ) from exc


def write_npz(fh: IO[bytes], arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` to the open binary file ``fh`` as an uncompressed ``.npz``, byte-deterministically.

    The same layout as ``np.savez`` (``name.npy`` members, stored, zip64), but every member gets a
    fixed timestamp, so the same arrays always produce the same bytes. Pickles are refused.
    """
    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_DATE)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o600 << 16
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
