"""The in-memory feature table: one row per focal agent, keyed by (scenario_id, track_id)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from longcomp_bench.errors import FeatureStoreError
from longcomp_bench.features.schema import VectorSchema
from longcomp_bench.typing import Float32Array, Float64Array, Int64Array, StrArray


@dataclass(frozen=True, eq=False)
class FeatureTable:
    """Ego and social vectors and Kalman difficulty of ``N`` focal agents.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities (``longcomp_bench.io.scenario.track_id_to_int``).
        object_type: (N,) ``VEHICLE`` / ``PEDESTRIAN`` / ``CYCLIST``.
        ego: (N, D_e) float32 ego vectors ``v_e``, columns as in ``ego_schema``.
        social: (N, D_s) float32 social vectors ``v_s``, columns as in ``social_schema``.
        kalman: (N, 3) float64 Kalman difficulty in metres at 2, 4 and 6 s; -1 where undefined.
        kalman_mean: (N,) mean of the valid horizons; -1 when none is valid.
        difficulty_class: (N,) ``easy`` / ``medium`` / ``hard`` / ``none``.
        ego_schema / social_schema: the column schemas.
    """

    scenario_id: StrArray
    track_id: Int64Array
    object_type: StrArray
    ego: Float32Array
    social: Float32Array
    kalman: Float64Array
    kalman_mean: Float64Array
    difficulty_class: StrArray
    ego_schema: VectorSchema
    social_schema: VectorSchema

    def __post_init__(self) -> None:
        n = len(self.scenario_id)
        for name in ("track_id", "object_type", "ego", "social", "kalman", "kalman_mean", "difficulty_class"):
            if len(getattr(self, name)) != n:
                raise FeatureStoreError(
                    f"FeatureTable.{name} has {len(getattr(self, name))} rows, expected {n}"
                )
        if self.ego.shape[1:] != (self.ego_schema.dim,):
            raise FeatureStoreError(
                f"ego has shape {self.ego.shape}, schema has {self.ego_schema.dim} columns"
            )
        if self.social.shape[1:] != (self.social_schema.dim,):
            raise FeatureStoreError(
                f"social has shape {self.social.shape}, schema has {self.social_schema.dim} columns"
            )

    def __len__(self) -> int:
        return len(self.scenario_id)

    def take(self, rows: np.ndarray) -> FeatureTable:
        """A new table with the given rows (indices or a boolean mask)."""
        return FeatureTable(
            scenario_id=self.scenario_id[rows],
            track_id=self.track_id[rows],
            object_type=self.object_type[rows],
            ego=self.ego[rows],
            social=self.social[rows],
            kalman=self.kalman[rows],
            kalman_mean=self.kalman_mean[rows],
            difficulty_class=self.difficulty_class[rows],
            ego_schema=self.ego_schema,
            social_schema=self.social_schema,
        )
