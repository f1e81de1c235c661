"""The demo's outputs for people: the paper-style results table, the results figure and the HTML report.

``longcomp_bench.demo`` runs the pipeline; this module turns what it produced into

* a ``DemoTable`` in the layout of the paper's Table I (per setting: Seen ADE / FDE / Brier-FDE,
  Unseen ADE / FDE / Brier-FDE, each with its relative change from the reference method's Seen
  value), as text, Markdown, HTML and JSON;
* ``results.png``: Seen and Unseen Brier-minFDE6 per method with bootstrap intervals;
* ``report.html``: one self-contained page (figures embedded as base64 PNG) with the table, the
  split check, the stage timings and where every output went.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from longcomp_bench.evaluation.constants import GAP_METRICS, SEEN_SPLIT, SETTING_NAMES, UNSEEN_SPLIT
from longcomp_bench.evaluation.result import EvalResult, relative_change
from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES, NO_CLASS, ClassBalance
from longcomp_bench.io.atomic import atomic_path, atomic_write_text

REFERENCE_METHOD: Final = "mtr"  # relative changes divide by this method's Seen values (paper Table I)
SETTING_TITLES: Final = {"closed_world": "Closed world", "open_world": "Open world"}
METRIC_SHORT: Final = {"min_ade": "ADE", "min_fde": "FDE", "brier_min_fde": "Brier-FDE"}
RESULTS_FIGURE: Final = "results.png"
FIGURE_METRIC: Final = "brier_min_fde"


def display_name(method: str) -> str:
    """The paper's name of a reference baseline (``MTR + Both``), or the method's own name."""
    from longcomp_bench.leaderboard.entry import DISPLAY_NAMES

    return DISPLAY_NAMES.get(method, method)


def _finite(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def _fmt(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f}"


def _pct(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{100.0 * value:+.1f}%"


def _share(n: int, total: int) -> str:
    return "n/a" if total == 0 else f"{100.0 * n / total:.1f}%"


# ------------------------------------------------------------------------------------------------
# The table
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableRow:
    """One method on one setting.

    Attributes:
        setting: ``closed_world`` or ``open_world``.
        method: method name (``mtr_both``).
        status: ``ok``, or ``failed`` when the method produced no scores (``message`` says why).
        message: why the row is empty, or ``""``.
        seen / unseen: metric -> difficulty-balanced headline value (metres; miss rate a fraction).
        seen_ci / unseen_ci: metric -> bootstrap interval of the headline, when computed.
        relative_seen / relative_unseen: metric -> value / reference's Seen value - 1.
        own_gap: the method's own generalization gap (Unseen vs its own Seen, mean over ADE, FDE,
            Brier-FDE; a fraction).
        own_gap_ci: bootstrap interval of ``own_gap``.
        n_seen / n_unseen: agents scored in test_seen / test_unseen.
        run_dir: the run folder the numbers come from.
        no_class: split -> (agents of no difficulty class, agents scored), when known.
    """

    setting: str
    method: str
    status: str
    message: str = ""
    seen: dict[str, float] | None = None
    unseen: dict[str, float] | None = None
    seen_ci: dict[str, tuple[float, float]] | None = None
    unseen_ci: dict[str, tuple[float, float]] | None = None
    relative_seen: dict[str, float] | None = None
    relative_unseen: dict[str, float] | None = None
    own_gap: float | None = None
    own_gap_ci: tuple[float, float] | None = None
    n_seen: int = 0
    n_unseen: int = 0
    run_dir: str = ""
    no_class: dict[str, tuple[int, int]] | None = None

    @property
    def name(self) -> str:
        """The method's display name."""
        return display_name(self.method)

    def to_dict(self) -> dict[str, Any]:
        """The row as JSON-ready values (NaN as null)."""

        def values(d: Mapping[str, float] | None) -> dict[str, float | None] | None:
            return None if d is None else {k: _finite(v) for k, v in d.items()}

        def intervals(d: Mapping[str, tuple[float, float]] | None) -> dict[str, list[float | None]] | None:
            return None if d is None else {k: [_finite(v[0]), _finite(v[1])] for k, v in d.items()}

        return {
            "setting": self.setting,
            "method": self.method,
            "name": self.name,
            "status": self.status,
            "message": self.message,
            "seen": values(self.seen),
            "unseen": values(self.unseen),
            "seen_ci": intervals(self.seen_ci),
            "unseen_ci": intervals(self.unseen_ci),
            "relative_seen": values(self.relative_seen),
            "relative_unseen": values(self.relative_unseen),
            "own_gap": _finite(self.own_gap),
            "own_gap_ci": None if self.own_gap_ci is None else [_finite(v) for v in self.own_gap_ci],
            "n_seen": self.n_seen,
            "n_unseen": self.n_unseen,
            "run_dir": self.run_dir,
            "no_class": None if self.no_class is None else {k: list(v) for k, v in self.no_class.items()},
        }


