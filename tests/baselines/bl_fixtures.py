"""Small agent-centric caches shared by the model and training tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from bl_scenes import focal_keys, make_scenario

from longcomp_bench.baselines.mtr.data import AgentCentricConfig, build_cache
from longcomp_bench.baselines.mtr.model import MTRConfig
from longcomp_bench.parallel import SequentialExecutor

MICRO_DATA = AgentCentricConfig(max_neighbors=8, max_polylines=16, scenarios_per_shard=4)


def micro_model(variant: str = "mtr", **overrides) -> MTRConfig:
    """A very small MTR (about 27k parameters) that trains in a fraction of a second per step."""
    base = dict(
        d_model=16,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        agent_hidden=16,
        map_hidden=16,
        head_hidden=16,
        num_decoder_layers=1,
        num_intention_points=8,
    )
    base.update(overrides)
    return MTRConfig.tiny(variant, **base)


def micro_cache(root: Path, n_scenarios: int = 8, seed: int = 0, latent: bool = True) -> Path:
    """A cache of ``4 * n_scenarios`` focal agents with random Kalman values and latents."""
    scenarios = [make_scenario(seed * 1000 + i) for i in range(n_scenarios)]
    sid, tid = focal_keys(scenarios)
    rng = np.random.default_rng(seed)
    kalman = rng.uniform(0, 20, (len(tid), 3))
    kalman[::5, 2] = -1.0
    z = rng.normal(size=(len(tid), 32)).astype(np.float32) if latent else None
    return build_cache(
        scenarios,
        sid,
        tid,
        root,
        config=MICRO_DATA,
        kalman=kalman,
        latent=z,
        executor=SequentialExecutor(progress=False),
    )
