"""TFRecord framing and CRC-32C: known values, round trips, corruption and truncation."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.errors import TFRecordError
from longcomp_bench.io import tfrecord
from longcomp_bench.io.tfrecord import (
    crc32c,
    crc32c_numpy,
    encode_record,
    iter_records,
    mask_crc,
    masked_crc32c,
    write_records,
)


def _bitwise_crc32c(data: bytes) -> int:
    """The textbook bit-at-a-time CRC-32C, independent of every table in the module."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


@pytest.mark.parametrize("crc", [crc32c, crc32c_numpy], ids=["default", "numpy fallback"])
def test_crc32c_known_values(crc) -> None:
    assert crc(b"123456789") == 0xE3069283
    assert crc(b"") == 0
    # RFC 3720 (iSCSI) appendix B.4 test vectors.
    assert crc(bytes(32)) == 0x8A9136AA
    assert crc(b"\xff" * 32) == 0x62A8AB43
    assert crc(bytes(range(32))) == 0x46DD794E
    assert crc(bytes(range(31, -1, -1))) == 0x113FDB5C
    # The same vectors, long enough for the numpy lanes (a CRC over 1,024 repeats of a block).
    assert crc(bytes(32 * 1024)) == _bitwise_crc32c(bytes(32 * 1024))


def test_the_accelerated_library_is_used_when_installed() -> None:
    library = pytest.importorskip("google_crc32c")
    assert tfrecord._ACCELERATED == (library.implementation == "c")


@pytest.mark.parametrize("size", [0, 3, 4, 511, 512, 4099, 131_073, 1_000_003])
def test_library_and_numpy_fallback_agree(size: int) -> None:
    data = np.random.default_rng(size + 7).integers(0, 256, size, dtype=np.uint8).tobytes()
    assert crc32c(data) == crc32c_numpy(data) == crc32c_numpy(memoryview(data)) == crc32c(bytearray(data))


def test_records_read_and_write_alike_without_the_library(tmp_path: Path, monkeypatch) -> None:
    payloads = [b"", b"x", np.random.default_rng(0).integers(0, 256, 70_000, dtype=np.uint8).tobytes()]
    with_library = write_records(tmp_path / "a.tfrecord", payloads)
    monkeypatch.setattr(tfrecord, "_ACCELERATED", False)
    assert write_records(tmp_path / "b.tfrecord", payloads) == with_library
    assert (tmp_path / "a.tfrecord").read_bytes() == (tmp_path / "b.tfrecord").read_bytes()
    assert list(iter_records(tmp_path / "a.tfrecord")) == payloads


# Sizes around the lane layout's edges: 16-byte lanes up to 8,192 of them (131,072 bytes), then
# longer lanes, a lane count that is not a power of two, and a WOMD-sized record.
@pytest.mark.parametrize(
    "size", [4, 5, 511, 512, 513, 1000, 4096, 4099, 65537, 131_072, 131_073, 200_003, 1_000_003]
)
def test_vector_path_equals_bitwise_reference(size: int) -> None:
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    expected = _bitwise_crc32c(data) if size <= 5000 else tfrecord._crc32c_python(data)
    assert tfrecord._crc32c_vector(memoryview(data)) == expected
    assert crc32c(data) == expected
    assert crc32c(bytearray(data)) == crc32c(memoryview(data)) == expected


@settings(max_examples=80, deadline=None)
@given(st.binary(min_size=0, max_size=3000))
def test_crc32c_matches_bitwise_reference(data: bytes) -> None:
    assert crc32c(data) == _bitwise_crc32c(data)
    if len(data) >= 4:
        assert tfrecord._crc32c_vector(memoryview(data)) == _bitwise_crc32c(data)


def test_mask_is_rotate_and_add() -> None:
    crc = 0x12345678
    rotated = ((crc >> 15) | (crc << 17)) & 0xFFFFFFFF
    assert mask_crc(crc) == (rotated + 0xA282EAD8) & 0xFFFFFFFF
    assert masked_crc32c(b"123456789") == mask_crc(0xE3069283)


