"""TFRecord files without TensorFlow: framing, masked CRC-32C, streaming reads, atomic writes.

A record on disk is::

    uint64 LE  length N
    uint32 LE  masked CRC-32C of the 8 length bytes
    N bytes    payload
    uint32 LE  masked CRC-32C of the payload

Both checksums are verified. A record whose length or payload checksum does not match, or a
file that ends inside a record, raises ``TFRecordError`` naming the file, the record number and
its byte offset. Reading stops there: a corrupt length field leaves no trustworthy way to find
the next record, so the records after a bad one are never skipped silently; the caller learns
that the file is damaged instead of getting a shorter dataset.

CRC-32C (Castagnoli) comes from ``google-crc32c`` (Google's C library, with the SSE4.2 / ARMv8
CRC instructions: about 20 GB/s, a few hundredths of a millisecond per WOMD record). Where that
library is missing, or only its pure-Python build is installed, a numpy implementation gives the
same values (tested against each other and against the standard test vectors) at about
0.3-0.5 GB/s. Large buffers are split into several thousand equal lanes
that are checksummed side by side, 4 bytes per step: the register of every lane is xored with
its next word, and the two 16-bit halves of the result (read through a uint16 view, no shifts
or masks) index two 64 Ki-entry tables whose entries xor to the new register. The lane
checksums are then folded together with precomputed "append 2**k zero bytes" operators (CRC is
linear over GF(2), so crc(A || B) = shift(crc(A), len(B)) ^ crc(B) for zero-initialised
registers). Short buffers use the classic byte table in plain Python.
"""

from __future__ import annotations

import functools
import importlib
import os
import struct
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO, Final

import numpy as np

from longcomp_bench.errors import TFRecordError
from longcomp_bench.io.atomic import atomic_path


def _load_crc_library() -> Any:
    """``google_crc32c`` when installed, else None."""
    try:
        return importlib.import_module("google_crc32c")
    except ImportError:  # pragma: no cover - depends on the environment
        return None


# The accelerated library; its pure-Python fallback is slower than the numpy one below.
_crc_library: Final = _load_crc_library()
_ACCELERATED: Final = _crc_library is not None and _crc_library.implementation == "c"

CRC32C_POLY: Final = 0x82F63B78  # reflected Castagnoli polynomial
CRC_MASK_DELTA: Final = 0xA282EAD8  # TFRecord's masking constant
HEADER_BYTES: Final = 12  # uint64 length + uint32 masked CRC of the length
FOOTER_BYTES: Final = 4  # uint32 masked CRC of the payload
_U32: Final = 0xFFFFFFFF
# Below this many bytes the per-byte Python loop beats the numpy set-up cost.
_VECTOR_MIN_BYTES: Final = 512
# Lanes the vector path aims for: enough to amortise numpy's per-call cost over each step,
# few enough that the per-lane registers (4 bytes each, a few index arrays) stay in L1/L2.
_TARGET_LANES: Final = 8192
_MIN_LANE_BYTES: Final = 16
_READ_CHUNK_BYTES: Final = 1 << 20  # bytes per read when a payload is streamed in

_LENGTH = struct.Struct("<Q")
_CRC = struct.Struct("<I")


def _crc_byte_table() -> np.ndarray:
    """(256,) uint32: the register after shifting one byte value through a zero register."""
    table = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        table = np.where(table & 1, (table >> 1) ^ np.uint32(CRC32C_POLY), table >> 1).astype(np.uint32)
    return table


_TABLE8: Final = _crc_byte_table()
_TABLE8_LIST: Final = _TABLE8.tolist()


def _feed_zero_bytes(register: np.ndarray, count: int) -> np.ndarray:
    """Registers after feeding ``count`` zero bytes, one table step per byte (small ``count`` only)."""
    for _ in range(count):
        register = _TABLE8[register & 0xFF] ^ (register >> 8)
    return register


_HALF_WORDS: Final = np.arange(1 << 16, dtype=np.uint32)
# Feeding a 4-byte word w into register c gives Z4(c ^ w), Z4 = "append 4 zero bytes"; Z4 is
# linear, so it splits into the contributions of the low and the high 16 bits.
_TABLE16_LO: Final = _feed_zero_bytes(_HALF_WORDS, 4).astype(np.uint32)
_TABLE16_HI: Final = _feed_zero_bytes(_HALF_WORDS << np.uint32(16), 4).astype(np.uint32)
_BITS: Final = np.uint32(1) << np.arange(32, dtype=np.uint32)


