"""Evaluation results: per split, Seen vs Unseen comparison, JSON round trip and readable tables."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import (
    GAP_METRICS,
    METRIC_LABELS,
    METRIC_NAMES,
    RESULT_FORMAT_VERSION,
    SEEN_SPLIT,
    UNSEEN_SPLIT,
)
from longcomp_bench.evaluation.stratify import (
    DEFAULT_BALANCE_RULE,
    DIFFICULTY_CLASSES,
    MIN_CLASS_AGENTS,
    NO_CLASS,
    ClassBalance,
    GroupStats,
    WorstGroup,
    balanced_means,
    choose_headline_classes,
    class_counts,
    non_empty_classes,
    smallest_counts,
)
from longcomp_bench.io.atomic import atomic_write_text

TABLE_COMPOSITIONS: Final = 10  # compositions listed in ``table()``, the largest first


def _num(value: float | None) -> float | None:
    """JSON has no NaN: undefined values are written as null."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return None
    return float(value)


def _from_num(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _stats_to_dict(stats: GroupStats) -> dict[str, Any]:
    return {"n": stats.n, "n_excluded": stats.n_excluded, **{m: _num(stats.means[m]) for m in METRIC_NAMES}}


def _stats_from_dict(data: Mapping[str, Any]) -> GroupStats:
    return GroupStats(
        n=int(data["n"]),
        means={m: _from_num(data.get(m)) for m in METRIC_NAMES},
        n_excluded=int(data.get("n_excluded", 0)),
    )


@dataclass(frozen=True)
class SplitResult:
    """Scores of one split.

    Attributes:
        split: split name.
        n_agents: agents of the split.
        n_scored: agents scored (submitted, with a valid future step).
        n_excluded: submitted agents without a valid future step (excluded, counted).
        n_missing: agents not submitted (0 unless partial scoring was allowed).
        headline: metric -> difficulty-balanced mean (the headline numbers) over ``headline_classes``;
            NaN when no class qualifies.
        ci: metric -> (low, high) bootstrap interval of the headline, or None without bootstrap.
        overall: micro means over all scored agents.
        by_difficulty: ``easy`` / ``medium`` / ``hard`` / ``none`` -> stats.
        by_object_type: object type -> stats.
        by_composition: ``"c_e|c_s"`` -> stats.
        worst_group: metric -> worst composition (at least ``min_group_size`` agents), or None.
        headline_classes: the difficulty classes ``headline`` averages (``ClassBalance``); None in
            a result written before the classes were recorded (there: the split's non-empty classes).
    """

    split: str
    n_agents: int
    n_scored: int
    n_excluded: int
    n_missing: int
    headline: dict[str, float]
    ci: dict[str, tuple[float, float]] | None
    overall: GroupStats
    by_difficulty: dict[str, GroupStats]
    by_object_type: dict[str, GroupStats]
    by_composition: dict[str, GroupStats]
    worst_group: dict[str, WorstGroup | None]
    headline_classes: tuple[str, ...] | None = None

    @property
    def averaged_classes(self) -> tuple[str, ...]:
        """The classes ``headline`` averages (the non-empty ones for a result that did not record them)."""
        return (
            self.headline_classes
            if self.headline_classes is not None
            else non_empty_classes(self.by_difficulty)
        )

    @property
    def no_class_share(self) -> float:
        """Fraction of the scored agents of no difficulty class (no 6 s Kalman value; never balanced)."""
        none = self.by_difficulty.get(NO_CLASS)
        return (none.n if none is not None else 0) / self.n_scored if self.n_scored else math.nan

    def to_dict(self) -> dict[str, Any]:
        """The split's results as JSON-ready values (NaN as null)."""
        return {
            "split": self.split,
            "n_agents": self.n_agents,
            "n_scored": self.n_scored,
            "n_excluded": self.n_excluded,
            "n_missing": self.n_missing,
            "headline": {m: _num(self.headline[m]) for m in METRIC_NAMES},
            "headline_classes": None if self.headline_classes is None else list(self.headline_classes),
            "ci": None
            if self.ci is None
            else {m: [_num(self.ci[m][0]), _num(self.ci[m][1])] for m in METRIC_NAMES},
            "overall": _stats_to_dict(self.overall),
            "by_difficulty": {k: _stats_to_dict(v) for k, v in self.by_difficulty.items()},
            "by_object_type": {k: _stats_to_dict(v) for k, v in self.by_object_type.items()},
            "by_composition": {k: _stats_to_dict(v) for k, v in self.by_composition.items()},
            "worst_group": {
                m: None if w is None else {"group": w.group, "value": _num(w.value), "n": w.n}
                for m, w in self.worst_group.items()
            },
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SplitResult:
        """Inverse of ``to_dict``."""
        ci = data.get("ci")
        classes = data.get("headline_classes")
        return cls(
            split=str(data["split"]),
            n_agents=int(data["n_agents"]),
            n_scored=int(data["n_scored"]),
            n_excluded=int(data["n_excluded"]),
            n_missing=int(data.get("n_missing", 0)),
            headline={m: _from_num(data["headline"].get(m)) for m in METRIC_NAMES},
            ci=None if ci is None else {m: (_from_num(ci[m][0]), _from_num(ci[m][1])) for m in METRIC_NAMES},
            overall=_stats_from_dict(data["overall"]),
            by_difficulty={k: _stats_from_dict(v) for k, v in data.get("by_difficulty", {}).items()},
            by_object_type={k: _stats_from_dict(v) for k, v in data.get("by_object_type", {}).items()},
            by_composition={k: _stats_from_dict(v) for k, v in data.get("by_composition", {}).items()},
            worst_group={
                m: None if w is None else WorstGroup(str(w["group"]), _from_num(w["value"]), int(w["n"]))
                for m, w in data.get("worst_group", {}).items()
            },
            headline_classes=None if classes is None else tuple(str(c) for c in classes),
        )


@dataclass(frozen=True)
class Comparison:
    """Seen vs Unseen in the paper's Table I layout.

    Relative change of a value = value / reference's Seen value - 1. The generalization gap is the
    mean relative change of the Unseen values over minADE, minFDE and Brier-minFDE.

    Attributes:
        reference: method name of the reference (the evaluated method itself when none was given).
        reference_seen: metric -> the reference's Seen headline value.
        relative_seen: metric -> relative change of this method's Seen value, or None without Seen.
        relative_unseen: metric -> relative change of this method's Unseen value, or None without Unseen.
        gap: the generalization gap (a fraction: 0.05 is 5 %), or None without Unseen.
        gap_ci: bootstrap interval of the gap, or None.
    """

    reference: str
    reference_seen: dict[str, float]
    relative_seen: dict[str, float] | None
    relative_unseen: dict[str, float] | None
    gap: float | None
    gap_ci: tuple[float, float] | None

    def to_dict(self) -> dict[str, Any]:
        """The comparison as JSON-ready values (NaN as null)."""

        def rel(d: dict[str, float] | None) -> dict[str, float | None] | None:
            return None if d is None else {m: _num(d[m]) for m in METRIC_NAMES}

        return {
            "reference": self.reference,
            "reference_seen": {m: _num(self.reference_seen[m]) for m in METRIC_NAMES},
            "relative_seen": rel(self.relative_seen),
            "relative_unseen": rel(self.relative_unseen),
            "gap": _num(self.gap),
            "gap_ci": None if self.gap_ci is None else [_num(self.gap_ci[0]), _num(self.gap_ci[1])],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Comparison:
        """Inverse of ``to_dict``."""

        def rel(d: Mapping[str, Any] | None) -> dict[str, float] | None:
            return None if d is None else {m: _from_num(d.get(m)) for m in METRIC_NAMES}

        gap_ci = data.get("gap_ci")
        return cls(
            reference=str(data["reference"]),
            reference_seen={m: _from_num(data["reference_seen"].get(m)) for m in METRIC_NAMES},
            relative_seen=rel(data.get("relative_seen")),
            relative_unseen=rel(data.get("relative_unseen")),
            gap=None if data.get("gap") is None else float(data["gap"]),
            gap_ci=None if gap_ci is None else (_from_num(gap_ci[0]), _from_num(gap_ci[1])),
        )


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def relative_change(values: Mapping[str, float], reference: Mapping[str, float]) -> dict[str, float]:
    """Metric -> value / reference - 1 (NaN where the reference is 0 or undefined)."""
    out = {}
    for m in METRIC_NAMES:
        ref = reference[m]
        out[m] = values[m] / ref - 1.0 if math.isfinite(ref) and ref != 0 else math.nan
    return out


def generalization_gap(relative_unseen: Mapping[str, float]) -> float:
    """Mean relative change over minADE, minFDE and Brier-minFDE (paper Table I)."""
    return math.fsum(relative_unseen[m] for m in GAP_METRICS) / len(GAP_METRICS)


@dataclass(frozen=True)
class EvalResult:
    """The result of ``evaluate``: one ``SplitResult`` per split, and Seen vs Unseen when available.

    Attributes:
        method: method name (from the submission meta unless given).
        dataset, setting: what was evaluated.
        manifest_sha256: hash of the manifest the ground truth came from.
        splits: split name -> result, in pipeline order.
        comparison: Table I comparison, or None when no Seen reference value exists.
        config: the evaluation configuration, as a dict.
        shadowed_split: set when the split evaluated claims a shipped frozen (dataset, setting,
            version) with another manifest (``splits.registry.shadow_record``): such a result is
            not a result on the frozen benchmark. None (and absent from the JSON) otherwise.
        class_balance: which difficulty classes the headlines average and why any was left out
            (``stratify.choose_headline_classes``); None (and absent from the JSON) in a result
            written before it was recorded.
    """

    method: str
    dataset: str
    setting: str
    manifest_sha256: str
    splits: dict[str, SplitResult]
    comparison: Comparison | None = None
    config: dict[str, Any] = field(default_factory=dict)
    shadowed_split: dict[str, str] | None = None
    class_balance: ClassBalance | None = None

    @property
    def headline(self) -> dict[str, float]:
        """Balanced values of the only split; ``ConfigError`` when there are several."""
        if len(self.splits) != 1:
            raise ConfigError(
                f"result has splits {list(self.splits)}; pick one: result.splits[name].headline"
            )
        return next(iter(self.splits.values())).headline

    def __getitem__(self, split: str) -> SplitResult:
        return self.splits[split]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (undefined values are None)."""
        out = {
            "format_version": RESULT_FORMAT_VERSION,
            "method": self.method,
            "dataset": self.dataset,
            "setting": self.setting,
            "manifest_sha256": self.manifest_sha256,
            "splits": {name: r.to_dict() for name, r in self.splits.items()},
            "comparison": None if self.comparison is None else self.comparison.to_dict(),
            "config": self.config,
        }
        if self.class_balance is not None:
            out["class_balance"] = self.class_balance.to_dict()
        if self.shadowed_split is not None:
            out["shadowed_split"] = dict(self.shadowed_split)
        return out

    def to_json(self, indent: int | None = 2) -> str:
        """The result as JSON text (keys in a fixed order)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``to_json()`` atomically; returns the path."""
        atomic_write_text(path, self.to_json() + "\n")
        return Path(path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvalResult:
        """Inverse of ``to_dict``; ``ConfigError`` for another ``format_version``."""
        if data.get("format_version") != RESULT_FORMAT_VERSION:
            raise ConfigError(
                f"result format_version {data.get('format_version')} is not {RESULT_FORMAT_VERSION}"
            )
        comparison = data.get("comparison")
        return cls(
            method=str(data["method"]),
            dataset=str(data["dataset"]),
            setting=str(data["setting"]),
            manifest_sha256=str(data["manifest_sha256"]),
            splits={k: SplitResult.from_dict(v) for k, v in data["splits"].items()},
            comparison=None if comparison is None else Comparison.from_dict(comparison),
            config=dict(data.get("config", {})),
            shadowed_split=dict(data["shadowed_split"]) if data.get("shadowed_split") else None,
            class_balance=ClassBalance.from_dict(data["class_balance"])
            if data.get("class_balance")
            else None,
        )

    @classmethod
    def from_json(cls, text: str) -> EvalResult:
        """Inverse of ``to_json``."""
        return cls.from_dict(json.loads(text))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EvalResult:
        """Read a result written by ``save`` (e.g. a reference method's results.json)."""
        try:
            return cls.from_json(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError(f"{path}: not a readable evaluation result ({exc})") from exc

    def rebalanced(self, balance: ClassBalance, labels: Mapping[str, str] | None = None) -> EvalResult:
        """This result with each split's headline averaged over the classes ``balance`` chose for it.

        For a table that sets several results side by side (methods of one setting): choose the
        classes once over all their splits (``choose_headline_classes`` over each split's
        ``class_counts(by_difficulty)``), then rebalance every result with that choice. A split
        whose headline already averaged those classes keeps its values and interval; another
        gets its headline recomputed from its per-class means and no interval (a result holds no
        per-agent values to resample). The comparison is recomputed when the method was its own
        reference (its gap interval kept only when both splits are unchanged), and dropped when
        an external reference's Seen values would have to be rebalanced.

        Args:
            balance: the classes of every split.
            labels: split name -> its label in ``balance`` (default: the split name itself).

        Raises:
            ConfigError: ``balance`` has no choice for one of the splits.
        """
        labels = dict(labels or {})
        splits: dict[str, SplitResult] = {}
        changed = False
        for name, split in self.splits.items():
            label = labels.get(name, name)
            if label not in balance.classes:
                raise ConfigError(
                    f"the class choice covers {', '.join(balance.classes)}, not split {label!r}"
                )
            classes = balance.classes[label]
            if split.averaged_classes == classes:
                splits[name] = replace(split, headline_classes=classes)
                continue
            changed = True
            splits[name] = replace(
                split,
                headline=balanced_means(split.by_difficulty, classes),
                ci=None,
                headline_classes=classes,
            )
        comparison = self.comparison
        if changed and comparison is not None:
            seen = self.splits.get(SEEN_SPLIT)
            own = seen is not None and all(
                _same(comparison.reference_seen[m], seen.headline[m]) for m in METRIC_NAMES
            )
            if not own:
                comparison = None
            else:
                new_seen = splits[SEEN_SPLIT].headline
                rel_unseen = (
                    relative_change(splits[UNSEEN_SPLIT].headline, new_seen)
                    if UNSEEN_SPLIT in splits
                    else None
                )
                comparison = Comparison(
                    reference=comparison.reference,
                    reference_seen=dict(new_seen),
                    relative_seen=relative_change(new_seen, new_seen),
                    relative_unseen=rel_unseen,
                    gap=None if rel_unseen is None else generalization_gap(rel_unseen),
                    gap_ci=None,
                )
        return replace(self, splits=splits, comparison=comparison, class_balance=balance)

    def report(
        self,
        out_dir: str | os.PathLike[str],
        *,
        predictions: Any = None,
        db: Any = None,
        manifest: Any = None,
        splits_dir: str | os.PathLike[str] | None = None,
    ) -> Path:
        """Write ``out_dir/report.html``: one self-contained page of where this submission fails.

        Seen vs Unseen with intervals, bars per difficulty class and object type, the error heatmap
        over the ``(c_e, c_s)`` compositions with their counts, and, given the ``predictions`` and
        the scenario database ``db``, the worst compositions' agents drawn with the predicted modes
        against the ground truth (``longcomp_bench.viz.report``).

        Args:
            out_dir: folder to write into.
            predictions: the submission(s) this result scored.
            db: the scenario database of the ground truth.
            manifest: the manifest scored against (table or parquet); default the registered split
                with this result's ``manifest_sha256``.
            splits_dir: a splits folder to find that split in.

        Returns:
            The path of ``report.html``.
        """
        from longcomp_bench.viz.report import write_eval_report

        return write_eval_report(
            self, out_dir, predictions=predictions, db=db, manifest=manifest, splits_dir=splits_dir
        )

    # ------------------------------------------------------------------------------------ tables

    def table(self) -> str:
        """A readable multi-line summary: each split's groups, the headline's classes, then Table I."""
        lines = [
            f"method {self.method or '?'} | setting {self.setting or '?'} | dataset {self.dataset or '?'} | "
            f"manifest {self.manifest_sha256[:12]}"
        ]
        if self.shadowed_split is not None:
            lines.append(
                f"SHADOWED SPLIT: this manifest is not the shipped {self.shadowed_split['dataset']} "
                f"v{self.shadowed_split['version']} ({self.shadowed_split['shipped_sha256'][:12]}); not a result "
                "on the frozen benchmark"
            )
        for result in self.splits.values():
            lines.append("")
            lines.extend(_split_table(result, self.config.get("confidence", 0.95)))
        lines.append("")
        lines.extend(self._classes_lines())
        if self.comparison is not None:
            lines.append("")
            lines.extend(self._comparison_table())
        return "\n".join(lines)

    def _classes_lines(self) -> list[str]:
        """Which classes the headlines average and why, and the share of agents of no class."""
        if self.class_balance is not None:
            text = self.class_balance.describe()
            lines = [f"{text[:1].upper()}{text[1:]}."]
        else:
            lines = [
                "headline classes (recorded before the class rule): each split's non-empty classes, "
                + "; ".join(f"{n}: {', '.join(r.averaged_classes) or 'none'}" for n, r in self.splits.items())
                + "."
            ]
        shares = [
            f"{name} {r.by_difficulty[NO_CLASS].n if NO_CLASS in r.by_difficulty else 0} of {r.n_scored} "
            f"({_share(r.no_class_share)})"
            for name, r in self.splits.items()
        ]
        lines.append(
            f"agents of no difficulty class ({NO_CLASS}: no 6 s Kalman value) are scored but never balanced: "
            + "; ".join(shares)
            + "."
        )
        return lines

    def _comparison_table(self) -> list[str]:
        comp = self.comparison
        assert comp is not None
        header = ["Method"]
        row = [self.method or "?"]
        for split, rel, label in (
            (SEEN_SPLIT, comp.relative_seen, "Seen"),
            (UNSEEN_SPLIT, comp.relative_unseen, "Unseen"),
        ):
            if split not in self.splits or rel is None:
                continue
            for m in GAP_METRICS:
                header.append(f"{label} {METRIC_LABELS[m]}")
                value = self.splits[split].headline[m]
                same = comp.reference == self.method and split == SEEN_SPLIT
                change = "(-)" if same else f"({_pct(rel[m])})"
                row.append(f"{_fmt(value)} {change}")
        widths = [max(len(h), len(r)) for h, r in zip(header, row)]
        lines = [
            "Seen vs Unseen (paper Table I layout; "
            f"relative change vs {comp.reference}'s Seen, balanced values)",
            "  ".join(h.ljust(w) for h, w in zip(header, widths)),
            "  ".join(r.ljust(w) for r, w in zip(row, widths)),
        ]
        if comp.gap is not None:
            ci = "" if comp.gap_ci is None else f"  [CI {_pct(comp.gap_ci[0])}, {_pct(comp.gap_ci[1])}]"
            lines.append(f"generalization gap: {_pct(comp.gap)}{ci}")
        return lines


def rebalance_together(
    results: Sequence[EvalResult],
    rule: str = DEFAULT_BALANCE_RULE,
    min_class_agents: int = MIN_CLASS_AGENTS,
) -> tuple[list[EvalResult], ClassBalance]:
    """Results set side by side in one table (methods of one setting), over one choice of classes.

    The classes are chosen once over every split of every result (each class's smallest count
    over the results, ``smallest_counts``), then each result is ``rebalanced`` with that choice.

    Returns:
        The rebalanced results, in order, and the choice.
    """
    counts = smallest_counts(
        [{s: class_counts(r.by_difficulty) for s, r in res.splits.items()} for res in results]
    )
    balance = choose_headline_classes(counts, rule, min_class_agents)
    return [res.rebalanced(balance) for res in results], balance


def _fmt(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.3f}"


def _pct(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{100.0 * value:+.1f}%"


def _share(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{100.0 * value:.1f}%"


def _split_table(result: SplitResult, confidence: float) -> list[str]:
    lines = [
        f"{result.split}: {result.n_agents} agents, {result.n_scored} scored, "
        f"{result.n_excluded} excluded (no valid future)"
        + (f", {result.n_missing} missing" if result.n_missing else "")
    ]
    # Agents of no difficulty class are scored, but do not enter the balanced value; nor do the
    # classes left out of the headline (``ClassBalance``).
    classes = result.averaged_classes
    in_classes = sum(result.by_difficulty[c].n for c in classes if c in result.by_difficulty)
    headline_label = "balanced (headline)" if classes else "balanced (headline: no class)"
    rows: list[tuple[str, str, list[str]]] = [
        (headline_label, str(in_classes), [_fmt(result.headline[m]) for m in METRIC_NAMES])
    ]
    if result.ci is not None:
        rows.append(
            (
                f"  {100 * confidence:.0f}% CI",
                "",
                [f"[{_fmt(result.ci[m][0])}, {_fmt(result.ci[m][1])}]" for m in METRIC_NAMES],
            )
        )
    rows.append(
        ("overall (micro)", str(result.overall.n), [_fmt(result.overall.means[m]) for m in METRIC_NAMES])
    )
    empty = GroupStats(0, {m: math.nan for m in METRIC_NAMES})
    for name in DIFFICULTY_CLASSES:
        s = result.by_difficulty.get(name, empty)
        mark = "in headline" if name in classes else "left out"
        rows.append((f"difficulty {name} ({mark})", str(s.n), [_fmt(s.means[m]) for m in METRIC_NAMES]))
    if NO_CLASS in result.by_difficulty:
        s = result.by_difficulty[NO_CLASS]
        rows.append(
            (
                f"difficulty {NO_CLASS} (no 6 s value, {_share(result.no_class_share)})",
                str(s.n),
                [_fmt(s.means[m]) for m in METRIC_NAMES],
            )
        )
    for name, s in result.by_object_type.items():
        rows.append((f"type {name}", str(s.n), [_fmt(s.means[m]) for m in METRIC_NAMES]))
    largest = sorted(result.by_composition.items(), key=lambda kv: (-kv[1].n, kv[0]))[:TABLE_COMPOSITIONS]
    for name, s in largest:
        rows.append((f"comp {name}", str(s.n), [_fmt(s.means[m]) for m in METRIC_NAMES]))
    header = ("group", "n", [METRIC_LABELS[m] for m in METRIC_NAMES])
    w0 = max(len(r[0]) for r in [*rows, header])
    w1 = max(len(r[1]) for r in [*rows, header])
    wm = [max(len(r[2][i]) for r in [*rows, header]) for i in range(len(METRIC_NAMES))]

    def render(r: tuple[str, str, list[str]]) -> str:
        return "  ".join([r[0].ljust(w0), r[1].rjust(w1), *(v.rjust(w) for v, w in zip(r[2], wm))])

    lines.append(render(header))
    lines.extend(render(r) for r in rows)
    if len(result.by_composition) > TABLE_COMPOSITIONS:
        lines.append(f"  ({len(result.by_composition) - TABLE_COMPOSITIONS} more compositions in to_dict())")
    for m in METRIC_NAMES:
        w = result.worst_group.get(m)
        if w is not None:
            lines.append(f"worst composition by {METRIC_LABELS[m]}: {w.group} = {_fmt(w.value)} (n = {w.n})")
    return lines
