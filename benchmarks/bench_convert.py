"""Throughput of the raw WOMD converter against its floor: parsing the records plus pickling the result.

Replicates one record (a real WOMD ``Scenario`` from ``--input``, or a synthetic record of
realistic size) ``--copies`` times with distinct scenario ids into a temporary TFRecord, then
times, in this one process:

* the floor: ``Scenario.FromString`` of the full message tree (parse alone), plus a plain
  ``pickle.dumps`` of the very SD dicts the converter writes for the same records;
* view parse: the column-wise view the decoder uses;
* read + CRC: streaming the file with both checksums verified;
* decode: read + CRC + parse + decode into ``Scenario`` objects;
* convert: the whole ``convert_womd`` job (decode, validate, SD dict, pickle, atomic writes,
  one flush to disk per shard);

and then each step of the write path, timed per scenario inside a job-like loop (validate,
SD dict, MetaDrive's sanity check, the deterministic pickle and plain ``pickle.dumps`` for
comparison, the atomic write, the flush to disk).

Usage: ``python benchmarks/bench_convert.py [--input training.tfrecord-00000-of-01000] [--copies 40]``
"""

from __future__ import annotations

import argparse
import os
import pickle
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from longcomp_bench.io import tfrecord
from longcomp_bench.io.atomic import atomic_write_bytes, fsync_files
from longcomp_bench.io.database import pickle_canonical, summary_entry
from longcomp_bench.io.objects import relaxed_gc
from longcomp_bench.io.scenarionet import PICKLE_PROTOCOL, check_sd, scenario_to_sd
from longcomp_bench.io.tfrecord import crc32c, iter_records, write_records
from longcomp_bench.io.validate import validate_scenario
from longcomp_bench.io.womd import convert_womd, read_womd_tfrecord
from longcomp_bench.io.womd_proto import SCENARIO_CLASS, SCENARIO_VIEW_CLASS
from longcomp_bench.parallel import SequentialExecutor


def synthetic_payload(seed: int = 0, tracks: int = 83, steps: int = 91, lanes: int = 200) -> bytes:
    """A WOMD-sized record: 83 tracks x 91 states, ~300 map features, 12 signals per step."""
    rng = np.random.default_rng(seed)
    msg = SCENARIO_CLASS(scenario_id="0000synthetic000", current_time_index=10, sdc_track_index=0)
    msg.timestamps_seconds.extend((np.arange(steps) * 0.1).tolist())
    for i in range(tracks):
        track = msg.tracks.add(id=1000 + i, object_type=1 + i % 3)
        for t in range(steps):
            if (t + i) % 3 == 0:
                track.states.add(center_z=-0.01, valid=False)
            else:
                x, y, z, vx, vy = rng.uniform(-100, 100, 5)
                length, width, height = rng.uniform(0.5, 5.0, 3)
                heading = rng.uniform(-np.pi, np.pi)
                track.states.add(
                    center_x=x,
                    center_y=y,
                    center_z=z,
                    length=length,
                    width=width,
                    height=height,
                    heading=heading,
                    velocity_x=vx,
                    velocity_y=vy,
                    valid=True,
                )
    for i in range(3):
        msg.tracks_to_predict.add(track_index=i, difficulty=i % 3)
    for j in range(lanes):
        feature = msg.map_features.add(id=j)
        for x, y, z in rng.uniform(-100, 100, (60, 3)):
            feature.lane.polyline.add(x=x, y=y, z=z)
        feature.lane.type = 2
        feature.lane.speed_limit_mph = 25.0
        feature.lane.exit_lanes.extend([(j + 1) % lanes])
        neighbor = feature.lane.left_neighbors.add(
            feature_id=(j + 2) % lanes, self_end_index=59, neighbor_end_index=59
        )
        neighbor.boundaries.add(lane_end_index=59, boundary_feature_id=lanes, boundary_type=1)
        feature.lane.right_boundaries.add(lane_end_index=59, boundary_feature_id=lanes + 1, boundary_type=2)
        feature.lane.left_boundaries.add(lane_end_index=59, boundary_feature_id=lanes, boundary_type=1)
    for j in range(90):
        feature = msg.map_features.add(id=lanes + j)
        for x, y, z in rng.uniform(-100, 100, (60, 3)):
            (feature.road_line if j % 2 else feature.road_edge).polyline.add(x=x, y=y, z=z)
        (feature.road_line if j % 2 else feature.road_edge).type = 1
    for _ in range(steps):
        step = msg.dynamic_map_states.add()
        for lane in range(12):
            entry = step.lane_states.add(lane=lane, state=4 + lane % 3)
            entry.stop_point.x, entry.stop_point.y, entry.stop_point.z = 1.0, 2.0, 0.5
    return msg.SerializeToString()


