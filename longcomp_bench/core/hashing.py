"""sha256 of bytes, files and arrays: the package's one hashing helper.

Files are hashed streamed, ``HASH_CHUNK_BYTES`` at a time, so hashing a file of any size holds
one chunk in memory. Arrays are hashed with their dtype and shape, so two arrays with the same
bytes but another meaning (``(2, 3)`` against ``(3, 2)``, int64 against float64) differ.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Final, Protocol

import numpy as np

HASH_CHUNK_BYTES: Final = 1 << 20  # 1 MiB per read while hashing a file


class Digest(Protocol):
    """What ``hashlib.sha256()`` offers and the ``update_*`` helpers need."""

    def update(self, data: bytes, /) -> None:
        """Feed ``data`` into the digest."""
        ...


def sha256_bytes(data: bytes | bytearray | memoryview) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def update_from_file(
    digest: Digest, path: str | os.PathLike[str], chunk_bytes: int = HASH_CHUNK_BYTES
) -> int:
    """Feed the bytes of the file ``path`` into ``digest``, streamed; returns the number of bytes read.

    Raises:
        OSError: the file cannot be read (callers name the stage's error type).
    """
    size = 0
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(chunk_bytes), b""):
            digest.update(chunk)
            size += len(chunk)
    return size


def sha256_file(path: str | os.PathLike[str], chunk_bytes: int = HASH_CHUNK_BYTES) -> str:
    """Hex sha256 of a file's bytes, read ``chunk_bytes`` at a time.

    Raises:
        OSError: the file cannot be read.
    """
    digest = hashlib.sha256()
    update_from_file(digest, path, chunk_bytes)
    return digest.hexdigest()


def update_from_array(digest: Digest, array: np.ndarray) -> None:
    """Feed an array into ``digest``: its dtype, its shape, then its bytes in C order.

    Object arrays have no stable bytes and are refused (``TypeError``); string arrays (``U``,
    ``S``) are hashed through their fixed-width buffer.
    """
    value = np.asarray(array)
    if value.dtype.hasobject:
        raise TypeError("object arrays cannot be hashed; convert them to str or numbers first")
    digest.update(f"{value.dtype.str}{value.shape}".encode("ascii"))
    digest.update(np.ascontiguousarray(value).tobytes())


def sha256_array(array: np.ndarray) -> str:
    """Hex sha256 of an array's dtype, shape and C-order bytes (see ``update_from_array``)."""
    digest = hashlib.sha256()
    update_from_array(digest, array)
    return digest.hexdigest()


def canonical_json(value: Any) -> str:
    """``value`` as JSON with sorted keys and no spaces: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True)


def sha256_json(value: Any) -> str:
    """Hex sha256 of ``canonical_json(value)``."""
    return sha256_bytes(canonical_json(value).encode("ascii"))
