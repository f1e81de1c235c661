"""longcomp_bench.viz: the scenario renderer and the figures of each stage (matplotlib, PNG)."""

from __future__ import annotations

from longcomp_bench.viz.contexts import (
    ExampleGroup,
    plot_cluster_examples,
    plot_cooccurrence,
    plot_latent_projections,
    project_latents,
    save_figure,
    select_cluster_examples,
    write_context_figures,
)
from longcomp_bench.viz.scenario import VizError, focal_row, plot_scenario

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
