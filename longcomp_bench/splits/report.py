"""Statistics of a setting and its seen/unseen composition matrix figure.

Everything here reads a manifest table (``scenario_id, track_id, object_type, split, c_e, c_s,
kalman_*, difficulty_class``) with all four splits of one setting.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, cast

import numpy as np
import pyarrow as pa

from longcomp_bench.core.constants import DIFFICULTY_LABELS
from longcomp_bench.io.atomic import atomic_path, atomic_write_text
from longcomp_bench.splits.config import SEEN_SPLITS, SPLITS, TEST_SEEN, TEST_UNSEEN, TRAIN, VAL

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FLOAT_DIGITS: Final = 6  # statistics are rounded so that cards read cleanly and compare across machines


def _col(table: pa.Table, name: str) -> np.ndarray:
    return table.column(name).to_numpy(zero_copy_only=False)


def _mean_difficulty(values: np.ndarray) -> float | None:
    defined = values[np.isfinite(values) & (values >= 0)]
    return round(float(defined.mean()), FLOAT_DIGITS) if defined.size else None


def _ratio(num: float | None, den: float | None) -> float | None:
    if num is None or den is None or den == 0:
        return None
    return round(num / den, FLOAT_DIGITS)


def split_statistics(table: pa.Table) -> dict[str, Any]:
    """Sizes, contexts, pairs, Kalman difficulty and scenario sharing of one setting.

    Args:
        table: a whole-setting manifest.

    Returns:
        A JSON-ready dict: ``agents``, ``scenarios``, ``ego_contexts``, ``social_contexts``,
        ``pairs`` and, under ``splits``, the same per split plus ``fraction`` (of all agents),
        ``kalman_mean`` (mean over agents with a defined difficulty, metres), ``object_types``
        and ``difficulty_classes`` counts; ``seen_pairs`` / ``unseen_pairs``; the difficulty ratios
        ``test_unseen_vs_val`` and ``test_seen_vs_val`` (mean Kalman difficulty of the test split
        over that of val); ``contexts_absent_from_train`` per axis; and ``scenarios_shared``: the
        number of scenarios with agents in more than one split, and per split pair.
    """
    sid = _col(table, "scenario_id").astype(str)
    split = _col(table, "split").astype(str)
    c_e = _col(table, "c_e").astype(str)
    c_s = _col(table, "c_s").astype(str)
    otype = _col(table, "object_type").astype(str)
    diff_class = _col(table, "difficulty_class").astype(str)
    kalman_mean = _col(table, "kalman_mean").astype(np.float64)
    n = len(sid)
    pair = np.char.add(np.char.add(c_e, "\x1f"), c_s)

    per_split: dict[str, dict[str, Any]] = {}
    for name in SPLITS:
        m = split == name
        types, type_counts = np.unique(otype[m], return_counts=True)
        per_split[name] = {
            "agents": int(m.sum()),
            "fraction": round(float(m.sum()) / n, FLOAT_DIGITS) if n else 0.0,
            "scenarios": int(np.unique(sid[m]).size),
            "ego_contexts": int(np.unique(c_e[m]).size),
            "social_contexts": int(np.unique(c_s[m]).size),
            "pairs": int(np.unique(pair[m]).size),
            "kalman_mean": _mean_difficulty(kalman_mean[m]),
            "object_types": {str(t): int(c) for t, c in zip(types, type_counts)},
            "difficulty_classes": {c: int((diff_class[m] == c).sum()) for c in DIFFICULTY_LABELS},
        }

    seen = np.isin(split, np.asarray(SEEN_SPLITS))
    train = split == TRAIN
    # Scenario x split membership, to count scenarios whose agents are spread over splits.
    usid, sid_code = np.unique(sid, return_inverse=True)
    member = np.zeros((len(usid), len(SPLITS)), dtype=bool)
    for i, name in enumerate(SPLITS):
        member[sid_code[split == name], i] = True
    shared_pairs = {
        f"{a}|{b}": int((member[:, i] & member[:, j]).sum())
        for (i, a), (j, b) in itertools.combinations(enumerate(SPLITS), 2)
    }
    val_mean = per_split[VAL]["kalman_mean"]
    return {
        "agents": n,
        "scenarios": int(len(usid)),
        "ego_contexts": int(np.unique(c_e).size),
        "social_contexts": int(np.unique(c_s).size),
        "pairs": int(np.unique(pair).size),
        "seen_pairs": int(np.unique(pair[seen]).size),
        "unseen_pairs": int(np.unique(pair[~seen]).size),
        "splits": per_split,
        "difficulty_ratio": {
            "test_unseen_vs_val": _ratio(per_split[TEST_UNSEEN]["kalman_mean"], val_mean),
            "test_seen_vs_val": _ratio(per_split[TEST_SEEN]["kalman_mean"], val_mean),
        },
        "contexts_absent_from_train": {
            "ego": int(np.setdiff1d(c_e, c_e[train]).size),
            "social": int(np.setdiff1d(c_s, c_s[train]).size),
        },
        "scenarios_shared": {
            "multiple_splits": int((member.sum(axis=1) > 1).sum()),
            "by_split_pair": shared_pairs,
        },
    }


def format_statistics(stats: dict[str, Any], title: str = "") -> str:
    """A plain-text table of ``split_statistics`` output, one row per split."""
    lines = [title] if title else []
    header = f"{'split':<12}{'agents':>9}{'frac':>8}{'scen':>8}{'ego':>6}{'soc':>6}{'pairs':>7}{'kalman':>9}"
    lines.append(header)
    for name in SPLITS:
        s = stats["splits"][name]
        kal = "-" if s["kalman_mean"] is None else f"{s['kalman_mean']:.2f}"
        lines.append(
            f"{name:<12}{s['agents']:>9}{s['fraction']:>8.3f}{s['scenarios']:>8}{s['ego_contexts']:>6}"
            f"{s['social_contexts']:>6}{s['pairs']:>7}{kal:>9}"
        )
    ratio = stats["difficulty_ratio"]

    def pct(x: float | None) -> str:
        return "-" if x is None else f"{(x - 1.0) * 100:+.1f}%"

    lines.append(
        f"all: {stats['agents']} agents in {stats['scenarios']} scenarios, {stats['ego_contexts']} ego x "
        f"{stats['social_contexts']} social contexts, {stats['pairs']} pairs "
        f"({stats['seen_pairs']} seen, {stats['unseen_pairs']} unseen)"
    )
    lines.append(
        f"Kalman difficulty vs val: test_unseen {pct(ratio['test_unseen_vs_val'])}, "
        f"test_seen {pct(ratio['test_seen_vs_val'])}"
    )
    absent = stats["contexts_absent_from_train"]
    lines.append(
        f"contexts absent from train: {absent['ego']} ego, {absent['social']} social; scenarios with agents "
        f"in several splits: {stats['scenarios_shared']['multiple_splits']}"
    )
    return "\n".join(lines)


def _natural_key(label: str) -> tuple[tuple[int, int | str], ...]:
    # "VEHICLE/10" after "VEHICLE/9": digit runs compare as numbers.
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", label) if p)


def _natural_codes(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique labels in natural order and the (N,) code of every label."""
    unique, inverse = np.unique(labels, return_inverse=True)
    order = sorted(range(len(unique)), key=lambda i: _natural_key(str(unique[i])))
    rank = np.empty(len(unique), dtype=np.int64)
    rank[order] = np.arange(len(unique))
    return unique[order], rank[inverse]


