"""Shared, cached synthetic scenarios for the synth tests (generated once per test session)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from longcomp_bench.io.scenario import Scenario
from longcomp_bench.synth import SynthConfig, generate

SEED = 11
SMALL = SynthConfig(batch_size=8)
SMALL_V2 = dataclasses.replace(SynthConfig.preset("v2"), batch_size=8)


@functools.cache
def scenarios(
    n: int = 24,
    seed: int = SEED,
    noise: bool = True,
    events: tuple[tuple[str, float], ...] = (),
    layouts: tuple[float, ...] | None = None,
    generator: str = "v1",
) -> tuple[Scenario, ...]:
    """``n`` scenarios of ``seed`` under the small-batch config of a generator version, optionally
    noise-free, with some event rates overridden and/or other layout weights."""
    base = SMALL if generator == "v1" else SMALL_V2
    config = base if noise else base.without_noise()
    if events:
        config = config.with_events(**dict(events))
    if layouts is not None:
        config = dataclasses.replace(config, map=dataclasses.replace(config.map, layout_weights=layouts))
    return tuple(generate(n, seed=seed, config=config))


def event_rows(scenario: Scenario, kinds: tuple[str, ...] | None = None) -> set[int]:
    """Rows of the tracks named by planted events (of the given kinds)."""
    rows = set()
    for ev in scenario.extra_metadata["synth_events"]:
        if kinds is None or ev["type"] in kinds:
            rows.update(scenario.tracks.index_of(t) for t in ev["track_ids"])
    return rows


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi
