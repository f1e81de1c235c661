"""Figures of the context stage: latent projections, cluster example grids, co-occurrence heatmap.

Every ``plot_*`` function writes one PNG atomically and returns its path; they draw on
``matplotlib.figure.Figure`` objects directly, so no pyplot state or GUI backend is involved.
"""

from __future__ import annotations

import inspect
import io
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure, SubFigure
from matplotlib.ticker import FuncFormatter, MaxNLocator

from longcomp_bench.contexts.pipeline import Cooccurrence, cooccurrence, label_sort_key, sort_labels
from longcomp_bench.contexts.store import ContextTable, read_contexts
from longcomp_bench.errors import MissingDependencyError
from longcomp_bench.io.atomic import atomic_write_bytes
from longcomp_bench.io.scenario import FOCAL_TYPES, Scenario
from longcomp_bench.io.source import ScenarioSource
from longcomp_bench.typing import Float64Array, FloatArray, Int64Array
from longcomp_bench.viz.scenario import VizError, focal_row, plot_scenario

if TYPE_CHECKING:
    from matplotlib.axes import Axes

ProjectionMethod = Literal["auto", "umap", "pca"]
LATENT_FIGURE: Final = "latent_projections.png"
COOCCURRENCE_FIGURE: Final = "cooccurrence.png"
EXAMPLES_FIGURE: Final = "cluster_examples.png"
DPI: Final = 120
MAX_PROJECTED_POINTS: Final = 5000  # agents per panel in latent projections (random subsample)
# 11+ distinguishable cluster colours: tab20's strong shades first, then its light shades.
_TAB20: Final = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
    "#aec7e8",
    "#ffbb78",
    "#98df8a",
    "#ff9896",
    "#c5b0d5",
    "#c49c94",
    "#f7b6d2",
    "#c7c7c7",
    "#dbdb8d",
    "#9edae5",
)


