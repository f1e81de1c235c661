"""Feature tables with planted cluster structure, for tests, benchmarks and documentation.

Like ``sklearn.datasets.make_blobs`` for the context stage: every agent belongs to a known ego
group and an independently drawn social group, so a context model can be checked for recovering
them (adjusted Rand index) without any real data.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from longcomp_bench.features.schema import Column, VectorSchema
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.typing import Int64Array

_AGENTS_PER_SCENARIO = 8


@dataclass(frozen=True, eq=False)
class PlantedFeatures:
    """A feature table and the groups planted in it.

    Attributes:
        table: N agents.
        ego_group: (N,) planted ego group of each agent, in [0, n_groups).
        social_group: (N,) planted social group of each agent, drawn independently of the ego group.
    """

    table: FeatureTable
    ego_group: Int64Array
    social_group: Int64Array


def planted_schema(axis: str, n_continuous: int, n_onehot: int = 4) -> VectorSchema:
    """A schema of ``n_continuous`` continuous columns, a ``n_onehot``-way one-hot and 2 valid bits."""
    columns = [Column("signal", f"x{i:03d}", "mean", "continuous", "m") for i in range(n_continuous)]
    columns += [Column("category", "kind", f"=C{i}", "onehot") for i in range(n_onehot)]
    columns += [
        Column("signal", "present", "valid", "valid"),
        Column("category", "present", "valid", "valid"),
    ]
    return VectorSchema(axis=axis, columns=tuple(columns))  # type: ignore[arg-type]


def _block(
    rng: np.random.Generator,
    groups: Int64Array,
    n_groups: int,
    schema: VectorSchema,
    separation: float,
    rank: int,
) -> np.ndarray:
    """(N, D) vectors: group centres in a random rank-``rank`` subspace, noise, mixed column units."""
    n = groups.size
    n_cont = int(schema.scaled_mask().sum())
    n_onehot = sum(c.kind == "onehot" for c in schema.columns)
    centres = rng.normal(size=(n_groups, rank)) * separation
    basis = np.linalg.qr(rng.normal(size=(n_cont, rank)))[0].T  # (rank, n_cont), orthonormal rows
    signal = centres[groups] @ basis + rng.normal(size=(n, n_cont))
    # Columns in very different units, so that standardization is needed.
    scale = 10.0 ** rng.uniform(-1.0, 2.0, size=n_cont)
    offset = rng.normal(size=n_cont) * 50.0
    category = (groups + (rng.random(n) < 0.1) * rng.integers(1, n_onehot, size=n)) % n_onehot
    valid = (rng.random((n, 2)) > 0.05).astype(np.float64)
    return np.concatenate([signal * scale + offset, np.eye(n_onehot)[category], valid], axis=1)


def make_planted_features(
    agents_per_type: Mapping[str, int],
    n_groups: int = 11,
    seed: int = 0,
    *,
    ego_dim: int = 24,
    social_dim: int = 48,
    separation: float = 6.0,
    rank: int = 4,
) -> PlantedFeatures:
    """A feature table whose agents fall into ``n_groups`` ego and ``n_groups`` social groups per type.

    Args:
        agents_per_type: agents of each object type, e.g. ``{"VEHICLE": 600, "CYCLIST": 40}``.
        n_groups: planted groups per (axis, type).
        seed: random seed; the same arguments give the same table.
        ego_dim: continuous columns of the ego vectors (plus a 4-way one-hot and 2 valid bits).
        social_dim: continuous columns of the social vectors (plus a 4-way one-hot and 2 valid bits).
        separation: spread of group centres in units of the within-group noise.
        rank: dimension of the subspace holding the group centres.

    Returns:
        The table (agents of each type in one block, 8 agents per scenario) and the planted groups.
    """
    rng = np.random.default_rng(seed)
    ego_schema = planted_schema("ego", ego_dim)
    social_schema = planted_schema("social", social_dim)
    types, ego_blocks, social_blocks, ego_groups, social_groups = [], [], [], [], []
    for object_type, n in agents_per_type.items():
        g_e = rng.integers(0, n_groups, size=n)
        g_s = rng.integers(0, n_groups, size=n)
        ego_blocks.append(_block(rng, g_e, n_groups, ego_schema, separation, rank))
        social_blocks.append(_block(rng, g_s, n_groups, social_schema, separation, rank))
        types += [object_type] * n
        ego_groups.append(g_e)
        social_groups.append(g_s)
    n_total = len(types)
    index = np.arange(n_total)
    table = FeatureTable(
        scenario_id=np.char.add("planted-", np.char.zfill((index // _AGENTS_PER_SCENARIO).astype(str), 5)),
        track_id=(index % _AGENTS_PER_SCENARIO + 100).astype(np.int64),
        object_type=np.asarray(types, dtype=str),
        ego=np.concatenate(ego_blocks).astype(np.float32),
        social=np.concatenate(social_blocks).astype(np.float32),
        kalman=np.full((n_total, 3), -1.0),
        kalman_mean=np.full(n_total, -1.0),
        difficulty_class=np.full(n_total, "none"),
        ego_schema=ego_schema,
        social_schema=social_schema,
    )
    return PlantedFeatures(
        table, np.concatenate(ego_groups).astype(np.int64), np.concatenate(social_groups).astype(np.int64)
    )
