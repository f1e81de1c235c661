"""``longcomp leaderboard render``: ``README.md`` (paper Table I layout) and a static ``index.html``.

For every (dataset, split version, setting) the entries form one board. Each row shows the
method's difficulty-balanced Seen and Unseen minADE6, minFDE6 and Brier-minFDE6 (the seed mean,
± the seed standard deviation when there are several seeds) and, in parentheses, the relative
change from the reference method's Seen value, as in the paper's Table I.

Every value of a board averages the same difficulty classes: those holding at least
``min_class_agents`` scored agents in both test splits of every entry (``choose_headline_classes``).
Each value is computed from the entry's own per-class means and counts; where an entry's stored
headline averaged other classes (an entry scored under the paper's per-split rule), the value is
restated over the board's classes and marked ``†``, without the seed spread or the interval the
entry cannot give for it. Each board lists its per-class counts, the classes that entered, why any
was left out, and the share of agents of no class. The reference is
``mtr`` by default (the paper's); a board without it compares each method with its own Seen
values. Two gap columns follow: the gap against the reference's Seen (the paper's 2.8 % for
MTR + Both) and the method's own gap with its bootstrap interval.

``index.html`` is self-contained (inline CSS, JS and SVG; no request leaves the page): sortable
tables (click a header; ``#sort=<table id>:<column key>:<asc|desc>`` in the URL sorts on load),
a breakdown by difficulty class and object type, the gap plot, and a per-composition heatmap
with a method selector. The output is deterministic: the same entries give the same bytes.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any, Final

from longcomp_bench import __version__, resources
from longcomp_bench.evaluation.constants import (
    GAP_METRICS,
    METRIC_LABELS,
    SEEN_SPLIT,
    SETTING_NAMES,
    UNSEEN_SPLIT,
)
from longcomp_bench.evaluation.stratify import (
    DEFAULT_BALANCE_RULE,
    DIFFICULTY_CLASSES,
    MIN_CLASS_AGENTS,
    NO_CLASS,
    ClassBalance,
    choose_headline_classes,
    smallest_counts,
)
from longcomp_bench.leaderboard.entry import read_entries, write_text
from longcomp_bench.leaderboard.plots import (
    TYPE_ORDER,
    Cell,
    GapPoint,
    composition_heatmap_svg,
    gap_plot_svg,
    heatmap_panels,
    split_composition,
)
from longcomp_bench.leaderboard.schema import REFERENCE_EPOCHS, EntryError
from longcomp_bench.leaderboard.validate import (
    balanced_or_none,
    consistency_errors,
    entry_class_counts,
    entry_headline_classes,
    mean_or_none,
    relative_or_none,
)

DEFAULT_REFERENCE: Final = "mtr"  # the paper's reference method (Table I)
TABLE_METRICS: Final = GAP_METRICS  # Table I: ADE, FDE, Brier-FDE
HEATMAP_METRIC: Final = "brier_min_fde"
README_FILE: Final = "README.md"
HTML_FILE: Final = "index.html"
SETTING_TITLES: Final = {"closed_world": "Closed world", "open_world": "Open world"}
SPLIT_TITLES: Final = {SEEN_SPLIT: "Seen", UNSEEN_SPLIT: "Unseen"}
MISSING: Final = "–"
RESTATED: Final = "†"  # a value restated over the board's classes from the entry's per-class means
BELOW_BUDGET: Final = "◇"  # trained runs below the reference budget (REFERENCE_EPOCHS): not converged


# ------------------------------------------------------------------------------------------------
# The model of a board
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One entry on its board, its values over the board's difficulty classes.

    Attributes:
        entry: the entry.
        headline: split -> metric -> the balanced value over the board's classes (None: undefined).
        restated: split -> whether the entry's stored headline averaged other classes, so that
            ``headline`` was recomputed from its per-class means (no seed spread nor interval then).
        rel_seen: metric -> relative change of Seen from the reference's Seen; None for the
            reference itself and on a board without reference (shown as ``(-)``).
        rel_unseen: metric -> relative change of Unseen from the reference's Seen (or from the
            method's own Seen without reference).
        gap_vs_reference: mean of ``rel_unseen`` over the Table I metrics (the paper's gap).
        is_reference: whether this is the board's reference method.
        own_gap: the method's own gap (Unseen vs its own Seen) over the board's classes.
        own_gap_ci: the entry's bootstrap interval of ``own_gap``, when no value was restated.
    """

    entry: Mapping[str, Any]
    headline: dict[str, dict[str, float | None]]
    restated: dict[str, bool]
    rel_seen: dict[str, float | None] | None
    rel_unseen: dict[str, float | None]
    gap_vs_reference: float | None
    is_reference: bool
    own_gap: float | None
    own_gap_ci: Sequence[float | None] | None

    @property
    def method(self) -> str:
        return str(self.entry["method"])

    @property
    def name(self) -> str:
        return str(self.entry["display_name"])

    @property
    def any_restated(self) -> bool:
        return any(self.restated.values())

    @property
    def below_budget(self) -> bool:
        """Trained for fewer epochs than the reference budget of its preset (an entry with a budget)."""
        budget = self.entry.get("budget")
        if not budget:
            return False
        return int(budget["epochs_trained"]) < REFERENCE_EPOCHS.get(str(budget["preset"]), 0)

    def value(self, split: str, metric: str) -> float | None:
        return self.headline[split][metric]

    def std(self, split: str, metric: str) -> float | None:
        block = self.entry["metrics"][split]["headline_std"]
        return None if block is None or self.restated[split] else block[metric]

    def relative(self, split: str, metric: str) -> float | None:
        rel = self.rel_seen if split == SEEN_SPLIT else self.rel_unseen
        return None if rel is None else rel[metric]

    def seed_gaps(self) -> tuple[float, ...]:
        """The seeds' own gaps, when they are over the board's classes."""
        if self.any_restated:
            return ()
        return tuple(s["gap"] for s in self.entry["seeds"]["per_seed"] if s["gap"] is not None)