def replicate(payload: bytes, copies: int) -> list[bytes]:
    """``copies`` versions of one record that differ only in their 16-character scenario id."""
    msg = SCENARIO_CLASS.FromString(payload)
    base = msg.scenario_id or "0" * 16
    out = []
    for i in range(copies):
        msg.scenario_id = f"{i:04d}{base[4:]}"
        out.append(msg.SerializeToString())
    return out


def rate(fn: Callable[[], int], repeats: int) -> tuple[float, float]:
    """Best (wall, CPU) scenarios per second over ``repeats`` runs of ``fn`` (which returns its count).

    CPU time (this process) is steadier than wall time on a shared machine but leaves out the
    time spent waiting for the disk.
    """
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        count = fn()
        best_wall = max(best_wall, count / (time.perf_counter() - wall))
        best_cpu = max(best_cpu, count / max(time.process_time() - cpu, 1e-9))
    return best_wall, best_cpu


def write_path_steps(path: Path, folder: Path, repeats: int) -> dict[str, float]:
    """Each step of the conversion's write path, timed per scenario as the job runs them.

    One scenario at a time (decoded, validated, converted, pickled, written, then dropped), so
    memory behaves as in the job, with the collector relaxed as in the job. Best of
    ``repeats`` passes for each step; the flush is wall time (it waits for the disk).
    """
    steps = (
        "validate_scenario",
        "scenario_to_sd",
        "check_sd (no type walk)",
        "deterministic pickle (canonical dict)",
        "plain pickle.dumps, for comparison",
        "summary entry",
        "atomic write, no flush",
        "flush to disk, one pass per shard",
    )
    best = dict.fromkeys(steps, float("inf"))
    for _ in range(repeats):
        spent = dict.fromkeys(steps, 0.0)
        written = []
        count = 0
        with relaxed_gc():
            for index, scenario in enumerate(read_womd_tfrecord(path)):
                written.append(folder / f"{index}.pkl")
                clock = [time.process_time()]
                validate_scenario(scenario)
                clock.append(time.process_time())
                sd = scenario_to_sd(scenario)
                clock.append(time.process_time())
                check_sd(sd, check_types=False)
                clock.append(time.process_time())
                blob = pickle_canonical(sd)
                clock.append(time.process_time())
                pickle.dumps(sd, protocol=PICKLE_PROTOCOL)
                clock.append(time.process_time())
                summary_entry(sd["metadata"])
                clock.append(time.process_time())
                atomic_write_bytes(written[-1], blob, fsync=False)
                clock.append(time.process_time())
                for step, start, end in zip(steps, clock, clock[1:]):
                    spent[step] += end - start
                count += 1
        wall = time.perf_counter()
        fsync_files(written, [folder])
        spent[steps[7]] = time.perf_counter() - wall
        for step in steps:
            best[step] = min(best[step], spent[step] / count * 1e3)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--input", type=Path, default=None, help="a WOMD Scenario TFRecord; its first record is used"
    )
    parser.add_argument("--copies", type=int, default=40, help="records in the benchmark file (default 40)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement; the best is kept")
    args = parser.parse_args()

    payload = next(iter(iter_records(args.input))) if args.input else synthetic_payload()
    payloads = replicate(payload, args.copies)
    source = str(args.input) if args.input else "synthetic record"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "training.tfrecord-00000-of-00001"
        write_records(path, payloads)
        n = len(payloads)

        def parse() -> int:
            for p in payloads:
                SCENARIO_CLASS.FromString(p)
            return n

        # The SD dicts of the same records, built once, outside every timing.
        sds = [scenario_to_sd(scenario) for scenario in read_womd_tfrecord(path)]

        def pickle_only() -> int:
            for sd in sds:
                pickle.dumps(sd, protocol=PICKLE_PROTOCOL)
            return n

        def view_parse() -> int:
            for p in payloads:
                SCENARIO_VIEW_CLASS.FromString(p)
            return n

        def crc_only() -> int:
            for p in payloads:
                crc32c(p)
            return n

        def read() -> int:
            return sum(1 for _ in iter_records(path))

        def decode() -> int:
            return sum(1 for _ in read_womd_tfrecord(path))

        runs = iter(range(10**6))

        def convert(validate: bool) -> Callable[[], int]:
            def job() -> int:
                convert_womd(
                    [path],
                    Path(tmp) / f"db{next(runs)}",
                    SequentialExecutor(progress=False),
                    validate=validate,
                    progress=False,
                )
                return n

            return job

        results = {
            "parse alone (full message tree)": rate(parse, args.repeats),
            "pickle.dumps of the SD dicts": rate(pickle_only, args.repeats),
            "view parse (decoder's schema)": rate(view_parse, args.repeats),
            "CRC-32C of the payload": rate(crc_only, args.repeats),
            "read + both CRCs": rate(read, args.repeats),
            "decode (read + CRC + parse + Scenario)": rate(decode, args.repeats),
            "convert, no validation": rate(convert(False), args.repeats),
            "convert (full job)": rate(convert(True), args.repeats),
        }

        steps = write_path_steps(path, Path(tmp) / "stages", args.repeats)
    crc = "google-crc32c" if getattr(tfrecord, "_ACCELERATED", False) else "numpy fallback"
    print(
        f"input: {source}, {n} records of {len(payload) / 1e6:.2f} MB, one process; CRC-32C: {crc}; "
        f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(f"{'':42s} {'wall':>13s} {'':>15s} {'CPU':>13s}")
    for name, (wall, cpu) in results.items():
        print(
            f"{name:42s} {wall:8.1f} scen/s {1e3 / wall:7.2f} ms/scen {cpu:8.1f} scen/s {1e3 / cpu:7.2f} ms/scen"
        )
    print("write path, step by step (ms/scenario, CPU; wall for the flush):")
    for name, ms in steps.items():
        print(f"  {name:40s} {ms:7.2f}")
    # Times per scenario add up: the floor is parse + pickle.dumps, each measured on the same records.
    parse_wall, parse_cpu = (1.0 / r for r in results["parse alone (full message tree)"])
    pickle_wall, pickle_cpu = (1.0 / r for r in results["pickle.dumps of the SD dicts"])
    floor_wall, floor_cpu = parse_wall + pickle_wall, parse_cpu + pickle_cpu
    print(
        f"floor (parse + pickle.dumps): {floor_wall * 1e3:.2f} ms/scen wall, {floor_cpu * 1e3:.2f} ms/scen CPU"
    )
    for label, key in (
        ("conversion", "convert (full job)"),
        ("decode", "decode (read + CRC + parse + Scenario)"),
    ):
        wall, cpu = (1.0 / r for r in results[key])
        print(
            f"{label} / floor: {wall / floor_wall:.1f}x wall, {cpu / floor_cpu:.1f}x CPU (target <= 2x); "
            f"/ parse alone: {wall / parse_wall:.1f}x wall, {cpu / parse_cpu:.1f}x CPU"
        )


if __name__ == "__main__":
    main()
