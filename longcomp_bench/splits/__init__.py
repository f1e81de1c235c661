"""Closed-world and open-world compositional settings: construction, manifests, registry, ``load_split``.

Typical use::

    from longcomp_bench.splits import load_split

    test = load_split("closed_world", "test_unseen")
    test.manifest          # pyarrow Table: scenario_id, track_id, ..., c_e, c_s, kalman_*, ...
    for scenario in test.scenarios("path/to/scenarionet_db"):
        ...

Building a setting from a feature store and context labels: ``build_settings`` (or
``longcomp make-splits``). The rules are in ``holdout`` (greedy holdout), ``assign`` (uniform split
of the seen agents and the train repair) and ``invariants``; see also ``docs/splits.md``.

The names below are imported on first use, so that ``load_split`` needs only numpy and pyarrow
(building splits and their figures load their own dependencies when called).
"""

from __future__ import annotations

import importlib
from typing import Any, Final

_EXPORTS: Final = {
    "SplitAgents": "agents",
    "read_agents": "agents",
    "SPLITS_ENV": "api",
    "Split": "api",
    "available_splits": "api",
    "load_setting": "api",
    "load_split": "api",
    "load_splits": "api",
    "Assignment": "assign",
    "assign_splits": "assign",
    "BuiltSetting": "build",
    "build_setting": "build",
    "build_settings": "build",
    "write_settings": "build",
    "CLOSED_WORLD": "config",
    "OPEN_WORLD": "config",
    "SETTINGS": "config",
    "SPLITS": "config",
    "TEST_SEEN": "config",
    "TEST_UNSEEN": "config",
    "TRAIN": "config",
    "VAL": "config",
    "SplitConfig": "config",
    "Holdout": "holdout",
    "HoldoutStep": "holdout",
    "greedy_holdout": "holdout",
    "check_invariants": "invariants",
    "check_manifest_invariants": "invariants",
    "MANIFEST_COLUMNS": "manifest",
    "MANIFEST_SCHEMA": "manifest",
    "read_manifest": "manifest",
    "RegistryEntry": "registry",
    "read_registry": "registry",
    "compare_manifests": "report",
    "plot_composition_matrix": "report",
    "split_statistics": "report",
    "write_report": "report",
    "verify_splits": "verify",
}


__all__ = [
    "CLOSED_WORLD",
    "MANIFEST_COLUMNS",
    "MANIFEST_SCHEMA",
    "OPEN_WORLD",
    "SETTINGS",
    "SPLITS",
    "SPLITS_ENV",
    "TEST_SEEN",
    "TEST_UNSEEN",
    "TRAIN",
    "VAL",
    "Assignment",
    "BuiltSetting",
    "Holdout",
    "HoldoutStep",
    "RegistryEntry",
    "Split",
    "SplitAgents",
    "SplitConfig",
    "assign_splits",
    "available_splits",
    "build_setting",
    "build_settings",
    "check_invariants",
    "check_manifest_invariants",
    "compare_manifests",
    "greedy_holdout",
    "load_setting",
    "load_split",
    "load_splits",
    "plot_composition_matrix",
    "read_agents",
    "read_manifest",
    "read_registry",
    "split_statistics",
    "verify_splits",
    "write_report",
    "write_settings",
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
