"""longcomp_bench.features: ego and social characterization and Kalman difficulty of focal agents.

``characterize_scenario`` turns one scenario into a ``FeatureTable`` (one row per focal agent,
keyed by ``(scenario_id, track_id)``) holding the fixed-length ego and social vectors ``v_e`` and
``v_s`` (columns named by ``ego_schema`` / ``social_schema``) and the UniTraj Kalman difficulty;
``characterize_database`` does it for a whole database into a sharded, resumable feature folder.
"""

from __future__ import annotations

from longcomp_bench.features.config import (
    AGENT_CATEGORIES,
    AGENT_SELECTIONS,
    DEVICE_TYPES,
    GEOMETRY_TYPES,
    LANE_CATEGORIES,
    LIGHT_CATEGORIES,
    FeatureConfig,
)
from longcomp_bench.features.difficulty import (
    DIFFICULTY_CLASSES,
    HORIZONS_STEPS,
    difficulty_class,
    kalman_difficulty,
    kalman_mean,
)
from longcomp_bench.features.pipeline import (
    characterize_database,
    characterize_scenario,
    characterize_scenarios,
    select_focal_agents,
)
from longcomp_bench.features.schema import Column, VectorSchema
from longcomp_bench.features.store import FeatureStoreError, read_features, write_features
from longcomp_bench.features.table import FeatureTable
from longcomp_bench.features.vectors import EGO_GROUPS, SOCIAL_GROUPS, ego_schema, social_schema

__all__ = [
    "AGENT_CATEGORIES",
    "AGENT_SELECTIONS",
    "DEVICE_TYPES",
    "DIFFICULTY_CLASSES",
    "EGO_GROUPS",
    "GEOMETRY_TYPES",
    "HORIZONS_STEPS",
    "LANE_CATEGORIES",
    "LIGHT_CATEGORIES",
    "SOCIAL_GROUPS",
    "Column",
    "FeatureConfig",
    "FeatureStoreError",
    "FeatureTable",
    "VectorSchema",
    "characterize_database",
    "characterize_scenario",
    "characterize_scenarios",
    "difficulty_class",
    "ego_schema",
    "kalman_difficulty",
    "kalman_mean",
    "read_features",
    "select_focal_agents",
    "social_schema",
    "write_features",
]
