"""Submission files: npz (single and sharded) and parquet round trips, streaming, numpy-only writing."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from eval_testdata import make_gt, predictions_for

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.api import validate_submission
from longcomp_bench.evaluation.submission import (
    PARQUET_LAYOUT_KEY,
    PARQUET_META_KEY,
    Submission,
    SubmissionMeta,
    SubmissionWriter,
    open_submission,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sub() -> Submission:
    return predictions_for(make_gt(50), None, seed=4)


def _assert_same(a: Submission, b: Submission) -> None:
    np.testing.assert_array_equal(a.scenario_id, b.scenario_id)
    np.testing.assert_array_equal(a.track_id, b.track_id)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    np.testing.assert_array_equal(a.probabilities, b.probabilities)
    assert a.meta == b.meta
    assert b.trajectories.dtype == np.float32 and b.track_id.dtype == np.int64


@pytest.mark.parametrize("name,shard", [("s.npz", None), ("parts", 7), ("s.parquet", None), ("s.parquet", 9)])
def test_round_trip(tmp_path, sub, name, shard):
    path = sub.write(tmp_path / name, shard_size=shard)
    _assert_same(sub, Submission.read(path))
    if name == "parts":
        assert len(list(path.glob("part-*.npz"))) == -(-len(sub) // 7)


def test_sharded_parquet_folder_and_file_list(tmp_path, sub):
    folder = sub.write(tmp_path / "pq", shard_size=20, format="parquet")
    files = sorted(folder.glob("part-*.parquet"))
    assert len(files) == 3
    _assert_same(sub, Submission.read(folder))
    _assert_same(sub, Submission.read(files))


def test_streaming_batches_cover_every_agent_once(tmp_path, sub):
    path = sub.write(tmp_path / "parts", shard_size=13)
    reader = open_submission(path)
    assert reader.num_agents == len(sub)
    batches = [b for _, b in reader.iter_batches(5)]
    assert max(len(b) for b in batches) <= 5
    joined = np.concatenate([b.trajectories for b in batches])
    np.testing.assert_array_equal(joined, sub.trajectories)
    sid, tid = reader.keys()
    np.testing.assert_array_equal(sid, sub.scenario_id)


def test_writer_streams_batches(tmp_path, sub):
    with SubmissionWriter(tmp_path / "w.parquet", sub.meta, shard_size=8) as writer:
        for start in range(0, len(sub), 11):
            part = sub.take(slice(start, start + 11))
            writer.add(part.scenario_id, part.track_id, part.trajectories, part.probabilities)
    assert pq.ParquetFile(tmp_path / "w.parquet").metadata.num_row_groups == -(-len(sub) // 8)
    _assert_same(sub, Submission.read(tmp_path / "w.parquet"))


def test_writing_is_byte_deterministic(tmp_path, sub):
    a = sub.write(tmp_path / "a.npz")
    b = sub.write(tmp_path / "b.npz")
    assert a.read_bytes() == b.read_bytes()
    with zipfile.ZipFile(a) as archive:  # still a plain numpy archive
        assert sorted(archive.namelist()) == [
            "meta.npy",
            "probabilities.npy",
            "scenario_id.npy",
            "track_id.npy",
            "trajectories.npy",
        ]
    with np.load(a) as plain:
        np.testing.assert_array_equal(plain["trajectories"], sub.trajectories)


def test_existing_target_needs_overwrite(tmp_path, sub):
    sub.write(tmp_path / "s.npz")
    with pytest.raises(ConfigError, match="overwrite"):
        sub.write(tmp_path / "s.npz")
    sub.write(tmp_path / "parts", shard_size=10)
    with pytest.raises(ConfigError, match="part files"):
        sub.write(tmp_path / "parts", shard_size=10)
    sub.take(slice(0, 10)).write(tmp_path / "parts", shard_size=10, overwrite=True)
    assert len(Submission.read(tmp_path / "parts")) == 10  # stale parts were removed


def test_meta_json_round_trip_keeps_extra_fields():
    meta = SubmissionMeta("waymo", "open_world", "test_seen", "MTR", "f" * 64, extra={"epoch": 30})
    again = SubmissionMeta.from_json(meta.to_json())
    assert again == meta


@pytest.mark.parametrize(
    "text,match", [("{", "not valid JSON"), ("[1]", "JSON object"), ('{"dataset": "x"}', "lacks the fields")]
)
def test_bad_meta_is_rejected(text, match):
    with pytest.raises(SubmissionError, match=match):
        SubmissionMeta.from_json(text, "f.npz")


def test_npz_without_arrays_or_with_pickles_is_rejected(tmp_path, sub):
    np.savez(tmp_path / "bad.npz", scenario_id=sub.scenario_id)
    with pytest.raises(SubmissionError, match="lacks the arrays"):
        open_submission(tmp_path / "bad.npz")
    np.savez(
        tmp_path / "obj.npz",
        scenario_id=sub.scenario_id.astype(object),
        track_id=sub.track_id,
        trajectories=sub.trajectories,
        probabilities=sub.probabilities,
        meta=np.array(sub.meta.to_json()),
    )
    with pytest.raises(SubmissionError, match="pickled"):
        open_submission(tmp_path / "obj.npz")


def test_shards_with_different_meta_are_rejected(tmp_path, sub):
    sub.take(slice(0, 10)).write(tmp_path / "d" / "part-00000.npz")
    other = Submission(
        sub.scenario_id[10:],
        sub.track_id[10:],
        sub.trajectories[10:],
        sub.probabilities[10:],
        SubmissionMeta("longcomp-synth", "closed_world", "test_unseen", "other", sub.meta.manifest_sha256),
    )
    other.write(tmp_path / "d" / "part-00001.npz")
    with pytest.raises(SubmissionError, match="differs"):
        open_submission(tmp_path / "d")


def test_folder_mixing_formats_is_rejected(tmp_path, sub):
    sub.write(tmp_path / "m" / "a.npz")
    sub.write(tmp_path / "m" / "b.parquet")
    with pytest.raises(SubmissionError, match="mixes"):
        open_submission(tmp_path / "m")


def _flat_table(sub, values: np.ndarray, layout: str | None) -> pa.Table:
    n = len(sub)
    flat = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 6 * 80 * 2)
    offsets = pa.array(np.arange(0, n * 6 + 1, 6, dtype=np.int32))
    probs = pa.ListArray.from_arrays(offsets, pa.array(sub.probabilities.reshape(-1).astype(np.float64)))
    table = pa.table(
        {
            "scenario_id": sub.scenario_id.tolist(),
            "track_id": sub.track_id,
            "trajectories": flat,
            "probabilities": probs,
        }
    )
    metadata = {PARQUET_META_KEY: sub.meta.to_json().encode()}
    if layout is not None:
        metadata[PARQUET_LAYOUT_KEY] = layout.encode()
    return table.replace_schema_metadata(metadata)


def test_parquet_with_variable_lists_is_accepted(tmp_path, sub):
    n = len(sub)
    leaves = pa.array(sub.trajectories.reshape(-1))
    xy = pa.ListArray.from_arrays(pa.array(np.arange(0, n * 960 + 1, 2, dtype=np.int32)), leaves)
    steps = pa.ListArray.from_arrays(pa.array(np.arange(0, n * 480 + 1, 80, dtype=np.int32)), xy)
    modes = pa.ListArray.from_arrays(pa.array(np.arange(0, n * 6 + 1, 6, dtype=np.int32)), steps)
    table = pa.table(
        {
            "scenario_id": sub.scenario_id.tolist(),
            "track_id": sub.track_id,
            "trajectories": modes,
            "probabilities": pa.FixedSizeListArray.from_arrays(pa.array(sub.probabilities.reshape(-1)), 6),
        }
    )
    pq.write_table(
        table.replace_schema_metadata({PARQUET_META_KEY: sub.meta.to_json().encode()}),
        tmp_path / "lists.parquet",
    )
    got = Submission.read(tmp_path / "lists.parquet")
    np.testing.assert_array_equal(got.trajectories, sub.trajectories)


def test_flat_parquet_rows_need_their_order_declared(tmp_path, sub):
    """960 flat floats per agent: x0, y0, x1, y1, ... and x0..x79, y0..y79 cannot be told apart."""
    pq.write_table(_flat_table(sub, sub.trajectories, "mode,step,xy"), tmp_path / "flat.parquet")
    got = Submission.read(tmp_path / "flat.parquet")
    np.testing.assert_array_equal(got.trajectories, sub.trajectories)
    np.testing.assert_allclose(got.probabilities, sub.probabilities)
    # Undeclared: refused, with the nested form and the declaration explained.
    pq.write_table(_flat_table(sub, sub.trajectories, None), tmp_path / "undeclared.parquet")
    with pytest.raises(
        SubmissionError,
        match=r"undeclared\.parquet: trajectories is a flat list.*\(6, 80, 2\)"
        r".*longcomp_trajectories_layout",
    ):
        Submission.read(tmp_path / "undeclared.parquet")
    # xs then ys (what once scored as minADE in the thousands of metres): refused, not reordered.
    xs_then_ys = np.ascontiguousarray(sub.trajectories.transpose(0, 1, 3, 2))
    pq.write_table(_flat_table(sub, xs_then_ys, "mode,xy,step"), tmp_path / "xs_ys.parquet")
    with pytest.raises(SubmissionError, match=r"layout 'mode,xy,step' is not supported.*mode,step,xy"):
        Submission.read(tmp_path / "xs_ys.parquet")
    pq.write_table(_flat_table(sub, xs_then_ys, None), tmp_path / "xs_ys_undeclared.parquet")
    with pytest.raises(SubmissionError, match="flat list"):
        validate_submission(tmp_path / "xs_ys_undeclared.parquet")


def test_parquet_without_meta_is_rejected(tmp_path, sub):
    sub.write(tmp_path / "s.parquet")
    table = pq.read_table(tmp_path / "s.parquet").replace_schema_metadata({})
    pq.write_table(table, tmp_path / "nometa.parquet")
    with pytest.raises(SubmissionError, match="meta"):
        open_submission(tmp_path / "nometa.parquet")


def test_writing_needs_only_numpy(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "from longcomp_bench.evaluation import Submission\n"
        "s = Submission.from_arrays(['a'], [1], np.zeros((1, 6, 80, 2)), np.full((1, 6), 1 / 6),\n"
        "    dataset='d', setting='closed_world', split='test_seen', method='m', manifest_sha256='0' * 64)\n"
        f"s.write({str(tmp_path / 'x.npz')!r})\n"
        "print(sorted(m for m in ('torch', 'tensorflow', 'pyarrow', 'pandas') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert (tmp_path / "x.npz").is_file()


def test_compressed_and_fortran_ordered_npz_are_read(tmp_path, sub):
    arrays = {
        "scenario_id": sub.scenario_id,
        "track_id": sub.track_id,
        "probabilities": sub.probabilities,
        "meta": np.array(sub.meta.to_json()),
    }
    np.savez_compressed(tmp_path / "c.npz", trajectories=sub.trajectories, **arrays)
    np.savez(tmp_path / "f.npz", trajectories=np.asfortranarray(sub.trajectories), **arrays)
    for name in ("c.npz", "f.npz"):
        reader = open_submission(tmp_path / name)
        batches = [b for _, b in reader.iter_batches(7)]
        np.testing.assert_array_equal(np.concatenate([b.trajectories for b in batches]), sub.trajectories)


def test_truncated_npz_is_rejected(tmp_path, sub):
    path = sub.write(tmp_path / "s.npz")
    data = path.read_bytes()
    cut = data.index(b"trajectories.npy") + 20_000  # inside the trajectories member's data
    (tmp_path / "t.npz").write_bytes(data[:cut])
    with pytest.raises(SubmissionError):
        reader = open_submission(tmp_path / "t.npz")
        list(reader.iter_batches(10))


def test_empty_submission_round_trip(tmp_path, sub):
    empty = sub.take(slice(0, 0))
    for name, shard in (("e.npz", None), ("e.parquet", None), ("parts", 5)):
        again = Submission.read(empty.write(tmp_path / name, shard_size=shard))
        assert len(again) == 0 and again.trajectories.shape == (0, 6, 80, 2)


def test_writer_copies_what_it_buffers(tmp_path, sub):
    traj = sub.trajectories.copy()
    with SubmissionWriter(tmp_path / "w.npz", sub.meta) as writer:
        writer.add(sub.scenario_id, sub.track_id, traj, sub.probabilities)
        traj[:] = 0.0  # the caller reuses its buffer
    np.testing.assert_array_equal(Submission.read(tmp_path / "w.npz").trajectories, sub.trajectories)


def test_a_sharded_parquet_submission_is_a_parquet_dataset_for_pyarrow_and_pandas(tmp_path, sub):
    import pandas as pd
    import pyarrow.dataset as ds

    folder = sub.write(tmp_path / "pq", shard_size=20, format="parquet")
    table = ds.dataset(folder, format="parquet").to_table()
    assert table.num_rows == len(sub)
    assert table.column("scenario_id").to_pylist() == sub.scenario_id.tolist()
    frame = pd.read_parquet(folder)
    assert len(frame) == len(sub) and list(frame["track_id"]) == sub.track_id.tolist()
