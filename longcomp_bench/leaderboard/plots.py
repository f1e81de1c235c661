"""Inline SVG figures of the leaderboard page, written as text (no plotting library, no network).

* ``gap_plot_svg``: each method's generalization gap with its bootstrap interval and its seeds;
* ``composition_heatmap_svg``: a method's error per (ego context, social context) composition,
  one panel per object type, Unseen compositions outlined.

Every number placed in a figure is formatted with a fixed precision, so the same entries give
byte-identical SVG.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape
from typing import Final

# Viridis, 9 evenly spaced stops (matplotlib's table): perceptually uniform and colour-blind safe.
VIRIDIS: Final = (
    (0x44, 0x01, 0x54),
    (0x47, 0x2D, 0x7B),
    (0x3B, 0x52, 0x8B),
    (0x2C, 0x72, 0x8E),
    (0x21, 0x91, 0x8C),
    (0x28, 0xAE, 0x80),
    (0x5E, 0xC9, 0x62),
    (0xAD, 0xDC, 0x30),
    (0xFD, 0xE7, 0x25),
)
TYPE_ORDER: Final = ("VEHICLE", "PEDESTRIAN", "CYCLIST")  # the usual WOMD order; others follow by name
UNSEEN_STROKE: Final = "#e4572e"
CELL_PX: Final = 18  # heatmap cell side, pixels
CHAR_PX: Final = 6.6  # approximate advance of a 12 px sans-serif character, for legend layout
GAP_ROW_PX: Final = 28  # gap plot row height, pixels
FONT: Final = "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif"


def _f(value: float) -> str:
    """A coordinate with two decimals, without trailing zeros ('12.5', '3')."""
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def viridis(t: float) -> str:
    """The viridis colour at ``t`` in [0, 1] (clipped), as ``#rrggbb``."""
    t = min(max(t, 0.0), 1.0) * (len(VIRIDIS) - 1)
    i = min(int(t), len(VIRIDIS) - 2)
    frac = t - i
    rgb = [round(a + (b - a) * frac) for a, b in zip(VIRIDIS[i], VIRIDIS[i + 1])]
    return "#" + "".join(f"{c:02x}" for c in rgb)