def row_from_result(result: EvalResult, run_dir: str | os.PathLike[str] = "") -> TableRow:
    """A row with the absolute values of one run's ``evaluation.json`` (relative changes unset)."""
    seen = result.splits.get(SEEN_SPLIT)
    unseen = result.splits.get(UNSEEN_SPLIT)
    comparison = result.comparison
    own_gap = comparison.gap if comparison is not None else None
    return TableRow(
        setting=result.setting,
        method=result.method,
        status="ok",
        seen=dict(seen.headline) if seen else None,
        unseen=dict(unseen.headline) if unseen else None,
        seen_ci=dict(seen.ci) if seen and seen.ci else None,
        unseen_ci=dict(unseen.ci) if unseen and unseen.ci else None,
        own_gap=own_gap,
        own_gap_ci=comparison.gap_ci if comparison is not None else None,
        n_seen=seen.n_scored if seen else 0,
        n_unseen=unseen.n_scored if unseen else 0,
        run_dir=str(run_dir),
        no_class={
            name: (s.by_difficulty[NO_CLASS].n if NO_CLASS in s.by_difficulty else 0, s.n_scored)
            for name, s in result.splits.items()
        },
    )


def with_reference(
    rows: Sequence[TableRow], reference: str | None = REFERENCE_METHOD
) -> tuple[list[TableRow], str | None]:
    """Fill the relative changes of one setting's rows against ``reference``'s Seen values.

    When the reference has no Seen values (it was not run, or failed), every row is compared
    with its own Seen values instead, and the returned reference is None.

    Returns:
        The rows with relative changes, and the reference method actually used.
    """
    base = next((r for r in rows if r.method == reference and r.seen is not None), None)
    out = []
    for row in rows:
        ref_seen = base.seen if base is not None else row.seen
        if row.status != "ok" or ref_seen is None:
            out.append(row)
            continue
        out.append(
            replace(
                row,
                relative_seen=relative_change(row.seen, ref_seen) if row.seen else None,
                relative_unseen=relative_change(row.unseen, ref_seen) if row.unseen else None,
            )
        )
    return out, (base.method if base is not None else None)