@dataclass(frozen=True)
class Board:
    """The entries of one (dataset, split version, setting), reference first then by Unseen Brier-minFDE6.

    Attributes:
        balance: the difficulty classes every value of the board averages, and why any is left out
            (counts: the smallest of the entries' counts of each class in each test split).
        no_class: split -> (agents of no difficulty class, scored agents), from the first entry.
    """

    dataset: str
    setting: str
    manifest_version: str
    manifest_sha256: str
    reference: Row | None
    rows: tuple[Row, ...]
    balance: ClassBalance
    no_class: dict[str, tuple[int, int]]

    @property
    def key(self) -> str:
        """A name usable as an HTML id."""
        return _slug(f"{self.dataset}-v{self.manifest_version}-{self.setting}")

    @property
    def title(self) -> str:
        return f"{self.dataset} v{self.manifest_version} · {SETTING_TITLES.get(self.setting, self.setting)}"

    @property
    def any_restated(self) -> bool:
        return any(r.any_restated for r in self.rows)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-")


def _ranking_key(row: Row) -> tuple[bool, int, float, str]:
    value = row.value(UNSEEN_SPLIT, "brier_min_fde")
    return (not row.is_reference, value is None, value if value is not None else 0.0, row.method)


def board_balance(
    entries: Sequence[Mapping[str, Any]],
    rule: str = DEFAULT_BALANCE_RULE,
    min_class_agents: int = MIN_CLASS_AGENTS,
) -> ClassBalance:
    """The classes of a board: chosen by ``rule`` over both test splits of every entry at once."""
    counts = smallest_counts(
        [{s: entry_class_counts(e, s) for s in (SEEN_SPLIT, UNSEEN_SPLIT)} for e in entries]
    )
    return choose_headline_classes(counts, rule, min_class_agents)


def _board_values(entry: Mapping[str, Any], balance: ClassBalance) -> tuple[dict, dict[str, bool]]:
    """split -> metric -> value over the board's classes, and whether each split was restated."""
    stored = entry_headline_classes(entry)
    headline: dict[str, dict[str, float | None]] = {}
    restated: dict[str, bool] = {}
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        block = entry["metrics"][split]
        classes = balance.classes[split]
        restated[split] = stored[split] != classes
        headline[split] = (
            {m: balanced_or_none(block, classes, m) for m in block["headline"]}
            if restated[split]
            else dict(block["headline"])
        )
    return headline, restated


def build_boards(
    entries: Sequence[Mapping[str, Any]],
    reference: str | None = DEFAULT_REFERENCE,
    *,
    min_class_agents: int = MIN_CLASS_AGENTS,
    rule: str = DEFAULT_BALANCE_RULE,
) -> list[Board]:
    """Group entries into boards, choose each board's classes, and compute the Table I relative changes.

    Args:
        entries: schema-valid entries.
        reference: method whose Seen values the relative changes divide by; None compares each
            method with its own Seen values.
        min_class_agents: scored agents a class needs in both test splits to enter the values.
        rule: ``common`` (the same classes on both sides, the default) or ``paper``.

    Raises:
        EntryError: two entries of one setting and split version were scored on different manifests.
    """
    groups: dict[tuple[str, int, int, str], list[Mapping[str, Any]]] = {}
    for e in entries:
        order = SETTING_NAMES.index(e["setting"]) if e["setting"] in SETTING_NAMES else len(SETTING_NAMES)
        groups.setdefault((e["dataset"], int(e["manifest_version"]), order, e["setting"]), []).append(e)
    boards = []
    for (dataset, version, _order, setting), members in sorted(groups.items()):
        shas = sorted({e["manifest_sha256"] for e in members})
        if len(shas) > 1:
            raise EntryError(
                f"entries of {dataset}/{setting}/v{version} were scored on different manifests ({', '.join(shas)}): "
                "run `longcomp leaderboard validate`"
            )
        balance = board_balance(members, rule, min_class_agents)
        values = {e["method"]: _board_values(e, balance) for e in members}
        ref = next((e for e in members if e["method"] == reference), None)
        ref_seen = None if ref is None else values[ref["method"]][0][SEEN_SPLIT]
        rows = []
        for e in members:
            headline, restated = values[e["method"]]
            seen, unseen = headline[SEEN_SPLIT], headline[UNSEEN_SPLIT]
            base = ref_seen if ref_seen is not None else seen
            is_ref = ref is not None and e["method"] == reference
            rel_seen = (
                None
                if (is_ref or ref_seen is None)
                else {m: relative_or_none(seen[m], base[m]) for m in seen}
            )
            rel_unseen = {m: relative_or_none(unseen[m], base[m]) for m in unseen}
            if any(restated.values()):
                own = mean_or_none([relative_or_none(unseen[m], seen[m]) for m in GAP_METRICS])
                own_ci = None
            else:
                own, own_ci = e["gap"]["value"], e["gap"]["ci"]
            rows.append(
                Row(
                    e,
                    headline,
                    restated,
                    rel_seen,
                    rel_unseen,
                    mean_or_none([rel_unseen[m] for m in GAP_METRICS]),
                    is_ref,
                    own,
                    own_ci,
                )
            )
        rows.sort(key=_ranking_key)
        ref_row = next((r for r in rows if r.is_reference), None)
        first = rows[0].entry["metrics"]
        no_class = {
            split: (
                int(first[split]["by_difficulty"].get(NO_CLASS, {}).get("n", 0)),
                int(first[split]["n_scored"]),
            )
            for split in (SEEN_SPLIT, UNSEEN_SPLIT)
        }
        boards.append(Board(dataset, setting, str(version), shas[0], ref_row, tuple(rows), balance, no_class))
    return boards


# ------------------------------------------------------------------------------------------------
# Formatting
# ------------------------------------------------------------------------------------------------


def fmt_value(value: float | None, digits: int = 3) -> str:
    return MISSING if value is None else f"{value:.{digits}f}"