def test_round_trip(tmp_path: Path) -> None:
    payloads = [b"", b"x", bytes(range(256)) * 40, np.random.default_rng(0).bytes(70_000)]
    path = tmp_path / "data.tfrecord"
    assert write_records(path, payloads) == len(payloads)
    assert path.stat().st_size == sum(16 + len(p) for p in payloads)
    assert list(iter_records(path)) == payloads
    # The framing is the documented one: length, masked CRC of the length, payload, masked CRC.
    raw = path.read_bytes()
    assert struct.unpack_from("<QI", raw, 0) == (0, masked_crc32c(struct.pack("<Q", 0)))
    assert raw[16 : 16 + 16 + 1] == encode_record(b"x")


def test_empty_file_has_no_records(tmp_path: Path) -> None:
    path = tmp_path / "empty.tfrecord"
    path.write_bytes(b"")
    assert list(iter_records(path)) == []


def _three_records(tmp_path: Path) -> tuple[Path, list[bytes], list[int]]:
    payloads = [b"first record", b"second record, longer" * 50, b"third"]
    path = tmp_path / "three.tfrecord"
    write_records(path, payloads)
    offsets = list(np.cumsum([0] + [16 + len(p) for p in payloads])[:-1])
    return path, payloads, [int(o) for o in offsets]


def test_corrupt_payload_names_file_and_offset_and_stops(tmp_path: Path) -> None:
    path, payloads, offsets = _three_records(tmp_path)
    raw = bytearray(path.read_bytes())
    raw[offsets[1] + 12 + 100] ^= 0x01  # flip one payload bit of record 1
    bad = tmp_path / "bad.tfrecord"
    bad.write_bytes(bytes(raw))
    seen = []
    with pytest.raises(
        TFRecordError, match=rf"bad\.tfrecord: record 1 at byte offset {offsets[1]}: corrupt payload"
    ):
        for payload in iter_records(bad):
            seen.append(payload)
    # Records before the damage are delivered; the ones after are not skipped silently.
    assert seen == payloads[:1]
    # Without checksums the corruption goes unnoticed, by design of that option.
    assert len(list(iter_records(bad, check_crc=False))) == 3


def test_corrupt_length_field(tmp_path: Path) -> None:
    path, _, offsets = _three_records(tmp_path)
    raw = bytearray(path.read_bytes())
    raw[offsets[2]] ^= 0x40
    path.write_bytes(bytes(raw))
    with pytest.raises(TFRecordError, match=rf"record 2 at byte offset {offsets[2]}: corrupt length"):
        list(iter_records(path))


def test_corrupt_payload_crc_bytes(tmp_path: Path) -> None:
    path, payloads, offsets = _three_records(tmp_path)
    raw = bytearray(path.read_bytes())
    raw[offsets[0] + 12 + len(payloads[0])] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(TFRecordError, match="record 0 at byte offset 0: corrupt payload"):
        list(iter_records(path))


@pytest.mark.parametrize("cut", [1, 4, 5, 9])
def test_truncated_record(tmp_path: Path, cut: int) -> None:
    path, payloads, offsets = _three_records(tmp_path)
    raw = path.read_bytes()
    path.write_bytes(raw[:-cut])
    with pytest.raises(
        TFRecordError, match=rf"three\.tfrecord: record 2 at byte offset {offsets[2]}: truncated record"
    ):
        list(iter_records(path))
    with pytest.raises(TFRecordError, match="truncated record"):
        list(iter_records(path, check_crc=False))


def test_truncated_header(tmp_path: Path) -> None:
    path, payloads, offsets = _three_records(tmp_path)
    raw = path.read_bytes()
    path.write_bytes(raw[: offsets[2] + 7])
    with pytest.raises(
        TFRecordError, match=rf"record 2 at byte offset {offsets[2]}: truncated header \(7 of 12"
    ):
        list(iter_records(path))


def test_real_womd_file_checksums(womd_tfrecord: Path) -> None:
    records = list(iter_records(womd_tfrecord))
    assert [len(r) for r in records] == [952_947]
    assert sum(16 + len(r) for r in records) == womd_tfrecord.stat().st_size
