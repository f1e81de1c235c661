"""The report card (``longcomp evaluate --report``, ``EvalResult.report``): its numbers, its pieces, and the page
in headless Chromium (Debian's ``chromium``; those tests skip without it, as the leaderboard's do)."""

from __future__ import annotations

import base64
import shutil
import struct
import subprocess
from collections import Counter
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from longcomp_bench.baselines import KalmanBaseline
from longcomp_bench.cli.main import main
from longcomp_bench.evaluation.api import file_sha256
from longcomp_bench.evaluation.constants import METRIC_NAMES
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.io.database import read_database, write_database
from longcomp_bench.io.scenario import track_id_to_int
from longcomp_bench.synth import generate
from longcomp_bench.viz.report import AGENTS_PER_GROUP, WORST_GROUPS, worst_compositions

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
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
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)"
)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """16 generated scenarios, a closed-world manifest with 3 x 3 compositions per type, Kalman predictions,
    and the report of their evaluation."""
    root = tmp_path_factory.mktemp("report")
    scenarios = list(generate(16, seed=3))
    db = write_database(scenarios, root / "db", progress=False)
    rows = [(s, r) for s in scenarios for r in s.tracks_to_predict.tolist()]
    n = len(rows)
    rng = np.random.default_rng(0)
    types = np.array([str(s.tracks.object_types[r]) for s, r in rows])
    k_e, k_s = rng.integers(0, 3, n), rng.integers(0, 3, n)
    split = np.where((k_e == 2) & (k_s == 1), "test_unseen", "test_seen")
    kalman = rng.uniform(0, 90, n)
    manifest = pa.table(
        {
            "scenario_id": [s.scenario_id for s, _ in rows],
            "track_id": pa.array([track_id_to_int(str(s.tracks.ids[r])) for s, r in rows], pa.int64()),
            "object_type": types.tolist(),
            "split": split.tolist(),
            "c_e": np.char.add(np.char.add(types, "/"), k_e.astype(str)).tolist(),
            "c_s": np.char.add(np.char.add(types, "/"), k_s.astype(str)).tolist(),
            "kalman_2s": kalman / 4,
            "kalman_4s": kalman / 2,
            "kalman_6s": kalman,
            "kalman_mean": kalman / 2,
            "difficulty_class": np.where(
                kalman < 30, "easy", np.where(kalman < 60, "medium", "hard")
            ).tolist(),
        }
    )
    pq.write_table(manifest, root / "m.parquet")
    sha = file_sha256(root / "m.parquet")
    paths = []
    for name in ("test_seen", "test_unseen"):
        rows_of = split == name
        paths.append(
            KalmanBaseline()
            .predict(
                db,
                manifest.column("scenario_id").to_numpy(zero_copy_only=False)[rows_of],
                manifest.column("track_id").to_numpy()[rows_of],
            )
            .write(
                root / f"{name}.npz",
                dataset="longcomp-synth",
                setting="closed_world",
                split=name,
                method="kalman",
                manifest_sha256=sha,
            )
        )
    code = main(
        [
            "evaluate",
            *map(str, paths),
            "--setting",
            "closed_world",
            "--manifest",
            str(root / "m.parquet"),
            "--db",
            str(db),
            "--out",
            str(root / "r.json"),
            "--bootstrap",
            "50",
            # A tiny benchmark: every class with a couple of agents on both sides enters the headline.
            "--min-class-agents",
            "2",
            "--report",
            str(root / "report"),
        ]
    )
    assert code == 0
    return {
        "root": root,
        "db": db,
        "manifest": manifest,
        "paths": paths,
        "page": root / "report" / "report.html",
        "result": EvalResult.load(root / "r.json"),
    }


