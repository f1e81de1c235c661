"""longcomp_bench.io: the Scenario model and ScenarioNet databases (read, write, window, validate).

The names below are imported on first use, so that importing one module of this package (for
example ``longcomp_bench.io.atomic``) loads only what that module needs.
"""

from __future__ import annotations

import importlib
from typing import Any, Final

_EXPORTS: Final = {
    "MAPPING_FILE": "database",
    "SUMMARY_FILE": "database",
    "ScenarioDatabase": "database",
    "database_fingerprint": "database",
    "is_scenario_file": "database",
    "load_sd": "database",
    "merge_databases": "database",
    "read_database": "database",
    "require_scenarios": "database",
    "write_database": "database",
    "FOCAL_TYPES": "scenario",
    "LANE_TYPES": "scenario",
    "OBJECT_TYPES": "scenario",
    "ROAD_EDGE_TYPES": "scenario",
    "ROAD_LINE_TYPES": "scenario",
    "SIGNAL_STATES": "scenario",
    "SIMPLE_LIGHT_STATES": "scenario",
    "STEP_SECONDS": "scenario",
    "WOMD_CURRENT_INDEX": "scenario",
    "WOMD_FUTURE_STEPS": "scenario",
    "WOMD_HISTORY_STEPS": "scenario",
    "WOMD_NUM_STEPS": "scenario",
    "BoundarySegment": "scenario",
    "Lane": "scenario",
    "LaneNeighbor": "scenario",
    "MapFeatures": "scenario",
    "Polygon": "scenario",
    "Polyline": "scenario",
    "Scenario": "scenario",
    "StopSign": "scenario",
    "Tracks": "scenario",
    "TrafficLight": "scenario",
    "simplify_light_state": "scenario",
    "track_id_to_int": "scenario",
    "check_sd": "scenarionet",
    "scenario_to_sd": "scenarionet",
    "sd_filename": "scenarionet",
    "sd_to_scenario": "scenarionet",
    "assert_scenarios_equal": "validate",
    "scenario_differences": "validate",
    "validate_scenario": "validate",
    "derive_tracks_to_predict": "windowing",
    "window_scenario": "windowing",
    "window_starts": "windowing",
}


__all__ = [
    "FOCAL_TYPES",
    "LANE_TYPES",
    "MAPPING_FILE",
    "OBJECT_TYPES",
    "ROAD_EDGE_TYPES",
    "ROAD_LINE_TYPES",
    "SIGNAL_STATES",
    "SIMPLE_LIGHT_STATES",
    "STEP_SECONDS",
    "SUMMARY_FILE",
    "WOMD_CURRENT_INDEX",
    "WOMD_FUTURE_STEPS",
    "WOMD_HISTORY_STEPS",
    "WOMD_NUM_STEPS",
    "BoundarySegment",
    "Lane",
    "LaneNeighbor",
    "MapFeatures",
    "Polygon",
    "Polyline",
    "Scenario",
    "ScenarioDatabase",
    "StopSign",
    "Tracks",
    "TrafficLight",
    "assert_scenarios_equal",
    "check_sd",
    "database_fingerprint",
    "derive_tracks_to_predict",
    "is_scenario_file",
    "load_sd",
    "merge_databases",
    "read_database",
    "require_scenarios",
    "scenario_differences",
    "scenario_to_sd",
    "sd_filename",
    "sd_to_scenario",
    "simplify_light_state",
    "track_id_to_int",
    "validate_scenario",
    "window_scenario",
    "window_starts",
    "write_database",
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
