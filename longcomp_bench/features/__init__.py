"""longcomp_bench.features: ego and social characterization and Kalman difficulty of focal agents.

``characterize_scenario`` turns one scenario into a ``FeatureTable`` (one row per focal agent,
keyed by ``(scenario_id, track_id)``) holding the fixed-length ego and social vectors ``v_e`` and
``v_s`` (columns named by ``ego_schema`` / ``social_schema``) and the UniTraj Kalman difficulty;
``characterize_database`` does it for a whole database into a sharded, resumable feature folder.

The names below are imported on first use, so that importing one module of this package (for
example ``features.difficulty``) does not load the whole pipeline (scipy, the map index).
"""

from __future__ import annotations

import importlib
from typing import Any, Final

_EXPORTS: Final = {
    "AGENT_CATEGORIES": "config",
    "AGENT_SELECTIONS": "config",
    "DEVICE_TYPES": "config",
    "GEOMETRY_TYPES": "config",
    "LANE_CATEGORIES": "config",
    "LIGHT_CATEGORIES": "config",
    "FeatureConfig": "config",
    "DIFFICULTY_CLASSES": "difficulty",
    "DIFFICULTY_LABELS": "difficulty",
    "HORIZONS_STEPS": "difficulty",
    "difficulty_class": "difficulty",
    "kalman_difficulty": "difficulty",
    "kalman_mean": "difficulty",
    "characterize_database": "pipeline",
    "characterize_scenario": "pipeline",
    "characterize_scenarios": "pipeline",
    "select_focal_agents": "pipeline",
    "Column": "schema",
    "VectorSchema": "schema",
    "FeatureStoreError": "store",
    "read_features": "store",
    "write_features": "store",
    "FeatureTable": "table",
    "EGO_GROUPS": "vectors",
    "SOCIAL_GROUPS": "vectors",
    "ego_schema": "vectors",
    "social_schema": "vectors",
}


__all__ = [
    "AGENT_CATEGORIES",
    "AGENT_SELECTIONS",
    "DEVICE_TYPES",
    "DIFFICULTY_CLASSES",
    "DIFFICULTY_LABELS",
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


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