class Page(HTMLParser):
    """Tags with their attributes, table cells, SVG titles and cell counts of the report."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.cells: list[str] = []
        self.titles: list[str] = []
        self.counts: list[str] = []
        self._in: str | None = None
        self._text = ""

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag in ("td", "title") or (tag == "text" and a.get("class") == "count"):
            self._in, self._text = ("count" if tag == "text" else tag), ""

    def handle_endtag(self, tag):
        if self._in == "td" and tag == "td":
            self.cells.append(self._text)
        elif self._in == "title" and tag == "title":
            self.titles.append(self._text)
        elif self._in == "count" and tag == "text":
            self.counts.append(self._text)
        else:
            return
        self._in = None

    def handle_data(self, data):
        if self._in is not None:
            self._text += data


def _parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def test_the_page_is_self_contained(world) -> None:
    page = _parse(world["page"])
    text = world["page"].read_text(encoding="utf-8")
    assert not [t for t, _ in page.tags if t in ("script", "link", "iframe", "object", "embed")]
    sources = [a["src"] for t, a in page.tags if "src" in a]
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    for src in sources:
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [a for _, a in page.tags if "href" in a] and "url(" not in text
    assert text.count("http") == text.count('xmlns="http://www.w3.org/2000/svg"')  # namespaces only, no fetch


def test_headline_groups_and_compositions_show_the_results_numbers(world) -> None:
    result, page = world["result"], _parse(world["page"])
    for s in result.splits.values():
        for m in METRIC_NAMES:
            lo, hi = s.ci[m]
            assert f"{s.headline[m]:.3f} [{lo:.3f}, {hi:.3f}]" in page.cells
    assert f"{100 * result.comparison.gap:+.1f}%" in world["page"].read_text(encoding="utf-8")
    bars = Counter(
        (a["data-group"], a["data-split"]) for t, a in page.tags if t == "rect" and a.get("class") == "bar"
    )
    expected = Counter(
        (g, s.split) for s in result.splits.values() for g in (*s.by_difficulty, *s.by_object_type)
    )
    assert bars == expected
    heat = [t for t in page.titles if t.count("|") == 1 and "· n = " in t]
    compositions = {(k, s.split): st.n for s in result.splits.values() for k, st in s.by_composition.items()}
    assert len(heat) == len(compositions)
    assert sorted(page.counts) == sorted(str(n) for n in compositions.values())
    for tip in heat:
        key = tip.split(" · ")[0].replace(" | ", "|")
        split = "test_unseen" if " · Unseen · " in tip else "test_seen"
        assert f"· n = {compositions[(key, split)]} ·" in tip


def _brier_min_fde(traj: np.ndarray, prob: np.ndarray, future: np.ndarray, valid: np.ndarray) -> float:
    """The per-agent metric, the plain way: FDE at the last valid step, best mode, plus (1 - p)^2."""
    last = np.flatnonzero(valid)[-1]
    fde = np.linalg.norm(traj[:, last] - future[last], axis=-1)
    best = int(np.argmin(fde))
    return float(fde[best] + (1.0 - prob[best]) ** 2)


def test_the_drawn_agents_are_the_worst_of_the_worst_compositions(world) -> None:
    result, page = world["result"], _parse(world["page"])
    figures = [a for t, a in page.tags if t == "figure" and a.get("class") == "worst"]
    captions = [a["alt"] for t, a in page.tags if t == "img" and "alt" in a]
    db, manifest = read_database(world["db"]), world["manifest"]
    cols = {
        c: manifest.column(c).to_numpy(zero_copy_only=False).astype(str)
        for c in ("scenario_id", "split", "c_e", "c_s")
    }
    tid_all = manifest.column("track_id").to_numpy()
    expected_captions = []
    for split, path in zip(("test_seen", "test_unseen"), world["paths"]):
        sub = np.load(path)
        keys = {
            (s, int(t)): i for i, (s, t) in enumerate(zip(sub["scenario_id"].astype(str), sub["track_id"]))
        }
        for composition, _, _ in worst_compositions(result.splits[split], "brier_min_fde", 10, WORST_GROUPS):
            c_e, c_s = composition.split("|")
            rows = np.flatnonzero((cols["split"] == split) & (cols["c_e"] == c_e) & (cols["c_s"] == c_s))
            scored = []
            for r in rows:
                scenario = db.get(cols["scenario_id"][r])
                row = int(np.flatnonzero(scenario.tracks.int_ids() == tid_all[r])[0])
                now = scenario.current_time_index
                valid = scenario.tracks.valid[row, now + 1 : now + 81]
                if not valid.any():
                    continue
                future = np.nan_to_num(scenario.tracks.position[row, now + 1 : now + 81, :2])
                i = keys[(cols["scenario_id"][r], int(tid_all[r]))]
                scored.append(
                    (-_brier_min_fde(sub["trajectories"][i], sub["probabilities"][i], future, valid), r)
                )
            for value, r in sorted(scored)[:AGENTS_PER_GROUP]:
                title = "Seen" if split == "test_seen" else "Unseen"
                expected_captions.append(
                    f"{title}, composition {c_e} | {c_s}: scenario {cols['scenario_id'][r]}, "
                    f"track {tid_all[r]}, Brier-minFDE6 {-value:.2f} m"
                )
    assert expected_captions and len(figures) == len(expected_captions)
    assert captions[-len(expected_captions) :] == expected_captions


def test_without_a_database_the_page_says_how_to_get_the_drawings(world, tmp_path: Path) -> None:
    page = world["result"].report(tmp_path / "plain")
    text = page.read_text(encoding="utf-8")
    assert page == tmp_path / "plain" / "report.html"
    assert "--db DB --report DIR" in text and "data:image/png" not in text and "<svg" in text


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _console_errors(stderr: str) -> list[str]:
    lines = [line for line in stderr.splitlines() if "CONSOLE" in line]
    return [line for line in lines if any(w in line for w in ("Uncaught", "Error", "Refused", "Failed"))]


@needs_chromium
def test_the_page_in_headless_chromium(world, tmp_path: Path) -> None:
    url = world["page"].resolve().as_uri()
    done = _chromium(["--dump-dom", url], tmp_path / "profile")
    assert done.returncode == 0, done.stderr[-2000:]
    assert _console_errors(done.stderr) == []
    dom = done.stdout
    for title in (
        "Seen vs Unseen",
        "By difficulty class and object type",
        "Per composition",
        "Where it fails",
    ):
        assert f"<h2>{title}</h2>" in dom
    assert dom.count('class="worst"') == len(
        [a for t, a in _parse(world["page"]).tags if t == "figure" and a.get("class") == "worst"]
    )
    shot = tmp_path / "page.png"
    done = _chromium([f"--screenshot={shot}", "--window-size=1280,2400", url], tmp_path / "profile")
    assert done.returncode == 0, done.stderr[-2000:]
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", data[16:24]) == (1280, 2400)
    assert len(data) > 50_000  # drawn: tables, bars, heatmap and scenario pictures, not a blank page
