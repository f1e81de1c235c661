"""longcomp_bench.synth: the built-in generator of WOMD-like scenarios (dataset ``longcomp-synth``).

``generate(n, seed, config)`` yields ``longcomp_bench.io.scenario.Scenario`` objects; scenario
``i`` is a pure function of ``(seed, i)`` and the config. ``SynthConfig.preset("v2")`` selects
generator v2 (a real difficulty tail); the default is v1, frozen with longcomp-synth v1. ``write_synthetic_database`` writes
them as a sharded ScenarioNet database (``longcomp synth`` on the command line). See
``docs/synthetic_data.md`` for the model, the defaults and a comparison with real WOMD data.
"""

from longcomp_bench.synth.config import (
    EVENT_TYPES,
    GENERATOR_VERSIONS,
    LAYOUTS,
    SYNTH_DATASET,
    SYNTH_VERSION,
    BehaviorConfig,
    EventConfig,
    MapConfig,
    SelectionConfig,
    SensorConfig,
    SynthConfig,
    TrafficConfig,
)
from longcomp_bench.synth.database import write_synthetic_database
from longcomp_bench.synth.generator import generate, generate_block, scenario_rng
from longcomp_bench.synth.observe import scenario_id_for

__all__ = [
    "EVENT_TYPES",
    "GENERATOR_VERSIONS",
    "LAYOUTS",
    "SYNTH_DATASET",
    "SYNTH_VERSION",
    "BehaviorConfig",
    "EventConfig",
    "MapConfig",
    "SelectionConfig",
    "SensorConfig",
    "SynthConfig",
    "TrafficConfig",
    "generate",
    "generate_block",
    "scenario_id_for",
    "scenario_rng",
    "write_synthetic_database",
]