@dataclass(frozen=True)
class DemoTable:
    """The demo's results in the paper's Table I layout.

    Attributes:
        dataset / version: the splits the methods ran on.
        rows: per setting (closed world first), the methods in run order.
        references: setting -> the method whose Seen values the relative changes divide by
            (None: each method's own Seen).
        budget: one line saying what the learned methods were trained with.
        balances: setting -> the difficulty classes every value of the setting averages
            (``rebalance_together`` over its methods' results), when known.
    """

    dataset: str
    version: str
    rows: tuple[TableRow, ...]
    references: dict[str, str | None]
    budget: str = ""
    balances: dict[str, ClassBalance] = field(default_factory=dict)

    def settings(self) -> list[str]:
        """The settings that have rows, in the canonical order."""
        present = {r.setting for r in self.rows}
        return [s for s in SETTING_NAMES if s in present]

    def rows_of(self, setting: str) -> list[TableRow]:
        """The rows of one setting, in table order."""
        return [r for r in self.rows if r.setting == setting]

    def _caption(self, setting: str) -> str:
        ref = self.references.get(setting)
        against = f"relative change vs {display_name(ref)}'s Seen" if ref else "relative change vs own Seen"
        return (
            f"{SETTING_TITLES.get(setting, setting)} ({self.dataset} v{self.version}; difficulty-balanced "
            f"values in metres; in parentheses: {against})"
        )

    def classes_line(self, setting: str) -> str:
        """Which classes the setting's values average and why, the per-class counts and the no-class share."""
        balance = self.balances.get(setting)
        if balance is None:
            return ""
        text = balance.describe()
        parts = [f"Difficulty classes: {text[:1].upper()}{text[1:]}."]
        splits = [s for s in (SEEN_SPLIT, UNSEEN_SPLIT) if s in balance.counts]
        counts = " · ".join(
            f"{c} " + " / ".join(f"{balance.counts[s][c]:,}" for s in splits) for c in DIFFICULTY_CLASSES
        )
        first = next((r for r in self.rows_of(setting) if r.no_class), None)
        if first is not None and first.no_class is not None:
            none = " / ".join(
                f"{first.no_class[s][0]:,} ({_share(*first.no_class[s])})"
                for s in splits
                if s in first.no_class
            )
            counts += f" · {NO_CLASS} (no 6 s value, never balanced) {none}"
        labels = " / ".join("Seen" if s == SEEN_SPLIT else "Unseen" for s in splits)
        parts.append(f"Scored agents ({labels}): {counts}.")
        return " ".join(parts)

    def _cells(self, row: TableRow) -> list[str]:
        if row.status != "ok":
            return [f"failed: {row.message}"]
        ref = self.references.get(row.setting)
        cells = []
        for values, relative, is_seen in (
            (row.seen, row.relative_seen, True),
            (row.unseen, row.relative_unseen, False),
        ):
            for m in GAP_METRICS:
                if values is None:
                    cells.append("n/a")
                    continue
                own_base = is_seen and (row.method == ref or ref is None)
                change = "(-)" if own_base else f"({_pct(relative[m] if relative else None)})"
                cells.append(f"{_fmt(values[m])} {change}")
        ci = "" if row.own_gap_ci is None else f" [{_pct(row.own_gap_ci[0])}, {_pct(row.own_gap_ci[1])}]"
        cells.append(f"{_pct(row.own_gap)}{ci}")
        return cells

    @staticmethod
    def header() -> list[str]:
        """Column titles of the text and Markdown tables."""
        return [
            "Method",
            *(f"{split} {METRIC_SHORT[m]}" for split in ("Seen", "Unseen") for m in GAP_METRICS),
            "Own gap [95% CI]",
        ]

    def text(self) -> str:
        """Plain-text table, one block per setting."""
        lines: list[str] = []
        for setting in self.settings():
            rows = [[r.name, *self._cells(r)] for r in self.rows_of(setting)]
            header = self.header()
            full = [r for r in rows if len(r) == len(header)]
            widths = [max(len(x[i]) for x in [header, *full]) for i in range(len(header))]
            widths[0] = max(widths[0], *(len(r[0]) for r in rows))
            if lines:
                lines.append("")
            lines.append(self._caption(setting))
            lines.append("  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip())
            lines.append("  ".join("-" * w for w in widths))
            for r in rows:
                lines.append(
                    "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
                    if len(r) == len(header)
                    else f"{r[0].ljust(widths[0])}  {r[1]}"
                )
            if self.classes_line(setting):
                lines.append(self.classes_line(setting))
        if self.budget:
            lines += ["", self.budget]
        lines.append(
            "Own gap: mean relative change of a method's Unseen over its own Seen values (ADE, FDE, "
            "Brier-FDE)."
        )
        return "\n".join(lines)

    def markdown(self) -> str:
        """GitHub Markdown, one table per setting."""
        lines = [f"# Demo results: {self.dataset} v{self.version}", ""]
        for setting in self.settings():
            lines += [
                f"## {self._caption(setting)}",
                "",
                "| " + " | ".join(self.header()) + " |",
                "|" + "---|" * len(self.header()),
            ]
            for row in self.rows_of(setting):
                cells = self._cells(row)
                if len(cells) == 1:
                    cells = cells + [""] * (len(self.header()) - 2)
                lines.append("| " + " | ".join([row.name, *cells]).replace("\n", " ") + " |")
            lines.append("")
            if self.classes_line(setting):
                lines += [self.classes_line(setting), ""]
        if self.budget:
            lines += [self.budget, ""]
        return "\n".join(lines)

    def html(self) -> str:
        """HTML tables (no page around them)."""
        parts = []
        for setting in self.settings():
            head = "".join(f"<th>{html.escape(h)}</th>" for h in self.header())
            body = []
            for row in self.rows_of(setting):
                cells = self._cells(row)
                if len(cells) == 1:
                    tds = (
                        f'<td colspan="{len(self.header()) - 1}" class="failed">{html.escape(cells[0])}</td>'
                    )
                else:
                    tds = "".join(f"<td>{html.escape(c)}</td>" for c in cells)
                body.append(f'<tr><th scope="row">{html.escape(row.name)}</th>{tds}</tr>')
            parts.append(
                f"<table><caption>{html.escape(self._caption(setting))}</caption><thead><tr>{head}"
                f"</tr></thead><tbody>{''.join(body)}</tbody></table>"
            )
            if self.classes_line(setting):
                parts.append(f'<p class="classes">{html.escape(self.classes_line(setting))}</p>')
        return "\n".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """The table as JSON-ready values."""
        return {
            "dataset": self.dataset,
            "version": self.version,
            "references": dict(self.references),
            "budget": self.budget,
            "rows": [r.to_dict() for r in self.rows],
            "classes": {s: b.to_dict() for s, b in self.balances.items()},
        }


def build_table(
    rows: Sequence[TableRow],
    dataset: str,
    version: str,
    *,
    budget: str = "",
    reference: str | None = REFERENCE_METHOD,
    balances: Mapping[str, ClassBalance] | None = None,
) -> DemoTable:
    """Group rows by setting and fill their relative changes against ``reference``'s Seen values.

    The rows of a setting must average the same difficulty classes (``rebalance_together``; the
    choice is ``balances[setting]``), so that the relative changes compare like with like.
    """
    out: list[TableRow] = []
    references: dict[str, str | None] = {}
    for setting in SETTING_NAMES:
        filled, used = with_reference([r for r in rows if r.setting == setting], reference)
        if filled:
            references[setting] = used
            out.extend(filled)
    return DemoTable(
        dataset=dataset,
        version=version,
        rows=tuple(out),
        references=references,
        budget=budget,
        balances=dict(balances or {}),
    )


# ------------------------------------------------------------------------------------------------
# The results figure
# ------------------------------------------------------------------------------------------------


def plot_results(table: DemoTable, path: str | os.PathLike[str], metric: str = FIGURE_METRIC) -> Path:
    """Seen and Unseen values of ``metric`` per method, one panel per setting, with bootstrap intervals.

    Returns:
        The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import numpy as np

    settings = table.settings()
    fig, axes = plt.subplots(
        1, max(len(settings), 1), figsize=(6.0 * max(len(settings), 1), 4.2), squeeze=False
    )
    for ax, setting in zip(axes[0], settings):
        rows = [r for r in table.rows_of(setting) if r.status == "ok"]
        x = np.arange(len(rows), dtype=np.float64)
        for offset, split, values_of, ci_of, color in (
            (-0.2, "Seen", lambda r: r.seen, lambda r: r.seen_ci, "#4c72b0"),
            (0.2, "Unseen", lambda r: r.unseen, lambda r: r.unseen_ci, "#dd8452"),
        ):
            heights = np.array(
                [values_of(r)[metric] if values_of(r) else np.nan for r in rows], dtype=np.float64
            )
            low = np.array(
                [heights[i] - ci_of(r)[metric][0] if ci_of(r) else 0.0 for i, r in enumerate(rows)]
            )
            high = np.array(
                [ci_of(r)[metric][1] - heights[i] if ci_of(r) else 0.0 for i, r in enumerate(rows)]
            )
            errors = np.nan_to_num(np.stack([low, high]), nan=0.0).clip(min=0.0)
            ax.bar(x + offset, heights, width=0.4, label=split, color=color, yerr=errors, capsize=3)
        ax.set_xticks(x, [r.name for r in rows], rotation=25, ha="right")
        ax.set_ylabel(f"{METRIC_SHORT.get(metric, metric)} (m, balanced)")
        ax.set_title(SETTING_TITLES.get(setting, setting))
        ax.grid(axis="y", alpha=0.3)
        ax.legend(frameon=False)
    fig.suptitle(f"{table.dataset} v{table.version}: Seen vs Unseen (95% bootstrap intervals)")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------------------
# The HTML report
# ------------------------------------------------------------------------------------------------

_CSS: Final = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1200px;
color:#222;line-height:1.45;padding:0 16px}
h1{font-size:1.6em;margin-bottom:4px}h2{margin-top:32px;border-bottom:1px solid #ddd;padding-bottom:4px}
.meta{color:#666}
table{border-collapse:collapse;margin:12px 0 20px;font-size:0.92em}
caption{text-align:left;font-weight:600;padding:4px 0}
th,td{border:1px solid #ddd;padding:4px 8px;text-align:left;vertical-align:top}
thead th{background:#f4f4f4}
td.failed,.status-failed{color:#b00020}.status-ok,.status-reused{color:#1b5e20}.status-skipped{color:#8a6d00}
figure{margin:16px 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{color:#555;font-size:0.9em}
code{background:#f4f4f4;padding:1px 4px;border-radius:3px}
"""


@dataclass(frozen=True)
class ReportSection:
    """A titled block of pre-rendered HTML."""

    title: str
    body: str


def embed_png(path: str | os.PathLike[str], caption: str) -> str:
    """A ``<figure>`` holding the PNG at ``path`` as a base64 data URI."""
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def html_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], *, raw_columns: Sequence[int] = ()
) -> str:
    """A plain HTML table; cells are escaped except in ``raw_columns``."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(f"<td>{c if i in raw_columns else html.escape(c)}</td>" for i, c in enumerate(row))
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def status_html(status: str) -> str:
    """A run status as an HTML badge (its CSS class is ``status-<status>``)."""
    return f'<span class="status-{html.escape(status)}">{html.escape(status)}</span>'


def write_report_html(
    path: str | os.PathLike[str],
    title: str,
    subtitle: str,
    sections: Sequence[ReportSection],
    *,
    extra_css: str = "",
) -> Path:
    """Write a self-contained HTML page (inline CSS, no scripts, no external resources).

    ``extra_css`` is appended to the page's style sheet.
    """
    blocks = "\n".join(f"<section><h2>{html.escape(s.title)}</h2>\n{s.body}\n</section>" for s in sections)
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)}</title><style>{_CSS}{extra_css}</style></head>\n<body>"
        f'<h1>{html.escape(title)}</h1><p class="meta">{html.escape(subtitle)}</p>\n{blocks}\n</body></html>\n'
    )
    out = Path(path)
    atomic_write_text(out, page)
    return out
