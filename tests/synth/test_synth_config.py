"""SynthConfig: frozen, validated, serialisable."""

from __future__ import annotations

import dataclasses
import json

import pytest

from longcomp_bench.errors import ConfigError
from longcomp_bench.synth import EVENT_TYPES, LAYOUTS, SynthConfig


def test_config_is_frozen_and_hashable() -> None:
    config = SynthConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.num_steps = 10  # type: ignore[misc]
    assert hash(config) == hash(SynthConfig())


def test_womd_layout_defaults() -> None:
    config = SynthConfig()
    assert (config.num_steps, config.current_index) == (91, 10)
    assert config.selection.max_tracks_to_predict == 8
    assert config.behavior.max_decel < 10.0
    assert len(config.map.layout_weights) == len(LAYOUTS)
    rates = dataclasses.asdict(config.events)
    v2_only = ("queue_braking", "launch", "fast_turn", "fast_cyclist")
    assert set(v2_only) <= set(EVENT_TYPES)
    assert all(0.0 < rates[name] <= 0.15 for name in EVENT_TYPES if name not in v2_only), (
        "long-tail events are rare by default"
    )
    assert all(rates[name] == 0.0 for name in v2_only), "the default (v1) generator plants no v2 manoeuvre"


def test_round_trip_through_json() -> None:
    config = SynthConfig().with_events(u_turn=0.5)
    back = SynthConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert back == config
    assert back.fingerprint() == config.fingerprint()
    assert SynthConfig().fingerprint() != config.fingerprint()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(current_index=95), "current_index"),
        (dict(batch_size=0), "batch_size"),
    ],
)
def test_invalid_values_are_config_errors(change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SynthConfig(**change)


def test_invalid_nested_values() -> None:
    base = SynthConfig()
    with pytest.raises(ConfigError, match="layout_weights"):
        dataclasses.replace(base, map=dataclasses.replace(base.map, layout_weights=(1.0, 0.0)))
    with pytest.raises(ConfigError, match="max_decel"):
        dataclasses.replace(base, behavior=dataclasses.replace(base.behavior, max_decel=12.0))
    with pytest.raises(ConfigError, match="events.u_turn"):
        base.with_events(u_turn=1.5)
    with pytest.raises(ConfigError, match="unknown key"):
        SynthConfig.from_dict({"nonsense": 1})
