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
"""

from __future__ import annotations

from longcomp_bench.splits.agents import SplitAgents, read_agents
from longcomp_bench.splits.api import (
    SPLITS_ENV,
    Split,
    available_splits,
    load_setting,
    load_split,
    load_splits,
)
from longcomp_bench.splits.assign import Assignment, assign_splits
from longcomp_bench.splits.build import BuiltSetting, build_setting, build_settings, write_settings
from longcomp_bench.splits.config import (
    CLOSED_WORLD,
    OPEN_WORLD,
    SETTINGS,
    SPLITS,
    TEST_SEEN,
    TEST_UNSEEN,
    TRAIN,
    VAL,
    SplitConfig,
)
from longcomp_bench.splits.holdout import Holdout, HoldoutStep, greedy_holdout
from longcomp_bench.splits.invariants import check_invariants, check_manifest_invariants
from longcomp_bench.splits.manifest import MANIFEST_COLUMNS, MANIFEST_SCHEMA, read_manifest
from longcomp_bench.splits.registry import RegistryEntry, read_registry
from longcomp_bench.splits.report import (
    compare_manifests,
    plot_composition_matrix,
    split_statistics,
    write_report,
)
from longcomp_bench.splits.verify import verify_splits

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
