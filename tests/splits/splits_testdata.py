"""Synthetic split inputs for the splits tests: agents with context labels and Kalman difficulty."""

from __future__ import annotations

import pickle
import zlib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from longcomp_bench.io.scenario import Scenario, Tracks
from longcomp_bench.splits.agents import SplitAgents

TYPES = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
TYPE_WEIGHTS = (0.7, 0.2, 0.1)


def make_agents(
    n_scenarios: int = 300, agents_per_scenario: int = 8, n_clusters: int = 11, seed: int = 0
) -> SplitAgents:
    """Agents whose ego/social clusters co-occur unevenly and whose difficulty depends on them.

    Difficulty: a lognormal around a per-(type, cluster) scale, so context averages differ; about
    3% of agents have no defined difficulty (-1), as short histories give in real data.
    """
    rng = np.random.default_rng(seed)
    n = n_scenarios * agents_per_scenario
    scenario_id = np.repeat([f"scn{i:05d}" for i in range(n_scenarios)], agents_per_scenario)
    track_id = np.tile(np.arange(agents_per_scenario, dtype=np.int64) * 7 + 100, n_scenarios)
    otype = np.asarray(TYPES)[rng.choice(3, size=n, p=TYPE_WEIGHTS)]
    # Zipf-like cluster popularity and a preferred social cluster per ego cluster.
    pop = 1.0 / np.arange(1, n_clusters + 1)
    k_e = rng.choice(n_clusters, size=n, p=pop / pop.sum())
    k_s = np.where(
        rng.random(n) < 0.5, (k_e * 3) % n_clusters, rng.choice(n_clusters, size=n, p=pop / pop.sum())
    )
    c_e = np.char.add(np.char.add(otype, "/"), k_e.astype(str))
    c_s = np.char.add(np.char.add(otype, "/"), k_s.astype(str))
    scale_e = rng.uniform(1.0, 20.0, size=n_clusters)
    scale_s = rng.uniform(1.0, 20.0, size=n_clusters)
    base = scale_e[k_e] + scale_s[k_s]
    k2 = base * rng.lognormal(0.0, 0.5, size=n) * 0.3
    kalman = np.stack([k2, k2 * 2.2, k2 * 3.5], axis=1)
    undefined = rng.random(n) < 0.03
    kalman[undefined] = -1.0
    return SplitAgents.from_arrays(scenario_id, track_id, otype, c_e, c_s, kalman)


def write_inputs(
    agents: SplitAgents, root: Path, n_parts: int = 3, shuffle_seed: int = 1
) -> tuple[Path, Path]:
    """Write a feature store (``part-*.parquet``, shuffled rows) and ``contexts.parquet`` as the
    upstream stages do; returns ``(features_dir, contexts_file)``."""
    rng = np.random.default_rng(shuffle_seed)
    n = len(agents)
    dim = 4
    feats = root / "features"
    feats.mkdir(parents=True, exist_ok=True)
    order = rng.permutation(n)
    for i, rows in enumerate(np.array_split(order, n_parts)):
        vec = rng.normal(size=(len(rows), dim)).astype(np.float32)
        table = pa.table(
            {
                "scenario_id": pa.array(agents.scenario_id[rows], pa.string()),
                "track_id": pa.array(agents.track_id[rows], pa.int64()),
                "object_type": pa.array(agents.object_type[rows], pa.string()),
                "v_e": pa.FixedSizeListArray.from_arrays(pa.array(vec.ravel()), dim),
                "v_s": pa.FixedSizeListArray.from_arrays(pa.array(vec.ravel()), dim),
                "kalman_2s": agents.kalman[rows, 0],
                "kalman_4s": agents.kalman[rows, 1],
                "kalman_6s": agents.kalman[rows, 2],
                "kalman_mean": agents.kalman_mean[rows],
                "difficulty_class": pa.array(agents.difficulty_class[rows], pa.string()),
            }
        )
        pq.write_table(table, feats / f"part-{i:05d}.parquet")
    corder = rng.permutation(n)
    z = rng.normal(size=(n, 16)).astype(np.float32)
    contexts = pa.table(
        {
            "scenario_id": pa.array(agents.scenario_id[corder], pa.string()),
            "track_id": pa.array(agents.track_id[corder], pa.int64()),
            "object_type": pa.array(agents.object_type[corder], pa.string()),
            "c_e": pa.array(agents.c_e[corder], pa.string()),
            "c_s": pa.array(agents.c_s[corder], pa.string()),
            "z_e": pa.FixedSizeListArray.from_arrays(pa.array(z.ravel()), 16),
            "z_s": pa.FixedSizeListArray.from_arrays(pa.array(z.ravel()), 16),
        }
    )
    ctx = root / "labels" / "contexts.parquet"
    ctx.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(contexts, ctx)
    return feats, ctx


T, CURRENT = 91, 10


def make_scenario(scenario_id: str, track_ids: list[int]) -> Scenario:
    ids = [str(t) for t in track_ids] + ["5"]
    a = len(ids)
    rng = np.random.default_rng(zlib.crc32(scenario_id.encode()))
    position = np.cumsum(rng.normal(size=(a, T, 3)), axis=1)
    valid = np.ones((a, T), dtype=bool)
    valid[0, :3] = False
    tracks = Tracks(
        ids=np.array(ids),
        object_types=np.array(["VEHICLE"] * a),
        position=position,
        heading=rng.normal(size=(a, T)),
        velocity=rng.normal(size=(a, T, 2)),
        size=np.ones((a, T, 3)),
        valid=valid,
    )
    return Scenario(
        scenario_id=scenario_id,
        dataset="toy",
        timestamps=np.arange(T) * 0.1,
        current_time_index=CURRENT,
        tracks=tracks,
    )


class FakeDatabase:
    """The interface of ``longcomp_bench.io.database.ScenarioDatabase`` that splits use."""

    def __init__(self, root: Path, scenarios: list[Scenario]) -> None:
        self._by_id = {s.scenario_id: s for s in scenarios}
        self.scenario_ids = [s.scenario_id for s in scenarios]
        self.paths = []
        for i, s in enumerate(scenarios):
            path = root / f"shard_{i % 2}" / f"sd_toy_v1_{s.scenario_id}.pkl"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(pickle.dumps({"id": s.scenario_id}))
            self.paths.append(path)

    def get(self, scenario_id: str) -> Scenario:
        return self._by_id[scenario_id]

    def summary(self, scenario_id: str) -> dict:
        s = self._by_id[scenario_id]
        return {"id": scenario_id, "object_summary": {t: {"type": "VEHICLE"} for t in s.tracks.ids.tolist()}}
