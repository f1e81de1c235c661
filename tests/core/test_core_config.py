"""The config base: JSON round trip of every stage's config, strict keys, legacy cards, fingerprints."""

from __future__ import annotations

import dataclasses
import json

import pytest

from longcomp_bench.baselines.kalman import KalmanConfig
from longcomp_bench.baselines.mtr.data import AgentCentricConfig
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.baselines.mtr.train import TrainConfig
from longcomp_bench.baselines.runner import RunConfig, preset
from longcomp_bench.contexts.config import ContextConfig
from longcomp_bench.core.config import ConfigBase, build_config
from longcomp_bench.errors import ConfigError
from longcomp_bench.features.config import FeatureConfig
from longcomp_bench.splits.config import ALTERNATE, CLOSEST, FIRST_REACHING, HARDER_HALF, SplitConfig
from longcomp_bench.synth.config import SynthConfig

CONFIGS = [
    FeatureConfig(),
    ContextConfig(ego_hidden=(64, 16), n_fits=2),
    SplitConfig(),
    SynthConfig.preset("v2"),
    MTRConfig.tiny("mtr_both"),
    TrainConfig(epochs=3),
    AgentCentricConfig(max_polylines=16),
    KalmanConfig(),
    preset("cpu", "mtr_tmn", "open_world"),
    RunConfig.create("kalman", "closed_world"),
]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: type(c).__name__)
def test_every_config_survives_a_json_round_trip(config):
    assert isinstance(config, ConfigBase)
    back = type(config).from_dict(json.loads(json.dumps(config.to_dict())))
    assert back == config
    assert back.fingerprint() == config.fingerprint()


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: type(c).__name__)
def test_an_unknown_key_is_a_config_error_naming_key_and_class(config):
    with pytest.raises(ConfigError, match=rf"^{type(config).__name__}: unknown key 'no_such_field'"):
        type(config).from_dict({**config.to_dict(), "no_such_field": 1})


def test_a_nested_unknown_key_names_the_path():
    stored = MTRConfig().to_dict()
    stored["tmn"]["gate_hiden"] = 3
    with pytest.raises(ConfigError, match=r"^MTRConfig\.tmn: unknown key 'gate_hiden'"):
        MTRConfig.from_dict(stored)
    with pytest.raises(ConfigError, match=r"^SynthConfig\.map: unknown key 'nonsense'"):
        SynthConfig.from_dict({"map": {"nonsense": 1}})


def test_feature_config_no_longer_drops_unknown_keys():
    with pytest.raises(ConfigError, match="FeatureConfig: unknown key 'radius'"):
        FeatureConfig.from_dict({"radius": 3.0})


def test_missing_keys_take_the_defaults_and_lists_become_tuples_at_any_depth():
    assert MTRConfig.from_dict({"d_model": 64}) == MTRConfig(d_model=64)
    modes = [[0.0, 0.0], [1.0, 0.1]] + [[0.0, 0.0]] * 4
    assert KalmanConfig.from_dict({"modes": modes}).modes == tuple(tuple(m) for m in modes)


def test_split_config_reads_a_legacy_card_as_the_legacy_rules():
    legacy = {
        k: v for k, v in SplitConfig().to_dict().items() if k not in ("closed_world_rule", "final_step")
    }
    old = SplitConfig.from_dict(legacy)
    assert (old.closed_world_rule, old.final_step) == (ALTERNATE, FIRST_REACHING)
    assert (SplitConfig().closed_world_rule, SplitConfig().final_step) == (HARDER_HALF, CLOSEST)
    nested = build_config(SplitConfig, legacy, "card.config")  # nested use honours the legacy rule too
    assert nested == old


def test_fingerprint_is_the_sha256_of_the_canonical_dict():
    import hashlib

    config = ContextConfig()
    text = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    assert config.fingerprint() == hashlib.sha256(text.encode("ascii")).hexdigest()
    assert dataclasses.replace(config, seed=1).fingerprint() != config.fingerprint()


def test_run_config_is_built_by_its_factory_never_mutated():
    run = RunConfig.create("mtr_tmn", "closed_world", model=MTRConfig(d_model=64))
    assert run.model.variant == "mtr_tmn" and run.model.d_model == 64
    # A learned method with another variant is refused rather than silently rewritten.
    with pytest.raises(ConfigError, match="method 'mtr_aux' trains model.variant 'mtr_aux', got 'mtr'"):
        RunConfig(method="mtr_aux", setting="closed_world", model=MTRConfig())
    changed = run.replace(model=MTRConfig.tiny("mtr"))
    assert changed.model.variant == "mtr_tmn" and changed.model == MTRConfig.tiny("mtr_tmn")
    assert RunConfig.create("kalman", "open_world").model == MTRConfig()  # simple methods keep it as given
    with pytest.raises(ConfigError, match="unknown method"):
        RunConfig.create("nope", "closed_world")