# What the figures read scenarios from: a source (``ScenarioDatabase``) or a dict of loaded ones.
ScenarioLookup = ScenarioSource | Mapping[str, Scenario]


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = DPI) -> Path:
    """Render ``fig`` as PNG and write it atomically to ``path``."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)


def _cluster_ids(labels: np.ndarray) -> Int64Array:
    return np.array([int(str(label).rpartition("/")[2]) for label in labels], dtype=np.int64)


def _types_of(contexts: ContextTable) -> list[str]:
    present = set(contexts.object_type.tolist())
    return [t for t in FOCAL_TYPES if t in present] + sorted(present - set(FOCAL_TYPES))


def _umap_available() -> bool:
    try:
        import umap  # noqa: F401
    except ImportError:
        return False
    return True


def project_latents(
    z: FloatArray, method: ProjectionMethod = "auto", seed: int = 0
) -> tuple[Float64Array, str]:
    """2-D projection of latents for plotting.

    Args:
        z: (N, L) latents.
        method: ``umap`` (needs umap-learn), ``pca``, or ``auto`` (UMAP when installed, else PCA).
        seed: UMAP random state.

    Returns:
        (N, 2) coordinates and the method used (``"umap"`` or ``"pca"``).

    Raises:
        MissingDependencyError: ``method="umap"`` and umap-learn is not installed.
    """
    z64 = np.asarray(z, dtype=np.float64)
    use_umap = method == "umap" or (method == "auto" and _umap_available())
    if use_umap and z64.shape[0] > 3:
        try:
            import umap
        except ImportError:
            raise MissingDependencyError(
                "umap-learn", "umap", "UMAP projections of context latents"
            ) from None
        options: dict[str, Any] = {
            "n_components": 2,
            "n_neighbors": min(15, z64.shape[0] - 1),
            "min_dist": 0.1,
            "random_state": seed,
            "n_jobs": 1,
        }
        if "compatibility_layout" in inspect.signature(umap.UMAP).parameters:
            # umap-learn >= 0.6 warns unless the layout pipeline is chosen; keep the seeded 0.5.x one.
            options["compatibility_layout"] = True
        reducer = umap.UMAP(**options)
        return np.asarray(reducer.fit_transform(z64), dtype=np.float64), "umap"
    if method == "umap" and not _umap_available():
        raise MissingDependencyError("umap-learn", "umap", "UMAP projections of context latents")
    centred = z64 - z64.mean(axis=0)
    if centred.shape[0] < 2:
        return np.zeros((centred.shape[0], 2)), "pca"
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = np.zeros((centred.shape[0], 2))
    proj[:, : min(2, vt.shape[0])] = centred @ vt[:2].T
    return proj, "pca"


def plot_latent_projections(
    contexts: ContextTable,
    path: str | os.PathLike[str],
    method: ProjectionMethod = "auto",
    *,
    seed: int = 0,
    max_points: int = MAX_PROJECTED_POINTS,
) -> Path:
    """Latents projected to 2-D and coloured by cluster: one panel per (axis, object type).

    Rows are the ego and social axes, columns the object types. Each panel is projected on its
    own, as in the paper's UMAP figure. Without umap-learn (``method="auto"``) the projection is
    PCA and the figure says so.
    """
    types = _types_of(contexts)
    fig = Figure(figsize=(3.4 * max(1, len(types)), 6.8), layout="constrained")
    axes = np.atleast_2d(fig.subplots(2, max(1, len(types)), squeeze=False))
    rng = np.random.default_rng(seed)
    used: set[str] = set()
    for col, object_type in enumerate(types):
        rows = np.flatnonzero(contexts.object_type == object_type)
        if rows.size > max_points:
            rows = np.sort(rng.choice(rows, size=max_points, replace=False))
        for row, (axis_name, z, labels) in enumerate(
            (("ego", contexts.z_e, contexts.c_e), ("social", contexts.z_s, contexts.c_s))
        ):
            ax = axes[row, col]
            proj, used_method = project_latents(z[rows], method, seed)
            used.add(used_method)
            clusters = _cluster_ids(labels[rows])
            colours = np.array(_TAB20)[clusters % len(_TAB20)]
            ax.scatter(proj[:, 0], proj[:, 1], c=colours, s=4, linewidths=0, alpha=0.8, rasterized=True)
            for cluster in np.unique(clusters):
                centre = np.median(proj[clusters == cluster], axis=0)
                ax.text(
                    centre[0],
                    centre[1],
                    str(cluster),
                    fontsize=7,
                    fontweight="bold",
                    ha="center",
                    va="center",
                    bbox={
                        "boxstyle": "round,pad=0.15",
                        "facecolor": "white",
                        "alpha": 0.7,
                        "edgecolor": "none",
                    },
                )
            ax.set_title(
                f"{axis_name} / {object_type} (n={rows.size}, k={np.unique(clusters).size})", fontsize=9
            )
            ax.set_xticks([])
            ax.set_yticks([])
    name = "UMAP" if used == {"umap"} else "PCA" if used == {"pca"} else "UMAP / PCA"
    note = (
        " (umap-learn not installed; PCA instead)"
        if method == "auto" and "pca" in used and not _umap_available()
        else ""
    )
    fig.suptitle(f"Context latents, {name} projection, coloured and numbered by cluster{note}", fontsize=10)
    return save_figure(fig, path)


def plot_cooccurrence(contexts: ContextTable | Cooccurrence, path: str | os.PathLike[str]) -> Path:
    """The c_e x c_s co-occurrence heatmap, one panel per object type.

    Cells hold agent counts (log colour scale once the largest count exceeds 100); blank
    cells are combinations never seen.
    """
    matrix = contexts if isinstance(contexts, Cooccurrence) else cooccurrence(contexts.c_e, contexts.c_s)
    types = list(dict.fromkeys(label.rpartition("/")[0] for label in matrix.rows))
    fig = Figure(figsize=(4.8 * max(1, len(types)), 4.3), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(1, len(types)), squeeze=False)[0])
    for ax, object_type in zip(axes, types):
        block = matrix.for_type(object_type)
        counts = block.counts
        top = max(1, int(counts.max()))
        norm = LogNorm(vmin=1, vmax=top) if top > 100 else Normalize(vmin=0, vmax=top)
        image = ax.imshow(np.where(counts > 0, counts, np.nan), cmap="viridis", norm=norm, aspect="auto")
        ax.set_facecolor("#f2f2f2")
        ax.set_xticks(range(len(block.cols)), [c.rpartition("/")[2] for c in block.cols], fontsize=7)
        ax.set_yticks(range(len(block.rows)), [r.rpartition("/")[2] for r in block.rows], fontsize=7)
        ax.set_xlabel("social context c_s", fontsize=8)
        ax.set_ylabel("ego context c_e", fontsize=8)
        seen = int((counts > 0).sum())
        ax.set_title(
            f"{object_type}: {int(counts.sum())} agents, {seen}/{counts.size} pairs seen", fontsize=9
        )
        if counts.size <= 16 * 16:
            for (i, j), count in np.ndenumerate(counts):
                if count:
                    bright = norm(count) > 0.6
                    ax.text(
                        j,
                        i,
                        str(count),
                        ha="center",
                        va="center",
                        fontsize=5.5,
                        color="black" if bright else "white",
                    )
        bar = fig.colorbar(image, ax=ax, shrink=0.85, pad=0.02)
        if isinstance(norm, LogNorm):
            bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        else:
            bar.ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        bar.ax.yaxis.set_minor_formatter(FuncFormatter(lambda value, _: ""))
        bar.ax.tick_params(labelsize=7)
        bar.set_label("agents", fontsize=8)
    fig.suptitle("Co-occurrence of ego and social contexts (blank = combination never seen)", fontsize=10)
    return save_figure(fig, path)


@dataclass(frozen=True)
class ExampleGroup:
    """Examples sharing one context, whose paired contexts differ.

    Attributes:
        fixed_axis: ``ego`` (c_e fixed, c_s varies) or ``social``.
        fixed_label: the shared context label.
        rows: rows of the contexts table, one per example.
    """

    fixed_axis: str
    fixed_label: str
    rows: tuple[int, ...]


def select_cluster_examples(
    contexts: ContextTable, fixed_axis: str = "ego", n_contexts: int = 3, n_examples: int = 4, seed: int = 0
) -> list[ExampleGroup]:
    """Pick contexts and examples for a Fig. 3-style grid.

    Contexts with at least ``n_examples`` distinct paired contexts come first, interleaved over
    object types so that each type is shown; within a type, more partners and more agents rank higher. Within a context, each example has a different paired
    context (most frequent pairs first); a context with fewer partners than ``n_examples``
    repeats partners with other agents. Selection is deterministic given ``seed``.
    """
    fixed, paired = (contexts.c_e, contexts.c_s) if fixed_axis == "ego" else (contexts.c_s, contexts.c_e)
    rng = np.random.default_rng(seed)
    by_type: dict[str, list[tuple[int, int, str]]] = {}
    for label in sort_labels(fixed):
        members = fixed == label
        by_type.setdefault(label.rpartition("/")[0], []).append(
            (-np.unique(paired[members]).size, -int(members.sum()), label)
        )
    ranked = []
    for type_rank, candidates in enumerate(by_type.values()):
        candidates.sort(key=lambda c: (c[0], c[1], label_sort_key(c[2])))
        for rank, (neg_partners, _, label) in enumerate(candidates):
            # Contexts that fill a whole row come first, interleaved over types by their rank within the type.
            ranked.append((max(neg_partners, -n_examples), rank, type_rank, label))
    chosen = [label for *_, label in sorted(ranked)[:n_contexts]]
    groups = []
    for label in chosen:
        members = np.flatnonzero(fixed == label)
        partner_labels, counts = np.unique(paired[members], return_counts=True)
        order = sorted(
            range(partner_labels.size), key=lambda i: (-counts[i], label_sort_key(str(partner_labels[i])))
        )
        pools = [list(rng.permutation(members[paired[members] == partner_labels[i]])) for i in order]
        picked: list[int] = []
        while len(picked) < n_examples and any(pools):
            for pool in pools:
                if pool and len(picked) < n_examples:
                    picked.append(int(pool.pop(0)))
        groups.append(ExampleGroup(fixed_axis, label, tuple(picked)))
    return groups


def _short(name: str, width: int = 14) -> str:
    """``name`` cut to ``width`` characters (long ids such as nuScenes tokens), marked with an ellipsis."""
    return name if len(name) <= width else name[: width - 1] + "\u2026"


def _scenario(source: ScenarioLookup, scenario_id: str) -> Scenario:
    try:
        scenario = source.get(scenario_id)
    except KeyError:
        scenario = None
    if scenario is None:
        raise VizError(f"scenario {scenario_id} is not in the scenario database given for the figures")
    return scenario


def plot_cluster_examples(
    contexts: ContextTable,
    scenarios: ScenarioLookup,
    path: str | os.PathLike[str],
    *,
    n_contexts: int = 3,
    n_examples: int = 4,
    seed: int = 0,
    view_radius: float = 40.0,
) -> Path:
    """Cluster example grids like the paper's Fig. 3.

    The first ``n_contexts`` rows fix an ego context and vary the social one; the next rows fix
    a social context and vary the ego one. Each panel shows the scenario at the current step,
    the focal agent as a large open circle.

    Args:
        contexts: labels of the agents.
        scenarios: scenario lookup by id (``read_database(db)`` or a ``dict``).
        path: PNG to write.
        n_contexts: fixed contexts per axis.
        n_examples: panels per fixed context.
        seed: example selection seed.
        view_radius: half-width of each panel's view in metres.
    """
    groups = select_cluster_examples(contexts, "ego", n_contexts, n_examples, seed) + select_cluster_examples(
        contexts, "social", n_contexts, n_examples, seed
    )
    if not groups:
        raise VizError("no contexts to show: the contexts table is empty")
    fig = Figure(figsize=(2.6 * n_examples, 2.95 * len(groups)))
    made = fig.subfigures(len(groups), 1, hspace=0.02)  # one SubFigure when there is one group
    subfigs = [made] if isinstance(made, SubFigure) else list(made.ravel())
    cache: dict[str, Scenario] = {}
    for subfig, group in zip(subfigs, groups):
        varying = "c_s" if group.fixed_axis == "ego" else "c_e"
        fixed_name = "c_e" if group.fixed_axis == "ego" else "c_s"
        subfig.suptitle(
            f"fixed {fixed_name} = {group.fixed_label}  ({varying} varies)", fontsize=9, fontweight="bold"
        )
        axes: list[Axes] = list(np.atleast_1d(subfig.subplots(1, n_examples)))
        for ax, row in zip(axes, group.rows):
            scenario_id = str(contexts.scenario_id[row])
            if scenario_id not in cache:
                cache[scenario_id] = _scenario(scenarios, scenario_id)
            scenario = cache[scenario_id]
            track = str(scenario.tracks.ids[focal_row(scenario, int(contexts.track_id[row]))])
            other = contexts.c_s[row] if group.fixed_axis == "ego" else contexts.c_e[row]
            plot_scenario(
                scenario,
                focal=int(contexts.track_id[row]),
                ax=ax,
                view_radius=view_radius,
                title=f"{varying} = {other}\n{_short(scenario_id)} / {_short(track)}",
            )
        for ax in axes[len(group.rows) :]:
            ax.set_axis_off()
    return save_figure(fig, path, dpi=100)


def write_context_figures(
    contexts: ContextTable | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    scenarios: ScenarioLookup | str | os.PathLike[str] | None = None,
    *,
    method: ProjectionMethod = "auto",
    seed: int = 0,
) -> list[Path]:
    """Write every context figure into ``out_dir``.

    Args:
        contexts: a contexts table, or the path of a contexts parquet (or its folder).
        out_dir: folder for the PNGs.
        scenarios: scenario lookup or a scenario database path, for the example grid; None skips it.
        method: latent projection method.
        seed: projection and example selection seed.

    Returns:
        Paths written: latent projections, co-occurrence heatmap, and the example grid if
        ``scenarios`` was given.
    """
    table = contexts if isinstance(contexts, ContextTable) else read_contexts(contexts)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        plot_latent_projections(table, out / LATENT_FIGURE, method, seed=seed),
        plot_cooccurrence(table, out / COOCCURRENCE_FIGURE),
    ]
    if scenarios is not None:
        source: Any = scenarios
        if isinstance(scenarios, str | os.PathLike):
            from longcomp_bench.io.database import read_database

            source = read_database(scenarios)
        written.append(plot_cluster_examples(table, source, out / EXAMPLES_FIGURE, seed=seed))
    return written