def fmt_pct(value: float | None) -> str:
    return MISSING if value is None else f"{100.0 * value:+.1f}%"


def fmt_rel(value: float | None, is_base: bool) -> str:
    """``(-)`` for the reference value itself, else ``(+1.2%)``."""
    return "(-)" if is_base else f"({fmt_pct(value)})"


def fmt_interval(interval: Sequence[float | None] | None) -> str:
    if interval is None or None in interval:
        return ""
    return f"[{fmt_pct(interval[0])}, {fmt_pct(interval[1])}]"


def fmt_params(n: int | None) -> str:
    if n is None:
        return MISSING
    if n >= 1_000_000:
        return f"{n / 1e6:.2f}M"
    if n >= 1_000:
        return f"{n / 1e3:.1f}k"
    return str(n)


def fmt_share(n: int, total: int) -> str:
    return MISSING if total == 0 else f"{100.0 * n / total:.1f}%"


def _mark(restated: bool) -> str:
    return RESTATED if restated else ""


def own_gap_text(row: Row) -> str:
    """The own gap, its restatement mark and its interval (when the entry gives one)."""
    ci = fmt_interval(row.own_gap_ci)
    return fmt_pct(row.own_gap) + _mark(row.any_restated) + (f" {ci}" if ci else "")


def budget_text(entry: Mapping[str, Any]) -> str:
    """What an entry's runs were trained with, in words; empty without a budget."""
    b = entry.get("budget")
    if not b:
        return ""
    cap = f", capped at {b['max_steps']} steps" if b.get("max_steps") is not None else ""
    return (
        f"{b['preset']} preset, {b['steps']} steps per seed ({b['epochs_trained']} of {b['epochs']} epochs"
        f"{cap}), batch {b['batch_size']}, {b['n_seeds']} seed(s), on {b['device']}"
    )


def budget_note(board: Board) -> str:
    """The note under a board that has entries below the reference budget; empty otherwise."""
    rows = [r for r in board.rows if r.below_budget]
    if not rows:
        return ""
    rule = " or ".join(f"{n} epochs at the {p} preset" for p, n in REFERENCE_EPOCHS.items())
    listed = "; ".join(f"{r.name}: {budget_text(r.entry)}" for r in rows)
    return (
        f"{BELOW_BUDGET} Trained below the reference budget ({rule}): {listed}. Such runs have not converged; "
        "they show that the pipeline works, not how the method generalizes."
    )


def _name_mark(row: Row) -> str:
    return BELOW_BUDGET if row.below_budget else ""


def classes_sentence(board: Board) -> str:
    """Which classes the board's values average, and why any is left out."""
    text = board.balance.describe()
    return f"{text[:1].upper()}{text[1:]}."


def restated_note(board: Board) -> str:
    return (
        f"{RESTATED} Restated over these classes from the entry's own per-class means: the entry was scored when "
        "each split averaged its own non-empty classes (the paper's rule), and it holds neither per-seed class "
        "values nor per-agent values, so such a value is shown without its seed spread (±) and without a "
        "bootstrap interval; re-scoring the predictions (longcomp evaluate) gives both."
    )


def class_rows(board: Board) -> list[tuple[str, list[tuple[str, bool]], str]]:
    """Per test split: its title, (count text, in the values?) per difficulty class, and the no-class share."""
    rows = []
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        counts = board.balance.counts[split]
        classes = board.balance.classes[split]
        none, scored = board.no_class[split]
        rows.append(
            (
                f"{SPLIT_TITLES[split]} ({split})",
                [(f"{counts[c]:,}", c in classes) for c in DIFFICULTY_CLASSES],
                f"{none:,} ({fmt_share(none, scored)} of {scored:,})",
            )
        )
    return rows


def _is_base(row: Row, split: str) -> bool:
    return split == SEEN_SPLIT and row.rel_seen is None


def _best(rows: Sequence[Row], get: Callable[[Row], float | None]) -> float | None:
    values = [v for v in (get(r) for r in rows) if v is not None]
    return min(values) if values else None


def _seed_text(entry: Mapping[str, Any]) -> str:
    seeds = [s["seed"] for s in entry["seeds"]["per_seed"]]
    known = [str(s) for s in seeds if s is not None]
    return f"{len(seeds)}" + (f" ({', '.join(known)})" if known else "")


def _validation_text(entry: Mapping[str, Any]) -> str:
    score = entry["validation_score"]
    if score is None:
        return MISSING
    return f"{score['value']:.3f} ({METRIC_LABELS.get(score['metric'], score['metric'])}, {score['split']})"


def _reference_note(board: Board) -> str:
    if board.reference is None:
        return (
            "Numbers in parentheses: relative change from each method's own Seen value (no reference entry)."
        )
    return (
        f"Numbers in parentheses: relative change from {board.reference.name}'s Seen value, as in the paper's "
        "Table I."
    )


# ------------------------------------------------------------------------------------------------
# Markdown
# ------------------------------------------------------------------------------------------------


def _md_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("*", "\\*").replace("_", "\\_")


