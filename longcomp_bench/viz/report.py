"""A report card for one evaluated submission: one self-contained HTML page (``report.html``).

What it shows, from an ``EvalResult`` (and, for the last part, the submission and the database):

1. **Seen vs Unseen**: the difficulty-balanced minADE6, minFDE6, Brier-minFDE6 and miss rate of
   every scored split with their bootstrap intervals, the relative change of Unseen over the
   reference's Seen values and the generalization gap with its interval;
2. **by difficulty class and object type**: grouped bars (Seen and Unseen side by side) of
   ``REPORT_METRIC`` with the agents behind each bar, and a table of every metric;
3. **per composition**: the error of every ``(c_e, c_s)`` composition as a heatmap (one panel per
   object type, Unseen compositions outlined, the number of agents written in each cell; the
   leaderboard's figure), and the worst compositions as a table;
4. **where it fails** (with ``predictions`` and ``db``): for the ``WORST_GROUPS`` worst
   compositions of each test split (at least ``min_group_size`` agents, as ``EvalResult`` picks
   its worst group), the ``AGENTS_PER_GROUP`` agents of largest error, drawn on their scenario
   with the six predicted modes (line width by probability) against the ground-truth future.

Everything is inline: CSS, SVG, and PNG drawings as base64 data URIs; the page loads nothing and
runs no script.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from longcomp_bench.demo_report import ReportSection, html_table, write_report_html
from longcomp_bench.evaluation.constants import (
    COMPOSITION_SEPARATOR,
    GAP_METRICS,
    METRIC_LABELS,
    METRIC_NAMES,
    SEEN_SPLIT,
    UNSEEN_SPLIT,
)
from longcomp_bench.evaluation.result import EvalResult, SplitResult
from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES, MIN_GROUP_SIZE
from longcomp_bench.leaderboard.plots import (
    FONT,
    TYPE_ORDER,
    Cell,
    _f,
    composition_heatmap_svg,
    heatmap_panels,
    nice_ticks,
    split_composition,
)

if TYPE_CHECKING:
    import pyarrow as pa

REPORT_FILE: Final = "report.html"
REPORT_METRIC: Final = "brier_min_fde"  # the metric of the bars, the heatmap and the drawings' ranking
WORST_GROUPS: Final = 3  # worst compositions drawn per test split
AGENTS_PER_GROUP: Final = 2  # agents of largest error drawn per composition
MAX_CANDIDATES: Final = 400  # agents of a composition whose error is computed (a seeded sample beyond)
WORST_TABLE_ROWS: Final = 12
SPLIT_TITLES: Final = {SEEN_SPLIT: "Seen", UNSEEN_SPLIT: "Unseen"}
SPLIT_COLOURS: Final = {SEEN_SPLIT: "#4c72b0", UNSEEN_SPLIT: "#dd8452"}
_OTHER_COLOUR: Final = "#55a868"
MODE_COLOURS: Final = ("#1f77b4", "#9467bd", "#17becf", "#bcbd22", "#8c564b", "#e377c2")
_EXTRA_CSS: Final = """
.bars{margin:8px 16px 8px 0;vertical-align:top}.fig-row{display:flex;flex-wrap:wrap;gap:8px}
td.num{text-align:right;font-variant-numeric:tabular-nums}.note{color:#666}
.drawings{display:flex;flex-wrap:wrap;gap:12px}.drawings figure{width:420px;margin:0}
"""


def _fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{100.0 * value:+.1f}%"


def _split_title(split: str) -> str:
    return SPLIT_TITLES.get(split, split)


# ------------------------------------------------------------------------------------------------
# 1. Seen vs Unseen
# ------------------------------------------------------------------------------------------------


def headline_section(result: EvalResult) -> ReportSection:
    """The headline table: per split, every balanced metric with its interval; relative changes; the gap."""
    splits = list(result.splits.values())
    comp = result.comparison
    header = ["Metric", *(f"{_split_title(s.split)} (n = {s.n_scored})" for s in splits)]
    unseen = result.splits.get(UNSEEN_SPLIT)
    show_rel = comp is not None and comp.relative_unseen is not None and unseen is not None
    if show_rel:
        header.append(f"Unseen vs {comp.reference}'s Seen")  # type: ignore[union-attr]
    rows = []
    for m in METRIC_NAMES:
        row = [METRIC_LABELS[m]]
        for s in splits:
            ci = "" if s.ci is None else f" [{_fmt(s.ci[m][0])}, {_fmt(s.ci[m][1])}]"
            row.append(f"{_fmt(s.headline[m])}{ci}")
        if show_rel:
            row.append(_pct(comp.relative_unseen[m]))  # type: ignore[union-attr,index]
        rows.append(row)
    body = html_table(header, rows)
    confidence = 100 * float(result.config.get("confidence", 0.95))
    notes = [
        f"Difficulty-balanced means in metres (miss rate: a fraction); in brackets the {confidence:.0f}% "
        f"bootstrap interval over agents."
    ]
    if comp is not None and comp.gap is not None:
        ci = "" if comp.gap_ci is None else f" [{_pct(comp.gap_ci[0])}, {_pct(comp.gap_ci[1])}]"
        notes.append(
            f"Generalization gap (mean relative change of Unseen {', '.join(METRIC_LABELS[m] for m in GAP_METRICS)} "
            f"over {html.escape(comp.reference)}'s Seen): <strong>{_pct(comp.gap)}</strong>{ci}."
        )
    counts = "; ".join(
        f"{_split_title(s.split)}: {s.n_agents} agents, {s.n_scored} scored, {s.n_excluded} without a "
        f"valid future" + (f", {s.n_missing} missing" if s.n_missing else "")
        for s in splits
    )
    notes.append(html.escape(counts) + ".")
    return ReportSection("Seen vs Unseen", body + "".join(f'<p class="note">{n}</p>' for n in notes))


# ------------------------------------------------------------------------------------------------
# 2. Per difficulty class and object type
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bar:
    """One bar: a split's value of the metric over one group, and the agents behind it."""

    split: str
    value: float | None
    n: int


def bars_svg(
    groups: Sequence[str], bars: Mapping[str, Sequence[Bar]], *, metric_label: str, title: str
) -> str:
    """Grouped vertical bars, one group per label, one bar per split, the agent count under each bar.

    Args:
        groups: group labels, left to right.
        bars: group label -> its bars (one per split, in a fixed split order).
        metric_label: the y axis quantity.
        title: the figure's accessible title.
    """
    splits = sorted({b.split for bs in bars.values() for b in bs}, key=lambda s: (s != SEEN_SPLIT, s))
    values = [b.value for bs in bars.values() for b in bs if b.value is not None and math.isfinite(b.value)]
    high = max(values, default=1.0) or 1.0
    ticks = nice_ticks(0.0, high, 5)
    top = max(ticks[-1] if ticks else high, high)
    bar_w, gap, left, plot_h, head, foot = 22.0, 18.0, 46.0, 160.0, 24.0, 44.0
    group_w = bar_w * max(len(splits), 1) + gap
    width = max(left + group_w * max(len(groups), 1) + 10, 330.0)  # room for the legend
    height = head + plot_h + foot + 18
    y0 = head + plot_h

    def y(v: float) -> float:
        return y0 - plot_h * v / top

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="bars" width="{_f(width)}" height="{_f(height)}" '
        f'viewBox="0 0 {_f(width)} {_f(height)}" role="img" font-family="{FONT}" font-size="10">',
        f"<title>{html.escape(title)}</title>",
        f'<text x="{_f(left)}" y="12" font-size="11" font-weight="600">{html.escape(metric_label)} (m)</text>',
    ]
    for t in ticks:
        parts.append(
            f'<line x1="{_f(left)}" y1="{_f(y(t))}" x2="{_f(width - 6)}" y2="{_f(y(t))}" stroke="#eee"/>'
        )
        parts.append(
            f'<text x="{_f(left - 4)}" y="{_f(y(t) + 3.5)}" text-anchor="end" fill="#555">{t:g}</text>'
        )
    parts.append(f'<line x1="{_f(left)}" y1="{_f(y0)}" x2="{_f(width - 6)}" y2="{_f(y0)}" stroke="#444"/>')
    for g, label in enumerate(groups):
        gx = left + gap / 2 + group_w * g
        for b in bars.get(label, ()):
            k = splits.index(b.split)
            bx = gx + bar_w * k
            colour = SPLIT_COLOURS.get(b.split, _OTHER_COLOUR)
            tip = f"{label} · {_split_title(b.split)} · n = {b.n} · {metric_label} {_fmt(b.value)}"
            if b.value is not None and math.isfinite(b.value):
                parts.append(
                    f'<rect class="bar" data-split="{html.escape(b.split)}" data-group="{html.escape(label)}" '
                    f'x="{_f(bx + 1)}" y="{_f(y(b.value))}" width="{_f(bar_w - 2)}" '
                    f'height="{_f(y0 - y(b.value))}" fill="{colour}"><title>{html.escape(tip)}</title></rect>'
                )
            parts.append(
                f'<text x="{_f(bx + bar_w / 2)}" y="{_f(y0 + 11)}" text-anchor="middle" font-size="8" '
                f'fill="#555">{b.n}</text>'
            )
        parts.append(
            f'<text x="{_f(gx + bar_w * len(splits) / 2)}" y="{_f(y0 + 26)}" text-anchor="middle">'
            f"{html.escape(label)}</text>"
        )
    lx = left
    for split in splits:
        parts.append(
            f'<rect x="{_f(lx)}" y="{_f(height - 12)}" width="10" height="10" '
            f'fill="{SPLIT_COLOURS.get(split, _OTHER_COLOUR)}"/>'
        )
        parts.append(
            f'<text x="{_f(lx + 14)}" y="{_f(height - 3)}">{html.escape(_split_title(split))}</text>'
        )
        lx += 80
    parts.append(f'<text x="{_f(lx)}" y="{_f(height - 3)}" fill="#555">(agents under each bar)</text></svg>')
    return "".join(parts)