def composition_matrix(table: pa.Table) -> tuple[list[str], list[str], np.ndarray, np.ndarray]:
    """Agents per ``(c_e, c_s)`` pair and which pairs are unseen.

    Returns:
        ``(ego_labels, social_labels, counts, unseen)``: labels in natural order (``VEHICLE/9``
        before ``VEHICLE/10``), ``counts`` (E, S) int64
        agents per pair over all splits, ``unseen`` (E, S) bool for the pairs of test_unseen.
    """
    c_e = _col(table, "c_e").astype(str)
    c_s = _col(table, "c_s").astype(str)
    split = _col(table, "split").astype(str)
    ego, e = _natural_codes(c_e)
    soc, s = _natural_codes(c_s)
    counts = np.zeros((len(ego), len(soc)), dtype=np.int64)
    np.add.at(counts, (e, s), 1)
    unseen = np.zeros_like(counts, dtype=bool)
    u = split == TEST_UNSEEN
    unseen[e[u], s[u]] = True
    return [str(x) for x in ego], [str(x) for x in soc], counts, unseen


def plot_composition_matrix(table: pa.Table, ax: Axes | None = None, title: str | None = None) -> Axes:
    """Draw the ego x social matrix: seen pairs in blue, unseen in red, shade = log agent count.

    Args:
        table: a whole-setting manifest.
        ax: axes to draw into; a new figure when None.
        title: figure title; by default the counts of seen and unseen pairs.

    Returns:
        The axes drawn into.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    ego, soc, counts, unseen = composition_matrix(table)
    if ax is None:
        size = max(4.0, 0.22 * max(len(ego), len(soc)) + 2.0)
        _, ax = plt.subplots(figsize=(size, size))
    shade = np.log1p(counts) / max(np.log1p(counts.max()), 1.0)
    level = 0.25 + 0.75 * shade  # keep the faintest occupied cell visible
    image = np.ones(counts.shape + (4,))
    blues, reds = plt.get_cmap("Blues"), plt.get_cmap("Reds")
    occupied = counts > 0
    image[occupied & ~unseen] = blues(level[occupied & ~unseen])
    image[occupied & unseen] = reds(level[occupied & unseen])
    ax.imshow(image, interpolation="nearest", aspect="auto")
    fontsize = 8 if max(len(ego), len(soc)) <= 24 else 5
    ax.set_xticks(range(len(soc)), soc, rotation=90, fontsize=fontsize)
    ax.set_yticks(range(len(ego)), ego, fontsize=fontsize)
    ax.set_xlabel("social context c_s")
    ax.set_ylabel("ego context c_e")
    n_unseen = int((occupied & unseen).sum())
    ax.set_title(
        title if title is not None else f"{int(occupied.sum()) - n_unseen} seen / {n_unseen} unseen pairs"
    )
    ax.legend(
        handles=[Patch(color=blues(0.8), label="seen"), Patch(color=reds(0.8), label="unseen (test_unseen)")],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        frameon=False,
    )
    return ax


def write_report(table: pa.Table, out_dir: str | os.PathLike[str], name: str) -> tuple[Path, Path]:
    """Write ``{name}.stats.json`` and ``{name}.composition.png`` into ``out_dir``.

    Returns:
        The paths of the statistics file and of the figure.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stats_path = out / f"{name}.stats.json"
    atomic_write_text(stats_path, json.dumps(split_statistics(table), indent=2, sort_keys=True) + "\n")
    ax = plot_composition_matrix(table, title=name)
    fig_path = out / f"{name}.composition.png"
    figure = cast("Figure", ax.figure)  # an Axes made by plt.subplots sits on a Figure, not a SubFigure
    with atomic_path(fig_path) as tmp:
        figure.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    return stats_path, fig_path


