"""The leaderboard's entries re-scored over the classes both test splits share, against the paper's rule.

    python benchmarks/rescore_leaderboard.py [--leaderboard DIR] [--min-class-agents 50] [--runs RUN ...]

For every board (dataset, split version, setting) it prints, in Markdown: the scored agents of
each difficulty class in both test splits and the share of agents of no class; the classes that
enter the balanced values under the default rule (at least ``--min-class-agents`` scored agents
in both test splits) and why any is left out; then, per method, Seen and Unseen minADE6, minFDE6
and Brier-minFDE6 over those classes with the own gap, next to the own gap under the paper's rule
(each split's own non-empty classes). Every number comes from the entries' own per-class means
and counts (``longcomp_bench.leaderboard.render.build_boards``); the entries are only read.

An entry holds per-class means, not per-agent values, so the gap's bootstrap interval over the
shared classes needs the predictions re-scored: ``--runs`` takes ``longcomp train`` run folders
(their ``evaluation.json``, scored under the default rule) and fills the interval of their method,
after checking that their per-class means are the entry's (to 1e-6 m: a regenerated database
matches v1 up to rounding).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from longcomp_bench import resources
from longcomp_bench.evaluation.constants import GAP_METRICS, METRIC_LABELS, SEEN_SPLIT, UNSEEN_SPLIT
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES, MIN_CLASS_AGENTS
from longcomp_bench.leaderboard.entry import read_entries
from longcomp_bench.leaderboard.render import build_boards, class_rows, classes_sentence

MATCH_M = 1e-6  # metres: per-class means of a re-scored run against the entry's


def _value(v: float | None) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.3f}"


def _pct(v: float | None) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:+.1f}%"


def _runs(paths: list[Path]) -> dict[tuple[str, str], EvalResult]:
    """(setting, method) -> the evaluation of a run folder."""
    out = {}
    for path in paths:
        result = EvalResult.load(path / "evaluation.json")
        out[(result.setting, result.method)] = result
    return out


def _check_run(entry: dict, result: EvalResult) -> float:
    """Largest difference (metres) between the run's per-class means and the entry's."""
    worst = 0.0
    for split in (SEEN_SPLIT, UNSEEN_SPLIT):
        groups = entry["metrics"][split]["by_difficulty"]
        for name, stats in result.splits[split].by_difficulty.items():
            if stats.n != groups[name]["n"]:
                raise SystemExit(
                    f"{result.method} {split} {name}: {stats.n} agents, the entry has {groups[name]['n']}"
                )
            for m in GAP_METRICS:
                worst = max(worst, abs(stats.means[m] - groups[name][m]))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--leaderboard", type=Path, default=None, help="entries folder (default: the shipped one)"
    )
    parser.add_argument("--min-class-agents", type=int, default=MIN_CLASS_AGENTS)
    parser.add_argument("--runs", type=Path, nargs="*", default=[], help="run folders to take intervals from")
    args = parser.parse_args()
    root = args.leaderboard or resources.leaderboard_dir()
    entries = [e for _, e in read_entries(root)]
    runs = _runs(args.runs)
    common = build_boards(entries, min_class_agents=args.min_class_agents)
    paper = {b.key: {r.method: r for r in b.rows} for b in build_boards(entries, rule="paper")}
    for board in common:
        print(f"### {board.title}\n")
        print("| Split | " + " | ".join(DIFFICULTY_CLASSES) + " | none (no 6 s value) |")
        print("|:---|" + "---:|" * (len(DIFFICULTY_CLASSES) + 1))
        for title, counts, none in class_rows(board):
            print(
                f"| {title} | "
                + " | ".join(f"**{n}**" if entered else n for n, entered in counts)
                + f" | {none} |"
            )
        print(f"\n{classes_sentence(board)}\n")
        head = [f"{s} {METRIC_LABELS[m]}" for s in ("Seen", "Unseen") for m in GAP_METRICS]
        print("| Method | " + " | ".join(head) + " | Gap [95% CI] | Gap, paper's rule |")
        print("|:---|" + "---:|" * (len(head) + 2))
        for row in board.rows:
            cells = [_value(row.value(s, m)) for s in (SEEN_SPLIT, UNSEEN_SPLIT) for m in GAP_METRICS]
            ci = row.own_gap_ci
            run = runs.get((board.setting, row.method))
            if ci is None and run is not None:
                diff = _check_run(dict(row.entry), run)
                if diff > MATCH_M:
                    raise SystemExit(
                        f"{row.method} on {board.setting}: the run's class means differ from the "
                        f"entry's by {diff:.2e} m"
                    )
                classes = {s: run.splits[s].averaged_classes for s in (SEEN_SPLIT, UNSEEN_SPLIT)}
                if classes == board.balance.classes and run.comparison is not None:
                    ci = run.comparison.gap_ci
            interval = "" if ci is None else f" [{_pct(ci[0])}, {_pct(ci[1])}]"
            old = paper[board.key][row.method]
            old_ci = (
                "" if old.own_gap_ci is None else f" [{_pct(old.own_gap_ci[0])}, {_pct(old.own_gap_ci[1])}]"
            )
            print(
                f"| {row.name} | " + " | ".join(cells) + f" | {_pct(row.own_gap)}{interval} | "
                f"{_pct(old.own_gap)}{old_ci} |"
            )
        print()


if __name__ == "__main__":
    main()
