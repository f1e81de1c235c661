"""The converted database's bytes: pinned across the conversion speed-ups, and independent of the CRC code.

The digests below were recorded with the converter as it was before its decoding and checksums
were made faster; a change that moves any byte of a converted scenario, summary or mapping fails
here. (The done markers are left out: they describe the job, not the data.)
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from womd_test_protos import make_scenario_proto

from longcomp_bench.io import tfrecord
from longcomp_bench.io.tfrecord import write_records
from longcomp_bench.io.womd import convert_womd
from longcomp_bench.parallel import SequentialExecutor

SMALL_DIGESTS = {
    "dataset_mapping.pkl": "748b00b7c337b4615d3359d75f15008fb1c4ad9d309f0f43a85c467ab4e002e7",
    "dataset_summary.pkl": "71ba1982bead0e38746d6f48836955358c0982cd3b9b43fb76aa150f8ea0167f",
    "training.tfrecord-00000-of-00001/dataset_mapping.pkl": "f651a66731ee2fa966ae4d14c220b3965dd30d1e1a40510796968b010fa00744",
    "training.tfrecord-00000-of-00001/dataset_summary.pkl": "71ba1982bead0e38746d6f48836955358c0982cd3b9b43fb76aa150f8ea0167f",
    "training.tfrecord-00000-of-00001/sd_waymo_v1.2_00cafe0000feed00.pkl": "38393b1eb82f74003f9e1b94c7ca42b12109a31e7dab501308851b9fc2d8ece8",
    "training.tfrecord-00000-of-00001/sd_waymo_v1.2_01cafe0000feed00.pkl": "6527c52cef03fd70c41eb78faff00a53653df4a4aa974af23d288ec9a34ee821",
    "training.tfrecord-00000-of-00001/sd_waymo_v1.2_02cafe0000feed00.pkl": "e4e943f1aa6bab2b21c93eda968d5ce1bb60990e3fa79f497af22946d2f61c61",
}
REAL_SAMPLE_DIGESTS = {
    "dataset_mapping.pkl": "aee253cfdf8290f8a1d6b14b1f1bdd2e2887e6582d8f72ef46b18a932fd45c73",
    "dataset_summary.pkl": "83d6bd5af36a26bdcbfb2c62854a54a43876110dc372f8167d7b562273349984",
    "motion_data_one_scenario.tfrecord/dataset_mapping.pkl": "a2dc9cdbf03466d48742a0750b6daf4aa13b82b53db9e8fcbc3262ec1b317721",
    "motion_data_one_scenario.tfrecord/dataset_summary.pkl": "83d6bd5af36a26bdcbfb2c62854a54a43876110dc372f8167d7b562273349984",
    "motion_data_one_scenario.tfrecord/sd_waymo_v1.2_637f20cafde22ff8.pkl": "37394e09f4c0ca88dd8000827c50d8b78c0f50dfd9b9765a94cce3fb5e765947",
}


def _pickles(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every .pkl file under ``root``."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*.pkl"))
    }


def _small_input(folder: Path) -> Path:
    path = folder / "training.tfrecord-00000-of-00001"
    protos = [
        make_scenario_proto(f"{i:02d}cafe0000feed00", 100 + i, num_tracks=6, steps=91) for i in range(3)
    ]
    write_records(path, [m.SerializeToString() for m in protos])
    return path


def _convert(inputs: list[Path], out: Path) -> dict[str, str]:
    convert_womd(inputs, out, SequentialExecutor(progress=False), progress=False)
    return _pickles(out)


def test_generated_records_convert_to_the_pinned_bytes(tmp_path: Path) -> None:
    assert _convert([_small_input(tmp_path)], tmp_path / "db") == SMALL_DIGESTS


def test_the_crc_implementation_does_not_change_the_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = _small_input(tmp_path)
    with_library = _convert([source], tmp_path / "a")
    monkeypatch.setattr(tfrecord, "_ACCELERATED", False)
    assert _convert([source], tmp_path / "b") == with_library


def test_real_sample_converts_to_the_pinned_bytes(womd_tfrecord: Path, tmp_path: Path) -> None:
    assert _convert([womd_tfrecord], tmp_path / "db") == REAL_SAMPLE_DIGESTS