def _group_bars(
    result: EvalResult, attribute: str, order: Sequence[str], metric: str
) -> tuple[list[str], dict]:
    present = {name for s in result.splits.values() for name in getattr(s, attribute)}
    groups = [g for g in order if g in present] + sorted(present - set(order))
    bars = {
        g: [
            Bar(
                s.split,
                getattr(s, attribute)[g].means[metric] if g in getattr(s, attribute) else None,
                getattr(s, attribute)[g].n if g in getattr(s, attribute) else 0,
            )
            for s in result.splits.values()
        ]
        for g in groups
    }
    return groups, bars


def groups_section(result: EvalResult, metric: str = REPORT_METRIC) -> ReportSection:
    """Bars per difficulty class and per object type, and the table of every metric behind them."""
    label = METRIC_LABELS[metric]
    classes, class_bars = _group_bars(result, "by_difficulty", (*DIFFICULTY_CLASSES, "none"), metric)
    types, type_bars = _group_bars(result, "by_object_type", TYPE_ORDER, metric)
    figures = bars_svg(
        classes, class_bars, metric_label=label, title=f"{label} per difficulty class"
    ) + bars_svg(types, type_bars, metric_label=label, title=f"{label} per object type")
    rows = []
    for s in result.splits.values():
        for kind, groups in (("difficulty", s.by_difficulty), ("type", s.by_object_type)):
            for name, stats in groups.items():
                rows.append(
                    [
                        _split_title(s.split),
                        f"{kind} {name}",
                        str(stats.n),
                        *(_fmt(stats.means[m]) for m in METRIC_NAMES),
                    ]
                )
    table = html_table(["Split", "Group", "n", *(METRIC_LABELS[m] for m in METRIC_NAMES)], rows)
    note = (
        '<p class="note">Difficulty classes are the Kalman-filter error at 6 s (easy, medium, hard); the '
        'headline balances them. "none": agents whose Kalman difficulty is undefined (scored, not balanced).</p>'
    )
    return ReportSection(
        "By difficulty class and object type", f'<div class="fig-row">{figures}</div>{note}{table}'
    )


