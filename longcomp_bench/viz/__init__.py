"""longcomp_bench.viz: the scenario renderer, the figures of each stage (matplotlib, PNG) and the report card.

The names below are imported on first use, so that ``viz.report`` (an evaluation's HTML page) does
not load the context stage (torch) that ``viz.contexts`` draws from.
"""

from __future__ import annotations

import importlib
from typing import Any, Final

_EXPORTS: Final = {
    "ExampleGroup": "contexts",
    "plot_cluster_examples": "contexts",
    "plot_cooccurrence": "contexts",
    "plot_latent_projections": "contexts",
    "project_latents": "contexts",
    "save_figure": "contexts",
    "select_cluster_examples": "contexts",
    "write_context_figures": "contexts",
    "VizError": "scenario",
    "focal_row": "scenario",
    "plot_scenario": "scenario",
}


__all__ = [
    "ExampleGroup",
    "VizError",
    "focal_row",
    "plot_cluster_examples",
    "plot_cooccurrence",
    "plot_latent_projections",
    "plot_scenario",
    "project_latents",
    "save_figure",
    "select_cluster_examples",
    "write_context_figures",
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
