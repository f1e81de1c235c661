"""Scenarios per second reading a ScenarioNet database, against plain unpickling (the floor).

    python benchmarks/bench_read.py                      # a generated WOMD-sized database
    python benchmarks/bench_read.py --womd FILE.tfrecord [--copies 20]   # a converted real record
    python benchmarks/bench_read.py --db PATH [--repeat 3]

Without ``--db`` it writes a database to a temporary folder first and also reports the write
rate: ``--scenarios`` WOMD-sized random scenarios (91 steps, ``--tracks`` tracks, ``--lanes``
lanes plus road lines, edges, crosswalks, 16 signals), or with ``--womd`` the first record of a
raw WOMD file replicated ``--copies`` times with distinct ids (real map topology: neighbours,
boundaries). Printed per database, best of ``--repeat`` passes, wall and CPU time:
    * unpickle only: ``pickle.load`` of every scenario file (what any reader pays);
    * read + validate: ``read_database`` iteration, as the pipeline reads;
    * read, no validate: ``read_database(validate=False)``;
and the ratio of read + validate to unpickle only (CPU time, steadier on a shared machine).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from longcomp_bench.io import (
    Lane,
    MapFeatures,
    Polygon,
    Polyline,
    Scenario,
    Tracks,
    TrafficLight,
    read_database,
    write_database,
)


def womd_sized_scenario(index: int, tracks: int, lanes: int, seed: int = 0) -> Scenario:
    """A random scenario with the array sizes of a typical WOMD scenario."""
    rng = np.random.default_rng((seed, index))
    steps = 91
    position = rng.normal(0, 50, size=(tracks, steps, 3))
    valid = rng.random((tracks, steps)) < 0.8
    track_data = Tracks(
        ids=np.array([str(1000 + i) for i in range(tracks)]),
        object_types=rng.choice(["VEHICLE", "PEDESTRIAN", "CYCLIST"], size=tracks),
        position=position,
        heading=rng.uniform(-np.pi, np.pi, size=(tracks, steps)),
        velocity=rng.normal(0, 5, size=(tracks, steps, 2)),
        size=rng.uniform(0.5, 5, size=(tracks, steps, 3)),
        valid=valid,
    )

    def line(points: int) -> np.ndarray:
        return np.cumsum(rng.normal(0, 1, size=(points, 3)), axis=0)

    lane_items = tuple(
        Lane(
            str(i),
            "LANE_SURFACE_STREET",
            line(int(rng.integers(5, 60))),
            speed_limit_mph=25.0,
            entry_lanes=(str((i + 1) % lanes),),
            exit_lanes=(str((i + 2) % lanes),),
        )
        for i in range(lanes)
    )
    base = lanes
    road_lines = tuple(
        Polyline(str(base + i), "ROAD_LINE_SOLID_SINGLE_WHITE", line(40)) for i in range(lanes // 4)
    )
    base += lanes // 4
    road_edges = tuple(Polyline(str(base + i), "ROAD_EDGE_BOUNDARY", line(60)) for i in range(lanes // 6))
    base += lanes // 6
    crosswalks = tuple(Polygon(str(base + i), "CROSSWALK", line(4)) for i in range(4))
    lights = tuple(
        TrafficLight(str(i), np.zeros(3), rng.choice(["LANE_STATE_GO", "LANE_STATE_STOP", ""], size=steps))
        for i in range(16)
    )
    return Scenario(
        scenario_id=f"bench{index:06d}",
        dataset="longcomp-synth",
        version="bench",
        timestamps=np.arange(steps) * 0.1,
        current_time_index=10,
        tracks=track_data,
        map=MapFeatures(
            lanes=lane_items, road_lines=road_lines, road_edges=road_edges, crosswalks=crosswalks
        ),
        traffic_lights=lights,
        sdc_index=0,
        tracks_to_predict=np.arange(min(8, tracks), dtype=np.int64),
        tracks_to_predict_difficulty=np.zeros(min(8, tracks), dtype=np.int64),
    )


def womd_copies(path: Path, copies: int) -> list[Scenario]:
    """The first record of a raw WOMD file, decoded, ``copies`` times with distinct scenario ids."""
    from longcomp_bench.io.tfrecord import iter_records
    from longcomp_bench.io.womd import decode_scenario

    scenario = decode_scenario(next(iter(iter_records(path))), path.name)
    return [replace(scenario, scenario_id=f"{i:04d}{scenario.scenario_id[4:]}") for i in range(copies)]


def _rate(fn, count: int, repeat: int) -> tuple[float, float]:
    """Best (wall, CPU) scenarios per second over ``repeat`` runs of ``fn``."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, max(time.process_time() - cpu, 1e-9))
    return count / best_wall, count / best_cpu


def bench(db_path: Path, repeat: int) -> None:
    db = read_database(db_path)
    paths = db.paths
    count = len(paths)

    def unpickle() -> None:
        for path in paths:
            with open(path, "rb") as fh:
                pickle.load(fh)

    def read_validated() -> None:
        # Counting forces every scenario to be loaded and built.
        assert sum(1 for _ in read_database(db_path)) == count

    def read_unvalidated() -> None:
        assert sum(1 for _ in read_database(db_path, validate=False)) == count

    floor = _rate(unpickle, count, repeat)
    validated = _rate(read_validated, count, repeat)
    unvalidated = _rate(read_unvalidated, count, repeat)
    size_mb = sum(p.stat().st_size for p in paths) / 1e6
    print(f"database {db_path} ({count} scenarios, {size_mb:.1f} MB)")
    print(f"  {'':18s} {'wall':>22s} {'CPU':>22s}")
    for name, (wall, cpu) in (
        ("unpickle only", floor),
        ("read + validate", validated),
        ("read, no validate", unvalidated),
    ):
        print(f"  {name:18s} {wall:9.1f} scen/s {1e3 / wall:6.2f} ms {cpu:9.1f} scen/s {1e3 / cpu:6.2f} ms")
    print(
        f"  read + validate takes {floor[1] / validated[1]:.2f}x the CPU time of unpickling alone "
        f"({floor[0] / validated[0]:.2f}x wall)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, action="append", help="database to read (repeatable)")
    parser.add_argument("--scenarios", type=int, default=200, help="generated scenarios (without --db)")
    parser.add_argument("--tracks", type=int, default=80, help="tracks per generated scenario")
    parser.add_argument("--lanes", type=int, default=200, help="lanes per generated scenario")
    parser.add_argument(
        "--womd", type=Path, default=None, help="a raw WOMD TFRecord; its first record is used"
    )
    parser.add_argument("--copies", type=int, default=20, help="replicas of the --womd record")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many passes")
    args = parser.parse_args(argv)
    if args.db:
        for path in args.db:
            bench(path, args.repeat)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        if args.womd:
            items = womd_copies(args.womd, args.copies)
        else:
            items = [womd_sized_scenario(i, args.tracks, args.lanes) for i in range(args.scenarios)]
        wall, cpu = time.perf_counter(), time.process_time()
        out = write_database(items, Path(tmp) / "db", progress=False)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(
            f"write: {len(items) / wall:.1f} scenarios/s wall, {len(items) / cpu:.1f} scenarios/s CPU "
            "(float64, validated, atomic, flushed to disk)"
        )
        bench(out, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