def settings_comparison(tables: dict[str, pa.Table]) -> dict[str, dict[str, Any]]:
    """The settings built together, side by side: test_unseen share and the test/val difficulty ratios.

    The paper compares its closed and open world at about the same test/val Kalman ratio (about
    1.2 on WOMD); this puts the two next to each other in every card and in ``split-stats``.

    Returns:
        ``{setting: {"test_unseen_fraction", "test_unseen_vs_val", "test_seen_vs_val"}}``.
    """
    out: dict[str, dict[str, Any]] = {}
    for setting, table in tables.items():
        stats = split_statistics(table)
        total = stats["agents"]
        out[setting] = {
            "test_unseen_fraction": round(stats["splits"][TEST_UNSEEN]["agents"] / total, FLOAT_DIGITS)
            if total
            else None,
            **stats["difficulty_ratio"],
        }
    return out


def format_comparison(comparison: dict[str, dict[str, Any]], title: str) -> str:
    """``settings_comparison`` as lines: each setting's test_unseen share and difficulty ratios."""

    def pct(x: float | None) -> str:
        return "-" if x is None else f"{x:.1%}"

    def ratio(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}x"

    lines = [
        title,
        f"{'setting':14s} {'test_unseen':>11s} {'Kalman test_unseen/val':>23s} {'test_seen/val':>14s}",
    ]
    for setting, row in comparison.items():
        lines.append(
            f"{setting:14s} {pct(row['test_unseen_fraction']):>11s} "
            f"{ratio(row['test_unseen_vs_val']):>23s} {ratio(row['test_seen_vs_val']):>14s}"
        )
    lines.append("(the paper reports about 1.2x test/val on WOMD in both settings; docs/splits.md)")
    return "\n".join(lines)


def compare_manifests(a: pa.Table, b: pa.Table) -> dict[str, Any]:
    """How far two manifests of one setting agree, e.g. a rebuild on another machine vs the frozen one.

    Args:
        a: a whole-setting manifest.
        b: the whole-setting manifest compared with ``a``.

    Returns:
        ``same_agents`` (identical key sets), ``agents`` (common agents), and over the common
        agents the shares with equal ``split``, ``c_e``, ``c_s`` and ``difficulty_class``, and the
        largest absolute ``kalman_mean`` difference in metres.
    """

    def keyed(t: pa.Table) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        sid = _col(t, "scenario_id").astype(str)
        tid = _col(t, "track_id").astype(np.int64)
        order = np.lexsort((tid, sid))
        keys = np.char.add(np.char.add(sid[order], "\x1f"), tid[order].astype(str))
        cols = {c: _col(t, c)[order] for c in ("split", "c_e", "c_s", "difficulty_class", "kalman_mean")}
        return keys, cols

    ka, ca = keyed(a)
    kb, cb = keyed(b)
    common, ia, ib = np.intersect1d(ka, kb, assume_unique=True, return_indices=True)
    out: dict[str, Any] = {
        "same_agents": bool(len(ka) == len(kb) == len(common)),
        "agents": int(len(common)),
        "only_in_a": int(len(ka) - len(common)),
        "only_in_b": int(len(kb) - len(common)),
    }
    for c in ("split", "c_e", "c_s", "difficulty_class"):
        equal = ca[c][ia].astype(str) == cb[c][ib].astype(str)
        out[f"{c}_agreement"] = round(float(equal.mean()), FLOAT_DIGITS) if len(common) else None
    diff = np.abs(ca["kalman_mean"][ia].astype(np.float64) - cb["kalman_mean"][ib].astype(np.float64))
    out["kalman_mean_max_abs_diff"] = float(diff.max()) if len(common) else None
    return out