# ------------------------------------------------------------------------------------------------
# 3. Per composition
# ------------------------------------------------------------------------------------------------


def composition_cells(result: EvalResult, metric: str = REPORT_METRIC) -> dict[tuple[str, str], Cell]:
    """``(c_e, c_s)`` -> heatmap cell over every scored split (a composition lies in one test split)."""
    cells: dict[tuple[str, str], Cell] = {}
    for s in result.splits.values():
        for key, stats in s.by_composition.items():
            value = stats.means[metric]
            cells[split_composition(key)] = Cell(
                value=value if math.isfinite(value) else None, n=stats.n, unseen=s.split == UNSEEN_SPLIT
            )
    return cells


def worst_compositions(
    split: SplitResult, metric: str, min_size: int, count: int
) -> list[tuple[str, float, int]]:
    """The ``count`` compositions of highest mean ``metric`` with at least ``min_size`` agents, worst first."""
    eligible = [
        (key, stats.means[metric], stats.n)
        for key, stats in split.by_composition.items()
        if stats.n >= min_size and math.isfinite(stats.means[metric])
    ]
    return sorted(eligible, key=lambda t: (-t[1], t[0]))[:count]


def compositions_section(result: EvalResult, metric: str = REPORT_METRIC) -> ReportSection:
    label = METRIC_LABELS[metric]
    cells = composition_cells(result, metric)
    if not cells:
        return ReportSection("Per composition", '<p class="note">No per-composition results.</p>')
    values = [c.value for c in cells.values() if c.value is not None]
    svg = composition_heatmap_svg(
        cells,
        heatmap_panels(list(cells)),
        value_range=(min(values), max(values)) if values else (0.0, 1.0),
        metric_label=label,
        title=f"{label} per (c_e, c_s) composition",
        counts=True,
    )
    min_size = int(result.config.get("min_group_size", MIN_GROUP_SIZE))
    rows = []
    for s in result.splits.values():
        for key, _, n in worst_compositions(s, metric, min_size, WORST_TABLE_ROWS):
            stats = s.by_composition[key]
            rows.append(
                [
                    _split_title(s.split),
                    key.replace(COMPOSITION_SEPARATOR, " | "),
                    str(n),
                    *(_fmt(stats.means[m]) for m in METRIC_NAMES),
                ]
            )
    table = html_table(
        ["Split", "Composition (c_e | c_s)", "n", *(METRIC_LABELS[m] for m in METRIC_NAMES)], rows
    )
    note = (
        f'<p class="note">Mean {html.escape(label)} per composition; the number in each cell is its agents. '
        f"Below: the worst compositions of each split with at least {min_size} agents.</p>"
    )
    return ReportSection("Per composition", f'<div class="heatmap-wrap">{svg}</div>{note}{table}')


