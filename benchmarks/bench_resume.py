"""What the reliability checks cost: resuming a finished job, and the CRC-32 of streamed .npz members.

1. ``characterize_database`` on a synthetic database, then again into the same folder: the rerun
   reads no scenario, but hashes every scenario file (streamed) to check that each finished part
   was built from the files there now. Printed: CPU seconds of both runs and their ratio.
2. Reading the trajectories of an ``.npz`` submission in batches (``NpyMember.iter_rows``, which
   folds every block into a running CRC-32), against a plain ``readinto`` of the same bytes in
   the same run (the floor). Printed: MB/s of both and their ratio.

CPU time of this process (sequential executor) is the per-core cost even on a shared machine.

    python benchmarks/bench_resume.py --scenarios 200 --agents 20000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from longcomp_bench.evaluation.npzio import NpyMember
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.features import characterize_database
from longcomp_bench.parallel import SequentialExecutor


def cpu_seconds(fn) -> float:  # type: ignore[no-untyped-def]
    start = time.process_time()
    fn()
    return time.process_time() - start


def bench_characterize(root: Path, scenarios: int) -> None:
    from longcomp_bench.synth import write_synthetic_database

    db = write_synthetic_database(root / "db", scenarios, seed=0, executor=SequentialExecutor(progress=False))
    size = sum(p.stat().st_size for p in db.rglob("*.pkl"))
    out = root / "features"
    executor = SequentialExecutor(progress=False)
    fresh = cpu_seconds(lambda: characterize_database(db, out, executor=executor))
    resumed = cpu_seconds(lambda: characterize_database(db, out, executor=executor))
    print(
        f"characterize {scenarios} scenarios ({size / 1e6:.1f} MB of scenario files): fresh {fresh:.2f} s CPU, "
        f"resumed (every part reused after hashing its files) {resumed:.2f} s CPU, ratio {resumed / fresh:.3f}"
    )


def bench_npz(root: Path, agents: int, batch: int) -> None:
    rng = np.random.default_rng(0)
    traj = rng.normal(size=(agents, 6, 80, 2)).astype(np.float32)
    prob = np.full((agents, 6), 1 / 6, dtype=np.float32)
    path = Submission.from_arrays(
        [f"s{i}" for i in range(agents)],
        np.arange(agents),
        traj,
        prob,
        dataset="d",
        setting="closed_world",
        split="test_seen",
        method="m",
        manifest_sha256="0" * 64,
    ).write(root / "sub.npz")
    member = NpyMember(path, "trajectories")
    nbytes = traj.nbytes

    def checked() -> None:
        for _ in member.iter_rows(batch):
            pass

    def plain() -> None:
        buffer = np.empty((batch, 6, 80, 2), dtype=np.float32)
        with open(path, "rb") as fh:
            fh.seek(member._data_offset)
            left = nbytes
            while left:
                view = memoryview(buffer).cast("B")[: min(left, buffer.nbytes)]
                left -= fh.readinto(view)

    checked()  # warm the page cache for both
    best_checked = min(cpu_seconds(checked) for _ in range(3))
    best_plain = min(cpu_seconds(plain) for _ in range(3))
    print(
        f"npz trajectories of {agents} agents ({nbytes / 1e6:.0f} MB), batches of {batch}: with CRC-32 "
        f"{nbytes / 1e6 / best_checked:.0f} MB/s CPU, plain read {nbytes / 1e6 / best_plain:.0f} MB/s CPU, "
        f"ratio {best_checked / best_plain:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenarios", type=int, default=200, help="synthetic scenarios to characterize")
    parser.add_argument("--agents", type=int, default=20_000, help="agents of the .npz submission")
    parser.add_argument("--batch", type=int, default=4096, help="agents per streamed batch")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bench_characterize(Path(tmp), args.scenarios)
        bench_npz(Path(tmp), args.agents, args.batch)


if __name__ == "__main__":
    main()