def nice_ticks(low: float, high: float, count: int = 5) -> list[float]:
    """Round tick values covering [low, high] (steps of 1, 2 or 5 times a power of ten)."""
    if not (math.isfinite(low) and math.isfinite(high)) or high <= low:
        return [low] if math.isfinite(low) else []
    raw = (high - low) / max(count - 1, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    start = math.floor(low / step + 1e-9) * step
    ticks = []
    value = start
    while value <= high + step * 1e-9:
        ticks.append(round(value, 12))
        value += step
    if ticks[0] > low + 1e-12:
        ticks.insert(0, round(ticks[0] - step, 12))
    if ticks[-1] < high - 1e-12:
        ticks.append(round(ticks[-1] + step, 12))
    return ticks


def _pct(value: float) -> str:
    return f"{100.0 * value:+.1f}%"


def _tick_pct(value: float, step: float) -> str:
    """An axis tick in percent with as many decimals as the step needs ('+50%', '+2.5%')."""
    decimals = 0 if 100.0 * step >= 1.0 - 1e-9 else 1 if 100.0 * step >= 0.1 - 1e-9 else 2
    if abs(value) < 1e-12:
        return "0%"
    return f"{100.0 * value:+.{decimals}f}%"


# ------------------------------------------------------------------------------------------------
# Generalization gap per method
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GapPoint:
    """One method's row of the gap plot (fractions: 0.05 is 5 %).

    Attributes:
        label: the method's display name.
        gap: its own gap (Unseen vs its own Seen), None when undefined.
        ci: the bootstrap interval of ``gap``, or None.
        seeds: the seeds' own gaps.
        vs_reference: the gap against the reference method's Seen values (the paper's), or None.
    """

    label: str
    gap: float | None
    ci: tuple[float, float] | None
    seeds: tuple[float, ...] = ()
    vs_reference: float | None = None


def gap_plot_svg(points: Sequence[GapPoint], *, title: str, reference: str | None = None) -> str:
    """A dot-and-whisker plot of each method's generalization gap, in percent.

    Args:
        points: the rows, top to bottom.
        title: the plot's accessible title.
        reference: display name of the reference method (for the legend of the hollow markers).

    Returns:
        An ``<svg>`` element.
    """
    label_w, plot_w, right = 170.0, 470.0, 36.0
    top, bottom = 46.0, 40.0
    width = label_w + plot_w + right
    height = top + GAP_ROW_PX * max(len(points), 1) + bottom
    values = [0.0]
    for p in points:
        values.extend(v for v in (p.gap, p.vs_reference) if v is not None)
        if p.ci is not None:
            values.extend(p.ci)
        values.extend(p.seeds)
    ticks = nice_ticks(min(values), max(values))
    lo, hi = ticks[0], ticks[-1]
    if hi <= lo:
        lo, hi = lo - 0.01, lo + 0.01
        ticks = [lo, lo + 0.01, hi]

    def x(v: float) -> float:
        return label_w + (v - lo) / (hi - lo) * plot_w

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="gap-plot" width="{_f(width)}" height="{_f(height)}" '
        f'viewBox="0 0 {_f(width)} {_f(height)}" role="img" font-family="{FONT}" font-size="12">',
        f"<title>{escape(title)}</title>",
    ]
    # Legend, laid out left to right.
    cursor = label_w
    legend = [("circle", "own gap and its 95% bootstrap interval"), ("seed", "seeds")]
    if reference is not None:
        legend.append(("diamond", f"gap vs {reference}'s Seen"))
    for marker, text in legend:
        if marker == "circle":
            parts.append(
                f'<line x1="{_f(cursor)}" y1="16" x2="{_f(cursor + 16)}" y2="16" stroke="#2c728e" '
                'stroke-width="2"/>'
            )
            parts.append(f'<circle cx="{_f(cursor + 8)}" cy="16" r="4.5" fill="#2c728e"/>')
        elif marker == "seed":
            parts.append(f'<circle cx="{_f(cursor + 8)}" cy="16" r="2.5" fill="#888"/>')
        else:
            parts.append(
                f'<path d="M{_f(cursor + 8)} 11 l5 5 l-5 5 l-5 -5 z" fill="none" stroke="{UNSEEN_STROKE}" '
                'stroke-width="1.5"/>'
            )
        parts.append(f'<text x="{_f(cursor + 22)}" y="20" fill="#222">{escape(text)}</text>')
        cursor += 22 + CHAR_PX * len(text) + 18
    plot_bottom = top + GAP_ROW_PX * max(len(points), 1)
    step = ticks[1] - ticks[0] if len(ticks) > 1 else 0.01
    for t in ticks:
        xt = x(t)
        parts.append(
            f'<line x1="{_f(xt)}" y1="{_f(top - 6)}" x2="{_f(xt)}" y2="{_f(plot_bottom)}" '
            f'stroke="{"#444" if t == 0 else "#ddd"}" stroke-width="{"1.2" if t == 0 else "1"}"/>'
        )
        parts.append(
            f'<text x="{_f(xt)}" y="{_f(plot_bottom + 16)}" text-anchor="middle" fill="#444">'
            f"{_tick_pct(t, step)}</text>"
        )
    parts.append(
        f'<text x="{_f(label_w + plot_w / 2)}" y="{_f(plot_bottom + 33)}" text-anchor="middle" fill="#222">'
        "gap = mean of Unseen / Seen − 1 over minADE6, minFDE6, Brier-minFDE6</text>"
    )
    for i, p in enumerate(points):
        cy = top + GAP_ROW_PX * (i + 0.5)
        if i % 2 == 0:
            parts.append(
                f'<rect x="0" y="{_f(cy - GAP_ROW_PX / 2)}" width="{_f(width)}" height="{GAP_ROW_PX}" '
                'fill="#f6f7f9"/>'
            )
            # Stripes go under the grid: re-draw the zero line over them.
            parts.append(
                f'<line x1="{_f(x(0))}" y1="{_f(cy - GAP_ROW_PX / 2)}" x2="{_f(x(0))}" '
                f'y2="{_f(cy + GAP_ROW_PX / 2)}" stroke="#444" stroke-width="1.2"/>'
            )
        parts.append(
            f'<text x="{_f(label_w - 10)}" y="{_f(cy + 4)}" text-anchor="end" fill="#222">{escape(p.label)}</text>'
        )
        if p.ci is not None:
            a, b = x(p.ci[0]), x(p.ci[1])
            parts.append(
                f'<line x1="{_f(a)}" y1="{_f(cy)}" x2="{_f(b)}" y2="{_f(cy)}" stroke="#2c728e" stroke-width="2"/>'
            )
            for end in (a, b):
                parts.append(
                    f'<line x1="{_f(end)}" y1="{_f(cy - 5)}" x2="{_f(end)}" y2="{_f(cy + 5)}" '
                    'stroke="#2c728e" stroke-width="2"/>'
                )
        for s in p.seeds:
            parts.append(
                f'<circle cx="{_f(x(s))}" cy="{_f(cy + 7)}" r="2.5" fill="#888"><title>seed: {_pct(s)}'
                "</title></circle>"
            )
        if p.vs_reference is not None:
            xr = x(p.vs_reference)
            parts.append(
                f'<path d="M{_f(xr)} {_f(cy - 5)} l5 5 l-5 5 l-5 -5 z" fill="none" stroke="{UNSEEN_STROKE}" '
                f'stroke-width="1.5"><title>{escape(p.label)} vs reference Seen: {_pct(p.vs_reference)}</title></path>'
            )
        if p.gap is not None:
            ci = "" if p.ci is None else f" [{_pct(p.ci[0])}, {_pct(p.ci[1])}]"
            parts.append(
                f'<circle cx="{_f(x(p.gap))}" cy="{_f(cy)}" r="4.5" fill="#2c728e">'
                f"<title>{escape(p.label)}: {_pct(p.gap)}{ci}</title></circle>"
            )
        else:
            parts.append(f'<text x="{_f(label_w + 4)}" y="{_f(cy + 4)}" fill="#888">undefined</text>')
    parts.append("</svg>")
    return "".join(parts)


