"""The one sha256 helper: files streamed, arrays with dtype and shape, canonical JSON."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.core.hashing import canonical_json, sha256_array, sha256_bytes, sha256_file, sha256_json


def test_file_hash_is_streamed_and_equals_hashlib_over_the_bytes(tmp_path: Path) -> None:
    data = np.random.default_rng(0).integers(0, 256, size=3 * 1024 + 17, dtype=np.uint8).tobytes()
    path = tmp_path / "blob.bin"
    path.write_bytes(data)
    want = hashlib.sha256(data).hexdigest()
    # Chunks smaller than the file, of a size that does not divide it: the same digest.
    assert sha256_file(path, chunk_bytes=1000) == want == sha256_file(path) == sha256_bytes(data)
    with pytest.raises(OSError):
        sha256_file(tmp_path / "absent.bin")


def test_array_hash_depends_on_dtype_shape_and_values_not_on_memory_layout() -> None:
    a = np.arange(6, dtype=np.int64).reshape(2, 3)
    assert sha256_array(a) == sha256_array(np.asfortranarray(a)) == sha256_array(a.copy())
    assert sha256_array(a) != sha256_array(a.reshape(3, 2))
    assert sha256_array(a) != sha256_array(a.astype(np.float64))
    b = a.copy()
    b[1, 2] += 1
    assert sha256_array(a) != sha256_array(b)
    assert sha256_array(np.array(["x", "yz"])) != sha256_array(np.array(["xy", "z"]))
    with pytest.raises(TypeError, match="object arrays"):
        sha256_array(np.array([object()]))


def test_json_hash_ignores_key_order() -> None:
    assert canonical_json({"b": 1, "a": [1, 2]}) == '{"a":[1,2],"b":1}'
    assert sha256_json({"b": 1, "a": 2}) == sha256_json({"a": 2, "b": 1}) != sha256_json({"a": 2, "b": 2})
