"""The leaderboard shipped with the package: valid entries on the shipped splits, and pages rendered from them."""

from __future__ import annotations

import pytest

from longcomp_bench import resources
from longcomp_bench.leaderboard import render_leaderboard, validate_leaderboard
from longcomp_bench.leaderboard.entry import entry_files


def test_shipped_entries_are_valid():
    report = validate_leaderboard(resources.leaderboard_dir())
    assert report.ok, "\n".join(str(p) for p in report.problems)


def test_shipped_pages_are_up_to_date(tmp_path):
    root = resources.leaderboard_dir()
    if not entry_files(root):
        pytest.skip(f"no leaderboard entries shipped in {root} yet")
    render_leaderboard(root, tmp_path)
    for name in ("README.md", "index.html"):
        shipped = root / name
        assert shipped.is_file() and shipped.read_bytes() == (tmp_path / name).read_bytes(), (
            f"{shipped} is not the rendering of the entries beside it: run `longcomp leaderboard render`"
        )


def test_shipped_headlines_average_the_classes_both_sides_hold_50_agents_of():
    """Every number of the shipped pages, recomputed here from the entries' own per-class values."""
    from lb_html import parse_page

    from longcomp_bench.evaluation.constants import GAP_METRICS
    from longcomp_bench.leaderboard.entry import read_entries

    root = resources.leaderboard_dir()
    entries = read_entries(root)
    if not entries:
        pytest.skip(f"no leaderboard entries shipped in {root} yet")
    readme = (root / "README.md").read_text(encoding="utf-8")
    page = parse_page((root / "index.html").read_text(encoding="utf-8"))
    for _, entry in entries:
        metrics = entry["metrics"]
        classes = [
            c
            for c in ("easy", "medium", "hard")
            if all(metrics[s]["by_difficulty"].get(c, {"n": 0})["n"] >= 50 for s in metrics)
        ]
        assert classes, entry["method"]
        key = f"{entry['dataset']}-v{entry['manifest_version']}-{entry['setting']}"
        cells = {
            c["key"]: c for m, row in page.tables[f"tbl-{key}"]["rows"] if m == entry["method"] for c in row
        }
        title = {"closed_world": "Closed world", "open_world": "Open world"}[entry["setting"]]
        section = readme.split(f"v{entry['manifest_version']} · {title}", 1)[1].split("\n## ", 1)[0]
        # The name may carry the below-budget mark.
        line = next(
            x
            for x in section.splitlines()
            if x.startswith(f"| {entry['display_name']} |") or x.startswith(f"| {entry['display_name']}◇ |")
        )
        value = {}
        for split in ("test_seen", "test_unseen"):
            for metric in GAP_METRICS:
                value[split, metric] = sum(metrics[split]["by_difficulty"][c][metric] for c in classes) / len(
                    classes
                )
                assert float(cells[f"{split.removeprefix('test_')}_{metric}"]["sort"]) == pytest.approx(
                    value[split, metric], rel=1e-12
                )
                assert f"{value[split, metric]:.3f}" in line
        gap = sum(value["test_unseen", m] / value["test_seen", m] - 1 for m in GAP_METRICS) / 3
        assert float(cells["own_gap"]["sort"]) == pytest.approx(gap, rel=1e-12)
        assert f"{100 * gap:+.1f}%" in line