# ------------------------------------------------------------------------------------------------
# Per-composition heatmap
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One composition of one method.

    Attributes:
        value: the metric's mean over the composition's agents, None when undefined.
        n: agents scored.
        unseen: whether the composition belongs to ``test_unseen``.
    """

    value: float | None
    n: int
    unseen: bool


def split_composition(key: str) -> tuple[str, str]:
    """``"c_e|c_s"`` -> ``(c_e, c_s)``."""
    c_e, _, c_s = key.partition("|")
    return c_e, c_s


def context_type(label: str) -> str:
    """The object type of a context label such as ``VEHICLE/7``; ``""`` without a prefix."""
    return label.split("/", 1)[0] if "/" in label else ""


def _natural_key(label: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", label))


def _type_key(kind: str) -> tuple[int, str]:
    return (TYPE_ORDER.index(kind) if kind in TYPE_ORDER else len(TYPE_ORDER), kind)


def heatmap_panels(keys: Sequence[tuple[str, str]]) -> list[tuple[str, list[str], list[str]]]:
    """Group compositions into panels: ``(type, ego contexts, social contexts)``, one per object type.

    A composition whose two contexts have different types goes to a panel named ``mixed``.
    """
    panels: dict[str, tuple[set[str], set[str]]] = {}
    for c_e, c_s in keys:
        kind = context_type(c_e) if context_type(c_e) == context_type(c_s) else "mixed"
        rows, cols = panels.setdefault(kind, (set(), set()))
        rows.add(c_e)
        cols.add(c_s)
    return [
        (kind, sorted(rows, key=_natural_key), sorted(cols, key=_natural_key))
        for kind, (rows, cols) in sorted(panels.items(), key=lambda kv: _type_key(kv[0]))
    ]


def _short(label: str, kind: str) -> str:
    return label[len(kind) + 1 :] if kind not in ("", "mixed") and label.startswith(kind + "/") else label


def composition_heatmap_svg(
    cells: Mapping[tuple[str, str], Cell],
    panels: Sequence[tuple[str, Sequence[str], Sequence[str]]],
    *,
    value_range: tuple[float, float],
    metric_label: str,
    title: str,
    counts: bool = False,
) -> str:
    """One method's per-composition error, a panel per object type, sharing a colour scale.

    Args:
        cells: ``(c_e, c_s)`` -> cell, for the compositions this method was scored on.
        panels: ``heatmap_panels`` of every composition of the setting (so that all methods of a
            setting share their axes).
        value_range: the colour scale's (low, high) in the metric's unit.
        metric_label: e.g. ``Brier-minFDE6``.
        title: the figure's accessible title.
        counts: write each cell's number of agents inside it (the tooltip always holds it).

    Returns:
        An ``<svg>`` element.
    """
    lo, hi = value_range
    span = hi - lo if hi > lo else 1.0
    gap, label_w, head = 30.0, 40.0, 46.0
    widths = [label_w + CELL_PX * len(cols) for _, _, cols in panels]
    heights = [head + CELL_PX * len(rows) + 24 for _, rows, _ in panels]
    legend_h = 60.0
    width = max(sum(widths) + gap * max(len(panels) - 1, 0) + 8, 560.0)
    height = max(heights, default=head) + legend_h
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="heatmap" width="{_f(width)}" height="{_f(height)}" '
        f'viewBox="0 0 {_f(width)} {_f(height)}" role="img" font-family="{FONT}" font-size="10">',
        f"<title>{escape(title)}</title>",
    ]
    x0 = 4.0
    for (kind, rows, cols), w in zip(panels, widths):
        gx = x0 + label_w
        parts.append(
            f'<text x="{_f(gx + CELL_PX * len(cols) / 2)}" y="12" text-anchor="middle" font-size="12" '
            f'font-weight="600">{escape(kind or "all")}</text>'
        )
        parts.append(
            f'<text x="{_f(gx + CELL_PX * len(cols) / 2)}" y="27" text-anchor="middle" fill="#555">'
            "social context c_s</text>"
        )
        for j, c_s in enumerate(cols):
            parts.append(
                f'<text x="{_f(gx + CELL_PX * (j + 0.5))}" y="{_f(head - 4)}" text-anchor="middle" fill="#555">'
                f"{escape(_short(c_s, kind))}</text>"
            )
        for i, c_e in enumerate(rows):
            cy = head + CELL_PX * i
            parts.append(
                f'<text x="{_f(gx - 4)}" y="{_f(cy + CELL_PX / 2 + 3.5)}" text-anchor="end" fill="#555">'
                f"{escape(_short(c_e, kind))}</text>"
            )
            for j, c_s in enumerate(cols):
                cell = cells.get((c_e, c_s))
                cx = gx + CELL_PX * j
                if cell is None:
                    parts.append(
                        f'<rect x="{_f(cx)}" y="{_f(cy)}" width="{CELL_PX}" height="{CELL_PX}" fill="#f2f2f2" '
                        'stroke="#fff" stroke-width="1"/>'
                    )
                    continue
                fill = "#bbbbbb" if cell.value is None else viridis((cell.value - lo) / span)
                shown = "undefined" if cell.value is None else f"{cell.value:.3f}"
                tip = (
                    f"{c_e} | {c_s} · {'Unseen' if cell.unseen else 'Seen'} · n = {cell.n} · "
                    f"{metric_label} {shown}"
                )
                stroke = (
                    f'stroke="{UNSEEN_STROKE}" stroke-width="2"'
                    if cell.unseen
                    else 'stroke="#fff" stroke-width="1"'
                )
                inset = 1.0 if cell.unseen else 0.0
                parts.append(
                    f'<rect x="{_f(cx + inset)}" y="{_f(cy + inset)}" width="{_f(CELL_PX - 2 * inset)}" '
                    f'height="{_f(CELL_PX - 2 * inset)}" fill="{fill}" {stroke}><title>{escape(tip)}</title></rect>'
                )
                if counts:
                    dark = cell.value is not None and (cell.value - lo) / span < 0.6  # viridis' dark end
                    text = str(cell.n) if cell.n < 1000 else f"{cell.n // 1000}k"
                    parts.append(
                        f'<text class="count" x="{_f(cx + CELL_PX / 2)}" y="{_f(cy + CELL_PX / 2 + 2.5)}" '
                        f'text-anchor="middle" font-size="7" fill="{"#fff" if dark else "#222"}" '
                        f'pointer-events="none">{text}</text>'
                    )
        parts.append(
            f'<text x="{_f(x0 + 6)}" y="{_f(head + CELL_PX * len(rows) / 2)}" fill="#555" text-anchor="middle" '
            f'transform="rotate(-90 {_f(x0 + 6)} {_f(head + CELL_PX * len(rows) / 2)})">ego context c_e</text>'
        )
        x0 += w + gap
    # Colour bar and key.
    ly = max(heights, default=head) + 8
    bar_w = 240.0
    steps = 48
    for k in range(steps):
        parts.append(
            f'<rect x="{_f(4 + bar_w * k / steps)}" y="{_f(ly)}" width="{_f(bar_w / steps + 0.3)}" height="10" '
            f'fill="{viridis(k / (steps - 1))}"/>'
        )
    for t in nice_ticks(lo, hi, 6):
        if lo - 1e-12 <= t <= hi + 1e-12:
            tx = 4 + bar_w * (t - lo) / span
            parts.append(
                f'<line x1="{_f(tx)}" y1="{_f(ly + 10)}" x2="{_f(tx)}" y2="{_f(ly + 14)}" stroke="#444"/>'
            )
            parts.append(
                f'<text x="{_f(tx)}" y="{_f(ly + 25)}" text-anchor="middle" fill="#444">{t:g}</text>'
            )
    parts.append(
        f'<text x="4" y="{_f(ly + 42)}" fill="#222">{escape(metric_label)} (m), mean per composition; '
        f"{lo:.3f} to {hi:.3f}</text>"
    )
    kx = 4 + bar_w + 24
    parts.append(
        f'<rect x="{_f(kx)}" y="{_f(ly - 1)}" width="12" height="12" fill="#ffffff" stroke="{UNSEEN_STROKE}" '
        'stroke-width="2"/>'
    )
    parts.append(
        f'<text x="{_f(kx + 18)}" y="{_f(ly + 9)}" fill="#222">Unseen composition (test_unseen)</text>'
    )
    parts.append(f'<rect x="{_f(kx)}" y="{_f(ly + 17)}" width="12" height="12" fill="#f2f2f2"/>')
    parts.append(
        f'<text x="{_f(kx + 18)}" y="{_f(ly + 27)}" fill="#222">composition absent from the test splits</text>'
    )
    parts.append("</svg>")
    return "".join(parts)
