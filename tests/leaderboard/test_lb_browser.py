"""index.html in headless Chromium (Debian's ``chromium``): the scripts run, sort, and the page draws.

Skipped when no Chromium is installed (``apt-get install chromium``).
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from lb_html import check_tables, parse_page
from lb_testdata import build_world, write_leaderboard

from longcomp_bench.leaderboard import render_leaderboard

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)"
)

# Offline and quiet: no sandbox (CI runs as root), no GPU, nothing fetched in the background.
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
)
TIMEOUT_S = 120
WINDOW = (1280, 1600)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb_browser")
    world = build_world(root)
    entries = write_leaderboard(world, root / "board")
    out = render_leaderboard(root / "board")
    return {"root": root, "html": out.html, "entries": entries}


def chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def console_errors(stderr: str) -> list[str]:
    """Console messages that report a script error or a blocked request."""
    lines = [line for line in stderr.splitlines() if "CONSOLE" in line]
    return [line for line in lines if any(w in line for w in ("Uncaught", "Error", "Refused", "Failed"))]


def _cell(row: list[dict], key: str) -> dict:
    return next(c for c in row if c["key"] == key)


def test_tables_after_scripts_run(page, tmp_path):
    url = page["html"].resolve().as_uri()
    # Sort the closed-world table by Unseen Brier-minFDE6, descending, and the open-world breakdown
    # by parameters, ascending, through the URL hash the page reads on load.
    fragment = (
        "#sort=tbl-toy-synth-v1-closed_world:unseen_brier_min_fde:desc"
        "&sort=brk-toy-synth-v1-open_world:num_parameters:asc"
    )
    done = chromium(["--dump-dom", url + fragment], tmp_path / "profile")
    assert done.returncode == 0, done.stderr[-2000:]
    assert console_errors(done.stderr) == []
    dom = done.stdout
    assert 'data-ready="1"' in dom  # the script ran to its end
    parsed = parse_page(dom)
    check_tables(parsed, page["entries"])
    closed = parsed.tables["tbl-toy-synth-v1-closed_world"]["rows"]
    values = [float(_cell(row, "unseen_brier_min_fde")["sort"]) for _, row in closed]
    assert values == sorted(values, reverse=True)
    expected = sorted(
        (e for e in page["entries"] if e["setting"] == "closed_world"),
        key=lambda e: -e["metrics"]["test_unseen"]["headline"]["brier_min_fde"],
    )
    assert [m for m, _ in closed] == [e["method"] for e in expected]
    assert 'data-sorted="unseen_brier_min_fde:desc"' in dom and 'aria-sort="descending"' in dom
    breakdown = parsed.tables["brk-toy-synth-v1-open_world"]["rows"]
    params = [int(_cell(row, "num_parameters")["sort"]) for _, row in breakdown]
    assert params == sorted(params)
    # The untouched open-world main table keeps the rendered order: the reference first.
    assert parsed.tables["tbl-toy-synth-v1-open_world"]["rows"][0][0] == "mtr"
    # The heatmap selector shows exactly one method's heatmap per board.
    for board in ("closed_world", "open_world"):
        section = dom.split(f'id="sec-toy-synth-v1-{board}"', 1)[1].split("</section>", 1)[0]
        shown = [
            part
            for part in section.split('<div class="hm" ')[1:]
            if not part.split(">", 1)[0].endswith("hidden") and 'hidden=""' not in part.split(">", 1)[0]
        ]
        assert len(shown) == 1 and shown[0].startswith('data-method="mtr"')


def test_screenshot(page, tmp_path):
    shot = tmp_path / "page.png"
    done = chromium(
        [f"--screenshot={shot}", f"--window-size={WINDOW[0]},{WINDOW[1]}", page["html"].resolve().as_uri()],
        tmp_path / "profile",
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert console_errors(done.stderr) == []
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])  # the IHDR chunk
    assert (width, height) == WINDOW
    assert len(data) > 20_000  # a drawn page, not a blank one
