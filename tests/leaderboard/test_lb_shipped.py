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
