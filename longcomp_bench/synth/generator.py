"""``generate``: WOMD-like scenarios, a pure function of ``(seed, index)``.

Scenario ``i`` draws all of its randomness from ``np.random.default_rng([seed, i])`` (and, for the
manoeuvres of generator v2, from ``np.random.default_rng([seed, i, 2])``). Scenarios
are simulated in blocks (of ``config.batch_size`` by default); no computation mixes the
scenarios of a block, so a scenario comes out bit-identical however a job is split or blocked.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Final

import numpy as np

from longcomp_bench.errors import ConfigError
from longcomp_bench.io.scenario import Scenario
from longcomp_bench.synth.agents import Population, populate
from longcomp_bench.synth.config import SynthConfig
from longcomp_bench.synth.maps import SynthMap, build_map
from longcomp_bench.synth.observe import observe
from longcomp_bench.synth.simulate import simulate_block

_MANOEUVRE_STREAM: Final = 2  # third entropy word of the manoeuvre stream


def scenario_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of scenario ``index`` under ``seed``."""
    return np.random.default_rng([int(seed), int(index)])


def manoeuvre_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of the v2 manoeuvres of scenario ``index`` under ``seed``.

    A stream of its own, so that the draws of ``scenario_rng`` (map, traffic, noise) stay those of v1.
    """
    return np.random.default_rng([int(seed), int(index), _MANOEUVRE_STREAM])


def _prepare(seed: int, index: int, config: SynthConfig) -> tuple[SynthMap, Population, np.random.Generator]:
    rng = scenario_rng(seed, index)
    steps = config.behavior.warmup_steps + config.num_steps
    smap = build_map(rng, config.map, steps)
    extra = manoeuvre_rng(seed, index) if config.events.plants_manoeuvres else None
    pop = populate(smap, rng, config, extra)
    return smap, pop, rng


def generate_block(seed: int, indices: range, config: SynthConfig) -> list[Scenario]:
    """Generate the scenarios ``indices`` (consecutive) as one simulated block."""
    prepared = [_prepare(seed, i, config) for i in indices]
    sims = simulate_block([p for _, p, _ in prepared], config)
    return [
        observe(smap, pop, sim, rng, config, seed, i)
        for i, (smap, pop, rng), sim in zip(indices, prepared, sims)
    ]


def generate(
    n_scenarios: int,
    seed: int = 0,
    config: SynthConfig = SynthConfig(),
    *,
    start: int = 0,
    block_size: int | None = None,
) -> Iterator[Scenario]:
    """Yield scenarios ``start .. start + n_scenarios - 1`` of the synthetic dataset ``seed``.

    Args:
        n_scenarios: how many scenarios.
        seed: dataset seed.
        config: generator configuration.
        start: absolute index of the first scenario (for sharded jobs).
        block_size: simulate this many consecutive scenarios together, from ``start`` on;
            None: blocks of ``config.batch_size`` aligned to multiples of it. Every choice gives
            the same scenarios (no computation mixes the scenarios of a block); larger blocks
            are faster and use more memory.

    Yields:
        ``Scenario`` objects with ``dataset == "longcomp-synth"``, in index order.
    """
    if n_scenarios < 0 or start < 0:
        raise ConfigError(f"generate: need n_scenarios >= 0 and start >= 0, got {n_scenarios}, {start}")
    if block_size is not None and block_size < 1:
        raise ConfigError(f"generate: block_size must be positive, got {block_size}")
    stop = start + n_scenarios
    size = config.batch_size if block_size is None else block_size
    block = (start // size) * size if block_size is None else start
    while block < stop:
        indices = range(block, min(block + size, stop))
        for index, scenario in zip(indices, generate_block(seed, indices, config)):
            if index >= start:
                yield scenario
        block += size