def _md_code(text: str) -> str:
    """Inline code that survives backticks in ``text``."""
    longest = max((len(m) for m in re.findall(r"`+", text)), default=0)
    fence = "`" * (longest + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def _md_cell(row: Row, split: str, metric: str, best: float | None) -> str:
    value, std = row.value(split, metric), row.std(split, metric)
    text = fmt_value(value) + _mark(row.restated[split]) + ("" if std is None else f" ± {fmt_value(std)}")
    text += " " + fmt_rel(row.relative(split, metric), _is_base(row, split))
    return f"**{text}**" if value is not None and value == best else text


def board_markdown(board: Board) -> list[str]:
    """The board's section of ``README.md``."""
    gap_head = f"Gap vs {board.reference.name}" if board.reference is not None else "Gap"
    header = ["Method"]
    header += [
        f"{SPLIT_TITLES[s]} {METRIC_LABELS[m]}" for s in (SEEN_SPLIT, UNSEEN_SPLIT) for m in TABLE_METRICS
    ]
    header += [gap_head, "Own gap [95% CI]", "Seeds", "Params", "Ext. data"]
    bests = {
        (s, m): _best(board.rows, lambda r, s=s, m=m: r.value(s, m))
        for s in (SEEN_SPLIT, UNSEEN_SPLIT)
        for m in TABLE_METRICS
    }
    lines = [f"## {board.title}", ""]
    lines.append(
        f"Manifest v{board.manifest_version}, sha256 `{board.manifest_sha256}`. {_reference_note(board)} "
        "Lower is better; bold is the best of a column."
    )
    if board.reference is not None:
        ref = board.reference
        ci = fmt_interval(ref.own_gap_ci)
        lines.append("")
        lines.append(
            f"Generalization gap of the setting ({ref.name}, Unseen vs Seen): **{fmt_pct(ref.own_gap)}"
            f"{_mark(ref.any_restated)}**" + (f" {ci}" if ci else "")
        )
    lines.append("")
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|")
    for row in board.rows:
        e = row.entry
        own = own_gap_text(row)
        cells = [_md_escape(row.name) + _name_mark(row)]
        cells += [
            _md_cell(row, s, m, bests[(s, m)]) for s in (SEEN_SPLIT, UNSEEN_SPLIT) for m in TABLE_METRICS
        ]
        cells += [
            fmt_pct(row.gap_vs_reference),
            own,
            _seed_text(e),
            fmt_params(e["num_parameters"]),
            "yes" if e["external_data"] else "no",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if board.any_restated:
        lines += ["", _md_escape(restated_note(board))]
    if budget_note(board):
        lines += ["", _md_escape(budget_note(board))]
    lines.append("")
    lines.append(
        f"Difficulty classes. {_md_escape(classes_sentence(board))} Scored agents per class (bold: in the "
        "balanced values) and agents of no class (no 6 s Kalman value; scored, never balanced):"
    )
    lines.append("")
    lines.append("| Split | " + " | ".join(DIFFICULTY_CLASSES) + f" | {NO_CLASS} (no 6 s value) |")
    lines.append("|:---|" + "---:|" * (len(DIFFICULTY_CLASSES) + 1))
    for title, counts, none in class_rows(board):
        cells = [f"**{n}**" if entered else n for n, entered in counts]
        lines.append(f"| {_md_escape(title)} | " + " | ".join(cells) + f" | {none} |")
    lines.append("")
    lines.append("Entries:")
    lines.append("")
    for row in board.rows:
        e = row.entry
        links = [
            f"[{label}]({e[key]})" for key, label in (("code_url", "code"), ("paper_url", "paper")) if e[key]
        ]
        extra = f"; {', '.join(links)}" if links else ""
        notes = f" {_md_escape(e['notes'])}" if e["notes"] else ""
        lines.append(
            f"- **{_md_escape(row.name)}** ({_md_code(row.method)}, package {e['package_version']}; validation "
            f"{_validation_text(e)}{extra}).{notes} Command:"
        )
        lines.append("")
        lines.extend(f"  {line}" if line else "" for line in _md_fence(e["command"]))
        lines.append("")
    return lines


def _md_fence(text: str) -> list[str]:
    """A fenced code block that survives backtick runs in ``text``."""
    longest = max((len(m) for m in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return [fence + "bash", *text.splitlines(), fence]


def values_sentence(min_class_agents: int, rule: str = DEFAULT_BALANCE_RULE) -> str:
    """What the numbers of every board are."""
    over = (
        f"over the classes that hold at least {min_class_agents} scored agents in both test splits, the same "
        "classes on both sides"
        if rule == DEFAULT_BALANCE_RULE
        else "over each test split's own non-empty classes (the paper's rule: Seen and Unseen may average "
        "different classes)"
    )
    return (
        f"Values are difficulty-balanced means (metres): the mean of the Kalman difficulty classes' means, {over} "
        "(each board lists its classes, their counts and the share of agents of no class); averaged over "
        "training seeds (± their standard deviation). The own gap's interval is a 95% bootstrap interval over "
        "test agents."
    )


def render_markdown(
    boards: Sequence[Board], min_class_agents: int = MIN_CLASS_AGENTS, rule: str = DEFAULT_BALANCE_RULE
) -> str:
    """The whole ``README.md``."""
    lines = [
        "# Leaderboard",
        "",
        "Long-tail compositional zero-shot trajectory prediction: each method is trained on a setting's train "
        "split and scored on its in-distribution test split (**Seen**, `test_seen`) and on its held-out "
        "compositions (**Unseen**, `test_unseen`). " + values_sentence(min_class_agents, rule),
        "",
        "This file and `index.html` (sortable tables, the gap plot and per-composition heatmaps) are generated "
        "by `longcomp leaderboard render` from the JSON entries beside them; `longcomp leaderboard validate` "
        "checks the entries. How to submit: `docs/leaderboard.md`.",
        "",
    ]
    if not boards:
        lines += ["No entries yet.", ""]
    for board in boards:
        lines += board_markdown(board)
    return "\n".join(lines).rstrip("\n") + "\n"


# ------------------------------------------------------------------------------------------------
# HTML
# ------------------------------------------------------------------------------------------------


def _num_attr(value: float | None) -> str:
    return "" if value is None else repr(float(value))


def _html_mark(restated: bool) -> str:
    if not restated:
        return ""
    title = "restated over the board's classes from the entry's per-class means (no seed spread, no interval)"
    return f'<sup class="restated" title="{escape(title)}">{RESTATED}</sup>'


def classes_html(board: Board) -> str:
    """The board's difficulty classes: which entered and why, their counts, and the no-class share."""
    head = "".join(f"<th>{escape(c)}</th>" for c in DIFFICULTY_CLASSES)
    body = []
    for title, counts, none in class_rows(board):
        cells = "".join(
            f'<td class="in">{n}</td>' if entered else f'<td class="out">{n}</td>' for n, entered in counts
        )
        body.append(f'<tr><th scope="row">{escape(title)}</th>{cells}<td>{escape(none)}</td></tr>')
    return (
        f'<p class="classes">{escape(classes_sentence(board))}</p>'
        f'<table class="lb classes" id="cls-{board.key}"><caption>Scored agents per difficulty class (highlighted: '
        "in the balanced values) and agents of no class (no 6 s Kalman value; scored, never balanced)</caption>"
        f"<thead><tr><th>Split</th>{head}<th>{escape(NO_CLASS)} (no 6 s value)</th></tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table>"
    )


@dataclass(frozen=True)
class Column:
    """One sortable column: its key (for ``#sort=``), header, type and cell renderer."""

    key: str
    header: str
    kind: str  # "num" or "text"
    cell: Callable[[Row], tuple[str, str, bool]]  # row -> (sort value, inner HTML, best?)


def _metric_column(board: Board, split: str, metric: str) -> Column:
    best = _best(board.rows, lambda r: r.value(split, metric))

    def cell(row: Row) -> tuple[str, str, bool]:
        value, std = row.value(split, metric), row.std(split, metric)
        inner = f'<span class="v">{fmt_value(value)}</span>{_html_mark(row.restated[split])}<br>'
        if std is not None:
            inner += f'<span class="sd">± {fmt_value(std)}</span> '
        inner += f'<span class="rel">{fmt_rel(row.relative(split, metric), _is_base(row, split))}</span>'
        return _num_attr(value), inner, value is not None and value == best

    return Column(
        f"{split.removeprefix('test_')}_{metric}",
        f"{SPLIT_TITLES[split]}\n{METRIC_LABELS[metric]}",
        "num",
        cell,
    )


def main_columns(board: Board) -> list[Column]:
    """Columns of the Table I layout table."""

    def method(row: Row) -> tuple[str, str, bool]:
        ref = ' <span class="tag">reference</span>' if row.is_reference else ""
        if row.below_budget:
            ref += (
                f' <span class="tag budget" title="{escape(budget_text(row.entry))}">{BELOW_BUDGET} below the '
                "reference budget</span>"
            )
        return row.name, f"{escape(row.name)}{ref}<br><code>{escape(row.method)}</code>", False

    def gap_ref(row: Row) -> tuple[str, str, bool]:
        return _num_attr(row.gap_vs_reference), fmt_pct(row.gap_vs_reference), False

    def own_gap(row: Row) -> tuple[str, str, bool]:
        ci = fmt_interval(row.own_gap_ci)
        inner = f'<span class="v">{fmt_pct(row.own_gap)}</span>{_html_mark(row.any_restated)}' + (
            f'<br><span class="ci">{ci}</span>' if ci else ""
        )
        return _num_attr(row.own_gap), inner, False

    gap_head = f"Gap vs\n{board.reference.name} Seen" if board.reference is not None else "Gap"
    return [
        Column("method", "Method", "text", method),
        *[_metric_column(board, s, m) for s in (SEEN_SPLIT, UNSEEN_SPLIT) for m in TABLE_METRICS],
        Column("gap_vs_reference", gap_head, "num", gap_ref),
        Column("own_gap", "Own gap\n[95% CI]", "num", own_gap),
    ]


def detail_columns() -> list[Column]:
    """Seeds, parameters, validation score and the external-data flag."""

    def seeds(row: Row) -> tuple[str, str, bool]:
        return str(row.entry["seeds"]["n"]), str(row.entry["seeds"]["n"]), False

    def params(row: Row) -> tuple[str, str, bool]:
        n = row.entry["num_parameters"]
        return ("" if n is None else str(n)), fmt_params(n), False

    def validation(row: Row) -> tuple[str, str, bool]:
        score = row.entry["validation_score"]
        return (
            ("", MISSING, False)
            if score is None
            else (_num_attr(score["value"]), fmt_value(score["value"]), False)
        )

    def external(row: Row) -> tuple[str, str, bool]:
        flag = "yes" if row.entry["external_data"] else "no"
        return flag, flag, False

    return [
        Column("seeds", "Seeds", "num", seeds),
        Column("num_parameters", "Params", "num", params),
        Column("validation_score", "Validation\nscore", "num", validation),
        Column("external_data", "External\ndata", "text", external),
    ]


def _group_column(board: Board, split: str, group: str, name: str, metric: str, header: str) -> Column:
    def get(row: Row) -> float | None:
        stats = row.entry["metrics"][split][group].get(name)
        return None if stats is None else stats[metric]

    best = _best(board.rows, get)

    def cell(row: Row) -> tuple[str, str, bool]:
        value = get(row)
        return _num_attr(value), fmt_value(value), value is not None and value == best

    return Column(_slug(f"{split}-{group}-{name}-{metric}").lower(), header, "num", cell)


def breakdown_columns(board: Board) -> list[Column]:
    """Unseen Brier-minFDE6 per difficulty class and object type, the miss rates, and the entry details."""
    types: set[str] = set()
    for row in board.rows:
        types.update(row.entry["metrics"][UNSEEN_SPLIT]["by_object_type"])
    ordered_types = sorted(
        types, key=lambda t: (TYPE_ORDER.index(t) if t in TYPE_ORDER else len(TYPE_ORDER), t)
    )

    def method(row: Row) -> tuple[str, str, bool]:
        return row.name, escape(row.name), False

    columns = [Column("method", "Method", "text", method)]
    counts, classes = board.balance.counts[UNSEEN_SPLIT], board.balance.classes[UNSEEN_SPLIT]
    columns += [
        _group_column(
            board,
            UNSEEN_SPLIT,
            "by_difficulty",
            c,
            HEATMAP_METRIC,
            f"{c}\nn {counts[c]:,}" + ("" if c in classes else " · left out"),
        )
        for c in DIFFICULTY_CLASSES
    ]
    columns += [
        _group_column(board, UNSEEN_SPLIT, "by_object_type", t, HEATMAP_METRIC, t.lower())
        for t in ordered_types
    ]
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        get_split = split

        def miss(row: Row, s: str = get_split) -> tuple[str, str, bool]:
            value = row.value(s, "miss_rate")
            return _num_attr(value), fmt_value(value), False

        columns.append(
            Column(f"{split.removeprefix('test_')}_miss_rate", f"{SPLIT_TITLES[split]}\nMR@2m", "num", miss)
        )
    return columns + detail_columns()


def _header_html(text: str) -> str:
    """A header whose line breaks (``\\n``) become ``<br>``."""
    return "<br>".join(escape(line) for line in text.split("\n"))


def table_html(table_id: str, columns: Sequence[Column], rows: Sequence[Row], caption: str) -> str:
    """A sortable ``<table>``: each cell carries its sort value in ``data-sort``."""
    head = "".join(
        f'<th scope="col" data-key="{escape(c.key)}" data-type="{c.kind}" tabindex="0">{_header_html(c.header)}</th>'
        for c in columns
    )
    body = []
    for row in rows:
        cells = []
        for c in columns:
            sort, inner, best = c.cell(row)
            cls = ' class="best"' if best else ""
            cells.append(f'<td data-key="{escape(c.key)}" data-sort="{escape(sort)}"{cls}>{inner}</td>')
        body.append(f'<tr data-method="{escape(row.method)}">{"".join(cells)}</tr>')
    return (
        f'<div class="scroll"><table class="lb sortable" id="{escape(table_id)}"><caption>{escape(caption)}</caption>'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def gap_points(board: Board) -> list[GapPoint]:
    """The gap plot's rows, in table order."""
    points = []
    for row in board.rows:
        ci = row.own_gap_ci
        seeds = row.seed_gaps()
        points.append(
            GapPoint(
                label=row.name + _mark(row.any_restated),
                gap=row.own_gap,
                ci=None if ci is None or None in ci else (ci[0], ci[1]),
                seeds=seeds if len(seeds) > 1 else (),
                vs_reference=None if row.is_reference or board.reference is None else row.gap_vs_reference,
            )
        )
    return points


def composition_cells(entry: Mapping[str, Any], metric: str = HEATMAP_METRIC) -> dict[tuple[str, str], Cell]:
    """``(c_e, c_s)`` -> cell over both test splits of an entry (Unseen wins where a pair is in both)."""
    cells: dict[tuple[str, str], Cell] = {}
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        for key, stats in entry["metrics"][split]["by_composition"].items():
            cells[split_composition(key)] = Cell(stats[metric], int(stats["n"]), split == UNSEEN_SPLIT)
    return cells


def heatmaps_html(board: Board) -> str:
    """A method selector and one heatmap per method, sharing axes (each with its own colour scale)."""
    cells = {row.method: composition_cells(row.entry) for row in board.rows}
    keys = sorted({k for c in cells.values() for k in c})
    values = [c.value for per in cells.values() for c in per.values() if c.value is not None]
    if not keys or not values:
        return '<p class="empty">No per-composition results.</p>'
    panels = heatmap_panels(keys)
    label = METRIC_LABELS[HEATMAP_METRIC]
    select_id = f"hm-{board.key}"
    options = "".join(
        f'<option value="{escape(row.method)}"{" selected" if i == 0 else ""}>{escape(row.name)}</option>'
        for i, row in enumerate(board.rows)
    )
    maps = []
    for i, row in enumerate(board.rows):
        # One colour scale per method: a shared one would be spent on the weakest method's range and
        # flatten the compositions of the others; the tooltips and the legend hold the numbers.
        own = [c.value for c in cells[row.method].values() if c.value is not None]
        svg = composition_heatmap_svg(
            cells[row.method],
            panels,
            value_range=(min(own), max(own)) if own else (0.0, 1.0),
            metric_label=label,
            title=f"{row.name}: {label} per composition, {board.title}",
        )
        hidden = "" if i == 0 else " hidden"
        maps.append(f'<div class="hm" data-method="{escape(row.method)}"{hidden}>{svg}</div>')
    return (
        f'<label class="hm-pick">Method <select class="hm-select" id="{select_id}" data-target="{select_id}-maps">'
        f"{options}</select></label>"
        f'<div class="hm-maps" id="{select_id}-maps">{"".join(maps)}</div>'
    )


def entries_html(board: Board) -> str:
    items = []
    for row in board.rows:
        e = row.entry
        links = "".join(
            f' <a href="{escape(e[key])}" rel="noopener noreferrer">{label}</a>'
            for key, label in (("code_url", "code"), ("paper_url", "paper"))
            if e[key]
        )
        notes = f'<p class="notes">{escape(e["notes"])}</p>' if e["notes"] else ""
        items.append(
            f"<li><b>{escape(row.name)}</b> <code>{escape(row.method)}</code> · package {escape(e['package_version'])} "
            f"· seeds {escape(_seed_text(e))} · parameters {fmt_params(e['num_parameters'])} · validation "
            f"{escape(_validation_text(e))} · external data {'yes' if e['external_data'] else 'no'}{links}{notes}"
            f"<pre><code>{escape(e['command'])}</code></pre></li>"
        )
    return f'<ul class="entries">{"".join(items)}</ul>'


def board_html(board: Board) -> str:
    """The board's ``<section>``."""
    ref_line = ""
    if board.reference is not None:
        ref = board.reference
        ref_line = (
            f'<p class="gap">Generalization gap of the setting ({escape(ref.name)}, Unseen vs Seen): '
            f"<b>{fmt_pct(ref.own_gap)}{_html_mark(ref.any_restated)}</b> {escape(fmt_interval(ref.own_gap_ci))}</p>"
        )
    note = f'<p class="note restated-note">{escape(restated_note(board))}</p>' if board.any_restated else ""
    if budget_note(board):
        note += f'<p class="note budget-note">{escape(budget_note(board))}</p>'
    gap_svg = gap_plot_svg(
        gap_points(board),
        title=f"Generalization gap per method, {board.title}",
        reference=None if board.reference is None else board.reference.name,
    )
    return (
        f'<section id="sec-{board.key}" class="board"><h2>{escape(board.title)}</h2>'
        f'<p class="meta">manifest v{escape(board.manifest_version)} · sha256 <code>{escape(board.manifest_sha256)}'
        f"</code> · {len(board.rows)} entries</p>"
        f'<p class="note">{escape(_reference_note(board))} Lower is better; the best value of a column is '
        "highlighted. Click a column header to sort.</p>"
        f"{ref_line}"
        + table_html(
            f"tbl-{board.key}",
            main_columns(board),
            board.rows,
            "Seen vs Unseen, difficulty-balanced over the same classes (paper Table I layout)",
        )
        + note
        + classes_html(board)
        + "<h3>Breakdown and details</h3>"
        + table_html(
            f"brk-{board.key}",
            breakdown_columns(board),
            board.rows,
            f"Unseen {METRIC_LABELS[HEATMAP_METRIC]} per Kalman difficulty class and per object type; "
            "miss rates (MR@2m) of both test splits; seeds, parameters, validation score "
            "(see Entries) and external data",
        )
        + f'<div class="figs"><figure><figcaption>Generalization gap per method</figcaption>{gap_svg}</figure>'
        + f"<figure><figcaption>{METRIC_LABELS[HEATMAP_METRIC]} per composition (ego × social context)"
        + f"</figcaption>{heatmaps_html(board)}</figure></div>"
        + f"<details><summary>Entries and commands</summary>{entries_html(board)}</details></section>"
    )


STYLE: Final = """
:root{--fg:#1d2430;--muted:#5b6472;--line:#dfe3ea;--head:#eef1f6;--best:#e3f4e8;--accent:#2c728e}
*{box-sizing:border-box}
body{margin:0;font:14px/1.45 system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;color:var(--fg);background:#fff}
header{padding:20px 20px 8px;border-bottom:1px solid var(--line)}
header h1{margin:0 0 6px;font-size:24px}
header p{margin:4px 0;color:var(--muted);max-width:980px}
nav{padding:8px 20px;border-bottom:1px solid var(--line);background:#fafbfc}
nav a{margin-right:16px;color:var(--accent);text-decoration:none}
main{padding:8px 20px 32px}
section.board{margin:24px 0 40px}
h2{font-size:20px;margin:0 0 4px}
h3{font-size:16px;margin:22px 0 6px}
p.meta,p.note{color:var(--muted);margin:2px 0}
p.gap{margin:8px 0}
code{font:12px/1.3 ui-monospace,SFMono-Regular,Menlo,Consolas,monospace}
table.lb{border-collapse:collapse;margin:10px 0;font-variant-numeric:tabular-nums}
table.lb caption{text-align:left;color:var(--muted);padding:4px 0;font-size:13px}
table.lb{font-size:13px}
table.lb th,table.lb td{border-bottom:1px solid var(--line);padding:5px 7px;text-align:right;white-space:nowrap}
table.lb th:first-child,table.lb td:first-child{text-align:left}
table.lb thead th{background:var(--head);position:sticky;top:0;cursor:pointer;user-select:none;font-weight:600}
table.lb thead th:hover{background:#e2e7ef}
table.lb thead th::after{content:" \\2195";color:#a0a8b5;font-size:11px}
table.lb thead th[aria-sort=ascending]::after{content:" \\25B2";color:var(--fg)}
table.lb thead th[aria-sort=descending]::after{content:" \\25BC";color:var(--fg)}
table.lb tbody tr:nth-child(even){background:#fafbfc}
table.lb td.best{background:var(--best);font-weight:600}
table.lb td code{color:var(--muted)}
span.rel,span.sd,span.ci{color:var(--muted);font-size:11px}
sup.restated{color:#b35900;font-weight:600;margin-left:1px}
p.classes{margin:8px 0 2px}
table.lb.classes td.in{background:var(--best);font-weight:600}
table.lb.classes td.out{color:var(--muted)}
table.lb.classes thead th{cursor:default}
table.lb.classes thead th::after{content:none}
div.scroll{overflow-x:auto;max-width:100%}
table.lb thead th{vertical-align:bottom;line-height:1.25}
span.tag{font-size:11px;background:var(--accent);color:#fff;border-radius:3px;padding:0 4px;margin-left:4px}
.figs{display:flex;flex-wrap:wrap;gap:28px;align-items:flex-start;margin-top:18px}
figure{margin:0}
figcaption{font-weight:600;margin-bottom:6px}
label.hm-pick{display:block;margin-bottom:6px;color:var(--muted)}
select{font:inherit;padding:2px 4px}
[hidden]{display:none!important}
details{margin-top:18px}
summary{cursor:pointer;color:var(--accent)}
ul.entries{padding-left:18px}
ul.entries li{margin:10px 0}
ul.entries pre{background:#f5f6f8;border:1px solid var(--line);padding:8px;overflow-x:auto;margin:4px 0;white-space:pre-wrap}
p.notes{margin:2px 0;color:var(--muted)}
footer{padding:16px 20px;color:var(--muted);border-top:1px solid var(--line);font-size:12px}
"""

SCRIPT: Final = """
(function () {
  "use strict";
  function sortValue(cell, kind) {
    var raw = cell ? cell.getAttribute("data-sort") : null;
    if (kind === "num") {
      if (raw === null || raw === "") { return null; }
      var v = parseFloat(raw);
      return isNaN(v) ? null : v;
    }
    return (raw === null ? cell.textContent : raw).toLowerCase();
  }
  function columnIndex(table, key) {
    var cells = table.tHead.rows[0].cells;
    for (var i = 0; i < cells.length; i++) {
      if (cells[i].getAttribute("data-key") === key) { return i; }
    }
    return -1;
  }
  function sortTable(table, index, direction) {
    var headers = table.tHead.rows[0].cells;
    var kind = headers[index].getAttribute("data-type") || "text";
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    var order = rows.map(function (row, i) { return [sortValue(row.cells[index], kind), i, row]; });
    order.sort(function (a, b) {
      // Undefined values sink to the bottom whichever the direction.
      if (a[0] === null || b[0] === null) {
        if (a[0] === b[0]) { return a[1] - b[1]; }
        return a[0] === null ? 1 : -1;
      }
      var c = a[0] < b[0] ? -1 : (a[0] > b[0] ? 1 : 0);
      if (direction === "desc") { c = -c; }
      return c !== 0 ? c : a[1] - b[1];
    });
    order.forEach(function (item) { body.appendChild(item[2]); });
    for (var i = 0; i < headers.length; i++) { headers[i].removeAttribute("aria-sort"); }
    headers[index].setAttribute("aria-sort", direction === "desc" ? "descending" : "ascending");
    table.setAttribute("data-sorted", headers[index].getAttribute("data-key") + ":" + direction);
  }
  function onHeader(table, th) {
    var index = Array.prototype.indexOf.call(th.parentNode.cells, th);
    var next = th.getAttribute("aria-sort") === "ascending" ? "desc" : "asc";
    sortTable(table, index, next);
  }
  var tables = document.querySelectorAll("table.sortable");
  Array.prototype.forEach.call(tables, function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th) {
      th.addEventListener("click", function () { onHeader(table, th); });
      th.addEventListener("keydown", function (ev) {
        if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); onHeader(table, th); }
      });
    });
  });
  // #sort=<table id>:<column key>:<asc|desc>[&sort=...] sorts on load (links, and headless tests).
  var hash = decodeURIComponent(window.location.hash.replace(/^#/, ""));
  hash.split("&").forEach(function (part) {
    var m = /^sort=([^:]+):([^:]+):(asc|desc)$/.exec(part);
    if (!m) { return; }
    var table = document.getElementById(m[1]);
    if (!table || !table.tHead) { return; }
    var index = columnIndex(table, m[2]);
    if (index >= 0) { sortTable(table, index, m[3]); }
  });
  Array.prototype.forEach.call(document.querySelectorAll("select.hm-select"), function (select) {
    var maps = document.getElementById(select.getAttribute("data-target"));
    function show() {
      Array.prototype.forEach.call(maps.querySelectorAll("div.hm"), function (div) {
        div.hidden = div.getAttribute("data-method") !== select.value;
      });
    }
    select.addEventListener("change", show);
    show();
  });
  document.body.setAttribute("data-ready", "1");
})();
"""


def render_html(
    boards: Sequence[Board], min_class_agents: int = MIN_CLASS_AGENTS, rule: str = DEFAULT_BALANCE_RULE
) -> str:
    """The whole ``index.html``: self-contained, no external resource."""
    nav = "".join(f'<a href="#sec-{b.key}">{escape(b.title)}</a>' for b in boards)
    sections = "".join(board_html(b) for b in boards) or '<p class="empty">No entries yet.</p>'
    n_entries = sum(len(b.rows) for b in boards)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        # Nothing is fetched: the page holds its styles, scripts and figures.
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; "
        "script-src 'unsafe-inline'; img-src data:\">"
        "<title>longcomp_bench leaderboard</title>"
        f"<style>{STYLE}</style></head>"
        '<body data-ready="0"><header><h1>longcomp_bench leaderboard</h1>'
        "<p>Long-tail compositional zero-shot trajectory prediction. <b>Seen</b>: in-distribution test split "
        "(<code>test_seen</code>); <b>Unseen</b>: held-out context compositions (<code>test_unseen</code>). "
        f"{escape(values_sentence(min_class_agents, rule))}</p></header>"
        f"<nav>{nav}</nav><main>{sections}</main>"
        f"<footer>Generated by <code>longcomp leaderboard render</code> (longcomp_bench {escape(__version__)}) "
        f"from {n_entries} entries. Lower is better for every metric.</footer>"
        f"<script>{SCRIPT}</script></body></html>\n"
    )


# ------------------------------------------------------------------------------------------------
# Entry point
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderOutput:
    """Files written by ``render_leaderboard``."""

    readme: Path
    html: Path
    n_entries: int
    n_boards: int


def render_leaderboard(
    leaderboard_dir: str | os.PathLike[str] | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    reference: str | None = DEFAULT_REFERENCE,
    min_class_agents: int = MIN_CLASS_AGENTS,
    rule: str = DEFAULT_BALANCE_RULE,
) -> RenderOutput:
    """Read every entry of a leaderboard folder and write ``README.md`` and ``index.html``.

    Args:
        leaderboard_dir: the entries' folder (default: the shipped leaderboard).
        out_dir: where to write (default: ``leaderboard_dir``).
        reference: the method of the relative changes (default ``mtr``); None: each method's own Seen.
        min_class_agents: scored agents a difficulty class needs in both test splits to enter a
            board's values (``EvalConfig.min_class_agents``).
        rule: ``common`` (default) or ``paper`` (``EvalConfig.balanced_classes``).

    Returns:
        The paths written and the counts.

    Raises:
        EntryError: an entry fails the schema or its consistency checks (the message names the file).
    """
    root = Path(leaderboard_dir) if leaderboard_dir is not None else resources.leaderboard_dir()
    if not root.is_dir():
        raise EntryError(f"leaderboard folder {root} does not exist")
    entries = []
    for path, entry in read_entries(root):
        problems = consistency_errors(entry)
        if problems:
            raise EntryError(f"{path}: {'; '.join(problems)} (run `longcomp leaderboard validate`)")
        entries.append(entry)
    boards = build_boards(entries, reference, min_class_agents=min_class_agents, rule=rule)
    out = Path(out_dir) if out_dir is not None else root
    out.mkdir(parents=True, exist_ok=True)
    readme, html = out / README_FILE, out / HTML_FILE
    write_text(readme, render_markdown(boards, min_class_agents, rule))
    write_text(html, render_html(boards, min_class_agents, rule))
    return RenderOutput(readme, html, len(entries), len(boards))
