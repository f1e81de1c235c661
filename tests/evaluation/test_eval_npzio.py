"""Row-range reading of .npz members: every member's CRC-32 is checked while it is streamed."""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
from eval_testdata import make_gt, predictions_for

from longcomp_bench.errors import ManifestError, SubmissionError
from longcomp_bench.evaluation.api import evaluate, validate_submission
from longcomp_bench.evaluation.evaluator import EvalConfig
from longcomp_bench.evaluation.groundtruth import GroundTruth
from longcomp_bench.evaluation.npzio import NpyMember, write_npz

SPLIT = "test_unseen"


def flip_member_byte(path: Path, member: str, position: float = 0.5) -> None:
    """Flip one bit inside the stored bytes of ``member`` (file size unchanged, like bit rot)."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    raw[start + int(info.compress_size * position)] ^= 0x10
    path.write_bytes(bytes(raw))


def test_a_flipped_bit_is_named_by_file_and_member_on_every_read_path(tmp_path: Path) -> None:
    values = np.arange(4000, dtype=np.float64).reshape(1000, 4)
    for compressed in (False, True):
        path = tmp_path / f"a{int(compressed)}.npz"
        if compressed:
            np.savez_compressed(path, x=values)
        else:
            with open(path, "wb") as fh:
                write_npz(fh, {"x": values})
        np.testing.assert_array_equal(NpyMember(path, "x").read(), values)
        flip_member_byte(path, "x.npy", 0.9)
        with pytest.raises(ValueError, match=r"member x\.npy.*CRC-32"):
            NpyMember(path, "x").read()
        with pytest.raises(ValueError, match=r"member x\.npy.*CRC-32"):
            list(NpyMember(path, "x").iter_rows(64))


def test_a_corrupt_submission_is_refused_by_validate_and_evaluate(tmp_path: Path) -> None:
    gt = make_gt(60)
    path = predictions_for(gt, SPLIT).write(tmp_path / "sub.npz")
    flip_member_byte(path, "trajectories.npy")
    with pytest.raises(zipfile.BadZipFile):  # what unzip -t and np.load say
        np.load(path)["trajectories"]
    match = r"sub\.npz: member trajectories\.npy .*CRC-32"
    with pytest.raises(SubmissionError, match=match):
        validate_submission(path, split=SPLIT, gt=gt)
    with pytest.raises(SubmissionError, match=match):
        evaluate(path, split=SPLIT, gt=gt, config=EvalConfig(n_bootstrap=0))


def test_a_corrupt_meta_or_key_member_is_refused(tmp_path: Path) -> None:
    gt = make_gt(60)
    for member in ("meta.npy", "track_id.npy"):
        path = predictions_for(gt, SPLIT).write(tmp_path / f"{member}.npz")
        flip_member_byte(path, member, 0.95)
        with pytest.raises(SubmissionError, match=rf"member {member.replace('.', chr(92) + '.')}"):
            validate_submission(path, split=SPLIT, gt=gt)


def test_a_corrupt_ground_truth_cache_is_refused(tmp_path: Path) -> None:
    path = make_gt(60).save(tmp_path / "gt.npz")
    flip_member_byte(path, "future.npy")
    with pytest.raises(ManifestError, match=r"gt\.npz: .*member future\.npy .*CRC-32"):
        GroundTruth.load(path)
