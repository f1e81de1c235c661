"""ContextConfig: defaults from algorithms.md, validation, size presets, JSON round trip."""

from __future__ import annotations

import json

import pytest

from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.errors import ConfigError


def test_defaults_follow_the_algorithm_sheet() -> None:
    config = ContextConfig()
    assert (config.latent_dim, config.n_clusters, config.dec_weight, config.dec_alpha) == (16, 11, 0.1, 1.0)
    assert config.kmeans_n_init >= 10
    assert config.std_floor == 1e-6
    assert config.fallback_threshold == 110


@pytest.mark.parametrize("change", [
    {"latent_dim": 0}, {"n_clusters": 0}, {"kmeans_n_init": 5}, {"val_fraction": 0.0}, {"val_fraction": 1.0},
    {"dropout": 1.0}, {"std_floor": 0.0}, {"size": "huge"}, {"ego_hidden": (64, 0)}, {"ego_hidden": [64]},
    {"patience": 0}, {"pretrain_epochs": -1},
])
def test_invalid_values_raise_config_error(change: dict) -> None:
    with pytest.raises(ConfigError):
        ContextConfig(**change)


def test_size_presets_pick_widths() -> None:
    auto = ContextConfig(small_data_agents=1000)
    assert auto.hidden_for("ego", 999) == auto.small_ego_hidden
    assert auto.hidden_for("ego", 1000) == auto.ego_hidden
    assert auto.hidden_for("social", 10) == auto.small_social_hidden
    assert ContextConfig(size="full").hidden_for("social", 10) == ContextConfig().social_hidden
    assert ContextConfig(size="small").hidden_for("ego", 10**9) == ContextConfig().small_ego_hidden


def test_json_round_trip_restores_tuples() -> None:
    config = ContextConfig(seed=3, ego_hidden=(32, 8), size="full")
    again = ContextConfig.from_dict(json.loads(config.to_json()))
    assert again == config
    with pytest.raises(ConfigError, match="unknown"):
        ContextConfig.from_dict({"no_such_field": 1})