def _apply_operator(images: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Apply a GF(2)-linear map of 32-bit registers, given by the images of its 32 unit vectors.

    Args:
        images: (32,) uint32, ``images[i]`` = map(1 << i).
        values: (K,) uint32 registers.

    Returns:
        (K,) uint32 mapped registers.
    """
    bit_set = (values[:, None] & _BITS[None, :]) != 0
    return np.bitwise_xor.reduce(np.where(bit_set, images[None, :], np.uint32(0)), axis=1).astype(np.uint32)


@functools.lru_cache(maxsize=64)
def _zero_shift_operator(log2_bytes: int) -> np.ndarray:
    """(32,) uint32 images of "append 2**log2_bytes zero bytes", by repeated squaring."""
    if log2_bytes == 0:
        return _feed_zero_bytes(_BITS.copy(), 1)
    half = _zero_shift_operator(log2_bytes - 1)
    return _apply_operator(half, half)


@functools.lru_cache(maxsize=64)
def _zero_shift_tables(log2_bytes: int) -> np.ndarray:
    """(4, 256) uint32 byte tables of "append 2**log2_bytes zero bytes" (slicing by byte)."""
    images = _zero_shift_operator(log2_bytes)
    byte_values = np.arange(256, dtype=np.uint32)
    return np.stack([_apply_operator(images, byte_values << np.uint32(8 * k)) for k in range(4)])


def _shift(registers: np.ndarray, log2_bytes: int) -> np.ndarray:
    tables = _zero_shift_tables(log2_bytes)
    return (
        tables[0][registers & 0xFF]
        ^ tables[1][(registers >> 8) & 0xFF]
        ^ tables[2][(registers >> 16) & 0xFF]
        ^ tables[3][registers >> 24]
    )


def _crc32c_vector(data: memoryview) -> int:
    """CRC-32C of a buffer of at least 4 bytes, with numpy lanes (see the module docstring)."""
    n = len(data)
    lane_log2 = max(_MIN_LANE_BYTES.bit_length() - 1, int(np.ceil(np.log2(max(n / _TARGET_LANES, 1.0)))))
    lane_bytes = 1 << lane_log2
    lanes = -(-n // lane_bytes)
    padded = np.zeros(lanes * lane_bytes, dtype=np.uint8)
    pad = padded.size - n
    # Leading zero bytes leave a zero register at zero, so front padding changes nothing, and the
    # initial register 0xFFFFFFFF is the same as xoring 0xFF into the first 4 data bytes.
    padded[pad:] = np.frombuffer(data, dtype=np.uint8)
    padded[pad : pad + 4] ^= np.uint8(0xFF)
    # (steps, lanes): one contiguous row of words per step.
    words = np.ascontiguousarray(padded.view("<u4").reshape(lanes, lane_bytes // 4).T)
    register = np.zeros(lanes, dtype=np.uint32)
    mixed = np.empty(lanes, dtype=np.uint32)
    # The low and high 16 bits of every mixed register, as a (2, lanes) view.
    halves = mixed.view(np.uint16).reshape(lanes, 2).T
    if sys.byteorder == "big":
        halves = halves[::-1]
    # intp copies of the halves: table gathers with intp indices skip numpy's index conversion.
    index = np.empty((2, lanes), dtype=np.intp)
    low, high = index
    for column in words:
        np.bitwise_xor(register, column, out=mixed)
        index[...] = halves
        np.bitwise_xor(_TABLE16_LO.take(low), _TABLE16_HI.take(high), out=register)
    # Fold lanes pairwise: a power-of-two count, padded with zero lanes in front (no effect).
    levels = max(0, (lanes - 1).bit_length())
    folded = np.zeros(1 << levels, dtype=np.uint32)
    folded[folded.size - lanes :] = register
    for level in range(levels):
        folded = _shift(folded[0::2], lane_log2 + level) ^ folded[1::2]
    return int(folded[0]) ^ _U32


def _crc32c_python(data: bytes | bytearray | memoryview) -> int:
    register = _U32
    table = _TABLE8_LIST
    for byte in bytes(data):
        register = table[(register ^ byte) & 0xFF] ^ (register >> 8)
    return register ^ _U32


def crc32c_numpy(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C of ``data`` without the library: numpy lanes, or a byte table for short buffers."""
    view = memoryview(data).cast("B")
    if len(view) < _VECTOR_MIN_BYTES:
        return _crc32c_python(view)
    return _crc32c_vector(view)


def crc32c(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C (Castagnoli) of ``data``: ``crc32c(b"123456789") == 0xE3069283``.

    ``google-crc32c`` computes it when its compiled build is installed, else ``crc32c_numpy``.
    """
    if _ACCELERATED:
        return int(_crc_library.value(data))
    return crc32c_numpy(data)


def mask_crc(crc: int) -> int:
    """TFRecord's masking of a CRC: rotate right by 15 bits, then add 0xA282EAD8 (mod 2**32)."""
    return ((((crc >> 15) | (crc << 17)) & _U32) + CRC_MASK_DELTA) & _U32


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The masked CRC-32C stored in TFRecord framing."""
    return mask_crc(crc32c(data))


def _read_exactly(fh: BinaryIO, count: int) -> bytes:
    """Up to ``count`` bytes; fewer only at end of file. Streams so a bogus length cannot OOM."""
    if count <= _READ_CHUNK_BYTES:
        return fh.read(count)
    parts = []
    remaining = count
    while remaining > 0:
        part = fh.read(min(remaining, _READ_CHUNK_BYTES))
        if not part:
            break
        parts.append(part)
        remaining -= len(part)
    return b"".join(parts)


def iter_records(path: str | os.PathLike[str], *, check_crc: bool = True) -> Iterator[bytes]:
    """Stream the payloads of a TFRecord file, verifying both checksums of every record.

    Args:
        path: an uncompressed TFRecord file.
        check_crc: verify the masked CRC-32C of each length and payload (default). Turning it
            off still detects truncation, not corruption.

    Yields:
        Each record's payload bytes, in file order.

    Raises:
        TFRecordError: a checksum mismatch or a file that ends inside a record, naming the file,
            the record number and its byte offset. Nothing after that record is yielded.
    """
    path = Path(path)
    offset = 0
    index = 0
    with open(path, "rb") as fh:
        while True:
            header = fh.read(HEADER_BYTES)
            if not header:
                return
            where = f"{path}: record {index} at byte offset {offset}"
            if len(header) < HEADER_BYTES:
                raise TFRecordError(
                    f"{where}: truncated header ({len(header)} of {HEADER_BYTES} bytes before end of file)"
                )
            length_bytes = header[:8]
            (length,) = _LENGTH.unpack(length_bytes)
            (length_crc,) = _CRC.unpack_from(header, 8)
            if check_crc and masked_crc32c(length_bytes) != length_crc:
                raise TFRecordError(
                    f"{where}: corrupt length field (masked CRC-32C {masked_crc32c(length_bytes):#010x} "
                    f"!= stored {length_crc:#010x}); the rest of the file cannot be located"
                )
            payload = _read_exactly(fh, length)
            footer = fh.read(FOOTER_BYTES) if len(payload) == length else b""
            if len(footer) < FOOTER_BYTES:
                raise TFRecordError(
                    f"{where}: truncated record: header announces {length} payload bytes + "
                    f"{FOOTER_BYTES} CRC bytes, only {len(payload) + len(footer)} remain in the file"
                )
            if check_crc:
                (payload_crc,) = _CRC.unpack(footer)
                actual = masked_crc32c(payload)
                if actual != payload_crc:
                    raise TFRecordError(
                        f"{where}: corrupt payload of {length} bytes (masked CRC-32C {actual:#010x} "
                        f"!= stored {payload_crc:#010x})"
                    )
            yield payload
            offset += HEADER_BYTES + length + FOOTER_BYTES
            index += 1


def encode_record(payload: bytes | bytearray | memoryview) -> bytes:
    """One framed TFRecord record (header, payload, footer) for ``payload``."""
    length_bytes = _LENGTH.pack(len(payload))
    return b"".join(
        (
            length_bytes,
            _CRC.pack(masked_crc32c(length_bytes)),
            bytes(payload),
            _CRC.pack(masked_crc32c(payload)),
        )
    )


def write_records(path: str | os.PathLike[str], payloads: Iterable[bytes | bytearray | memoryview]) -> int:
    """Write ``payloads`` as an uncompressed TFRecord file, atomically.

    Returns:
        The number of records written.
    """
    count = 0
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            for payload in payloads:
                fh.write(encode_record(payload))
                count += 1
            fh.flush()
            os.fsync(fh.fileno())
    return count
