"""ContextConfig: defaults from algorithms.md, validation, size presets, JSON round trip."""

from __future__ import annotations

import json

import pytest

from longcomp_bench.contexts.config import ContextConfig, autoencoder_parameters, widths_for_parameters
from longcomp_bench.errors import ConfigError


def test_defaults_follow_the_algorithm_sheet() -> None:
    config = ContextConfig()
    assert (config.latent_dim, config.n_clusters, config.dec_weight, config.dec_alpha) == (16, 11, 0.1, 1.0)
    assert config.kmeans_n_init >= 10
    assert config.std_floor == 1e-6
    assert config.fallback_threshold == 110


@pytest.mark.parametrize(
    "change",
    [
        {"latent_dim": 0},
        {"n_clusters": 0},
        {"kmeans_n_init": 5},
        {"val_fraction": 0.0},
        {"val_fraction": 1.0},
        {"dropout": 1.0},
        {"std_floor": 0.0},
        {"size": "huge"},
        {"ego_hidden": (64, 0)},
        {"ego_hidden": [64]},
        {"patience": 0},
        {"pretrain_epochs": -1},
    ],
)
def test_invalid_values_raise_config_error(change: dict) -> None:
    with pytest.raises(ConfigError):
        ContextConfig(**change)


def test_size_presets_pick_parameter_budgets() -> None:
    auto = ContextConfig(small_data_agents=1000)
    small = autoencoder_parameters(175, auto.hidden_for("ego", 999, 175), 16)
    full = autoencoder_parameters(175, auto.hidden_for("ego", 1000, 175), 16)
    assert abs(small - auto.small_ego_parameters) < 0.1 * auto.small_ego_parameters
    assert abs(full - auto.ego_parameters) < 0.1 * auto.ego_parameters
    social = autoencoder_parameters(719, ContextConfig(size="full").hidden_for("social", 10, 719), 16)
    assert abs(social - 800_000) < 80_000
    assert ContextConfig(size="small").hidden_for("ego", 10**9, 175) == auto.hidden_for("ego", 999, 175)
    assert ContextConfig(ego_hidden=(64, 8)).hidden_for("ego", 10, 175) == (64, 8)


@pytest.mark.parametrize(
    ("input_dim", "budget"), [(346, 500_000), (1443, 800_000), (30, 100_000), (5000, 10_000)]
)
def test_widths_for_parameters_is_the_closest_candidate(input_dim: int, budget: int) -> None:
    h, h2 = widths_for_parameters(input_dim, 16, budget)
    assert h % 16 == 0 and h >= 32 and h2 == max(16, h // 4)
    gap = abs(autoencoder_parameters(input_dim, (h, h2), 16) - budget)
    for other in range(32, 4096, 16):
        assert gap <= abs(autoencoder_parameters(input_dim, (other, max(16, other // 4)), 16) - budget)


def test_json_round_trip_restores_tuples() -> None:
    config = ContextConfig(seed=3, ego_hidden=(32, 8), size="full")
    again = ContextConfig.from_dict(json.loads(config.to_json()))
    assert again == config
    with pytest.raises(ConfigError, match="unknown"):
        ContextConfig.from_dict({"no_such_field": 1})