# ------------------------------------------------------------------------------------------------
# 4. Where it fails: the worst compositions' agents, drawn
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Drawn:
    """One drawn agent: where it is, what it scored, and the PNG."""

    split: str
    composition: str
    scenario_id: str
    track_id: int
    value: float
    png: bytes


def find_manifest(result: EvalResult, splits_dir: str | os.PathLike[str] | None = None) -> pa.Table | None:
    """The manifest the result was scored against, found by its sha256 among the registered splits."""
    from longcomp_bench.splits.api import available_splits, load_setting

    for root, entry in available_splits(splits_dir):
        if entry.sha256 == result.manifest_sha256:
            return load_setting(entry.setting, entry.dataset, entry.version, root)[0]
    return None


def _wanted_agents(
    manifest: pa.Table, split: str, composition: str, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    cols = {
        name: manifest.column(name).to_numpy(zero_copy_only=False)
        for name in ("scenario_id", "track_id", "split", "c_e", "c_s")
    }
    keys = np.char.add(np.char.add(cols["c_e"].astype(str), COMPOSITION_SEPARATOR), cols["c_s"].astype(str))
    rows = np.flatnonzero((cols["split"].astype(str) == split) & (keys == composition))
    if len(rows) > MAX_CANDIDATES:
        rows = np.sort(np.random.default_rng(seed).choice(rows, MAX_CANDIDATES, replace=False))
    return cols["scenario_id"][rows].astype(str), cols["track_id"][rows].astype(np.int64)


def _predictions_of(reader: Any, scenario_id: np.ndarray, track_id: np.ndarray) -> tuple[np.ndarray, ...]:
    """Trajectories and probabilities of the given agents (in that order), streaming the submission."""
    wanted = np.char.add(np.char.add(scenario_id, "\x00"), track_id.astype(str))
    trajectories = np.full((len(wanted), 6, 80, 2), np.nan, dtype=np.float32)
    probabilities = np.zeros((len(wanted), 6), dtype=np.float64)
    order = np.argsort(wanted)
    for _, batch in reader.iter_batches():
        keys = np.char.add(np.char.add(batch.scenario_id.astype(str), "\x00"), batch.track_id.astype(str))
        pos = np.clip(np.searchsorted(wanted[order], keys), 0, len(wanted) - 1)
        hit = wanted[order][pos] == keys
        trajectories[order[pos[hit]]] = batch.trajectories[hit]
        probabilities[order[pos[hit]]] = batch.probabilities[hit]
    return trajectories, probabilities


def draw_agent(
    scenario: Any,
    track_id: int,
    trajectories: np.ndarray,
    probabilities: np.ndarray,
    future: np.ndarray,
    future_valid: np.ndarray,
    title: str,
) -> bytes:
    """A PNG of the agent on its scenario: the six modes (width by probability) and the true future."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from longcomp_bench.viz.scenario import plot_scenario

    fig = Figure(figsize=(4.2, 4.2), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    points = [future[future_valid]] + [trajectories[k] for k in range(len(trajectories))]
    span = max(float(np.ptp(np.concatenate(points), axis=0).max()) / 2 + 10.0, 30.0)
    plot_scenario(scenario, focal=int(track_id), ax=ax, view_radius=span, title=title)
    for k in np.argsort(probabilities)[::-1]:
        ax.plot(
            trajectories[k, :, 0],
            trajectories[k, :, 1],
            color=MODE_COLOURS[k % len(MODE_COLOURS)],
            linewidth=0.8 + 3.0 * float(probabilities[k]),
            alpha=0.9,
            zorder=8,
            label=f"mode {k + 1}: p = {probabilities[k]:.2f}",
        )
    truth = future[future_valid]
    if len(truth):
        ax.plot(
            truth[:, 0],
            truth[:, 1],
            color="black",
            linewidth=1.6,
            linestyle="--",
            zorder=9,
            label="ground truth",
        )
        ax.scatter(truth[-1:, 0], truth[-1:, 1], marker="x", color="black", s=30, zorder=9)
    ax.legend(loc="lower left", fontsize=5.5, framealpha=0.85)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", bbox_inches="tight")
    return buffer.getvalue()


def worst_agents(
    result: EvalResult,
    predictions: Any,
    db: Any,
    manifest: pa.Table,
    *,
    metric: str = REPORT_METRIC,
    groups: int = WORST_GROUPS,
    per_group: int = AGENTS_PER_GROUP,
) -> list[Drawn]:
    """Draw the agents of largest ``metric`` in each test split's worst compositions."""
    from longcomp_bench.evaluation.api import open_predictions
    from longcomp_bench.evaluation.groundtruth import extract_futures
    from longcomp_bench.evaluation.metrics import agent_metrics

    readers = open_predictions(predictions)
    if isinstance(db, (str, os.PathLike)):
        from longcomp_bench.io.database import read_database

        db = read_database(db)
    column = METRIC_NAMES.index(metric)
    min_size = int(result.config.get("min_group_size", MIN_GROUP_SIZE))
    seed = int(result.config.get("seed", 0))
    drawn: list[Drawn] = []
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        if split not in result.splits or split not in readers:
            continue
        for composition, _, _ in worst_compositions(result.splits[split], metric, min_size, groups):
            sid, tid = _wanted_agents(manifest, split, composition, seed)
            trajectories, probabilities = _predictions_of(readers[split], sid, tid)
            future = np.zeros((len(sid), 80, 2))
            valid = np.zeros((len(sid), 80), dtype=bool)
            scenarios = {}
            for s in np.unique(sid):  # one read per scenario of the composition
                scenarios[s] = db.get(str(s))
                rows = np.flatnonzero(sid == s)
                future[rows], valid[rows], _ = extract_futures(scenarios[s], tid[rows])
            known = np.isfinite(trajectories).all(axis=(1, 2, 3)) & valid.any(axis=1)
            values = np.full(len(sid), -np.inf)
            if known.any():
                values[known] = agent_metrics(
                    trajectories[known], probabilities[known], future[known], valid[known]
                ).values[:, column]
            for r in np.argsort(-values, kind="stable")[:per_group]:
                if not np.isfinite(values[r]):
                    continue
                title = (
                    f"{_split_title(split)} · {composition.replace(COMPOSITION_SEPARATOR, ' | ')}\n"
                    f"{sid[r]} / {tid[r]} · {METRIC_LABELS[metric]} {values[r]:.2f} m"
                )
                png = draw_agent(
                    scenarios[sid[r]],
                    int(tid[r]),
                    trajectories[r],
                    probabilities[r],
                    future[r],
                    valid[r],
                    title,
                )
                drawn.append(Drawn(split, composition, str(sid[r]), int(tid[r]), float(values[r]), png))
    return drawn


def drawings_section(drawn: Sequence[Drawn], reason: str = "") -> ReportSection:
    if not drawn:
        return ReportSection(
            "Where it fails", f'<p class="note">{html.escape(reason or "Nothing to draw.")}</p>'
        )
    figures = []
    for d in drawn:
        caption = (
            f"{_split_title(d.split)}, composition {d.composition.replace(COMPOSITION_SEPARATOR, ' | ')}: "
            f"scenario {d.scenario_id}, track {d.track_id}, {METRIC_LABELS[REPORT_METRIC]} {d.value:.2f} m"
        )
        data = base64.b64encode(d.png).decode("ascii")
        figures.append(
            f'<figure class="worst" data-split="{html.escape(d.split)}"><img alt="{html.escape(caption)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}</figcaption></figure>'
        )
    note = (
        f'<p class="note">The {AGENTS_PER_GROUP} agents of largest {METRIC_LABELS[REPORT_METRIC]} in each of the '
        f"{WORST_GROUPS} worst compositions of every test split: predicted modes in colour (wider is more "
        f"probable), the ground-truth future dashed black, the agent's history in red.</p>"
    )
    return ReportSection("Where it fails", note + f'<div class="drawings">{"".join(figures)}</div>')


# ------------------------------------------------------------------------------------------------
# The page
# ------------------------------------------------------------------------------------------------


def write_eval_report(
    result: EvalResult,
    out_dir: str | os.PathLike[str],
    *,
    predictions: Any = None,
    db: Any = None,
    manifest: Any = None,
    splits_dir: str | os.PathLike[str] | None = None,
) -> Path:
    """Write ``out_dir/report.html`` for ``result`` (see the module docstring).

    Args:
        result: the evaluation.
        out_dir: the folder to write into (created).
        predictions: the submission(s) scored (as given to ``evaluate``); with ``db``, the worst
            compositions' agents are drawn.
        db: the scenario database the ground truth came from.
        manifest: the manifest table or parquet file scored against; default the registered split
            whose sha256 is the result's.
        splits_dir: a splits folder to look for that split in.

    Returns:
        The page's path.
    """
    sections = [headline_section(result), groups_section(result), compositions_section(result)]
    reason = ""
    drawn: list[Drawn] = []
    if predictions is None or db is None:
        reason = (
            "Give the submission and the scenario database (longcomp evaluate ... --db DB --report DIR) to draw "
            "the worst compositions' agents."
        )
    else:
        if isinstance(manifest, (str, os.PathLike)):
            import pyarrow.parquet as pq

            manifest = pq.read_table(manifest)
        table = manifest if manifest is not None else find_manifest(result, splits_dir)
        if table is None:
            reason = (
                f"No registered split has manifest {result.manifest_sha256[:12]}...; pass manifest= to draw."
            )
        else:
            drawn = worst_agents(result, predictions, db, table)
    sections.append(drawings_section(drawn, reason))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    title = f"Report card: {result.method or 'submission'} on {result.dataset} {result.setting}"
    subtitle = (
        f"manifest {result.manifest_sha256[:16]}...; splits {', '.join(result.splits)}; "
        f"generated by longcomp_bench"
    )
    return write_report_html(out / REPORT_FILE, title, subtitle, sections, extra_css=_EXTRA_CSS)


__all__ = [
    "AGENTS_PER_GROUP",
    "REPORT_FILE",
    "REPORT_METRIC",
    "WORST_GROUPS",
    "bars_svg",
    "composition_cells",
    "worst_compositions",
    "write_eval_report",
]
