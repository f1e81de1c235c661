"""``render_leaderboard``: README.md in the paper's Table I layout, and the static index.html."""

from __future__ import annotations

import copy
import re
import shutil

import pytest
from lb_html import check_tables, parse_page
from lb_testdata import METHODS, build_world, write_leaderboard

from longcomp_bench.cli.main import main
from longcomp_bench.evaluation.constants import GAP_METRICS
from longcomp_bench.leaderboard import EntryError, entry_json, render_leaderboard, write_entry
from longcomp_bench.leaderboard.plots import nice_ticks, viridis
from longcomp_bench.leaderboard.render import RESTATED, build_boards


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb_render")
    w = build_world(root)
    entries = write_leaderboard(w, root / "board")
    render_leaderboard(root / "board")
    return {"root": root, "board": root / "board", "entries": entries}


def _entries(world, setting):
    return {e["method"]: e for e in world["entries"] if e["setting"] == setting}


def _table_rows(markdown: str, heading: str) -> list[list[str]]:
    """The rows of the first table after ``heading``, cells stripped."""
    section = markdown.split(heading, 1)[1]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    table = []
    for line in lines:
        if table and not line.startswith("|"):
            break
        table.append([c.strip() for c in line.strip("|").split(" | ")])
    return table[2 : 2 + len(METHODS)]


def _pct(value: float) -> str:
    return f"{100 * value:+.1f}%"


@pytest.mark.parametrize("setting", ["closed_world", "open_world"])
def test_readme_table_one_layout(world, setting):
    readme = (world["board"] / "README.md").read_text()
    title = {"closed_world": "Closed world", "open_world": "Open world"}[setting]
    heading = f"## toy-synth v1 · {title}"
    assert heading in readme
    header = readme.split(heading, 1)[1].split("\n| ", 1)[1].split("\n", 1)[0]
    assert header.startswith(
        "Method | Seen minADE6 | Seen minFDE6 | Seen Brier-minFDE6 | Unseen minADE6 | "
        "Unseen minFDE6 | Unseen Brier-minFDE6 | Gap vs MTR | Own gap [95% CI]"
    )
    entries = _entries(world, setting)
    ref_seen = entries["mtr"]["metrics"]["test_seen"]["headline"]
    rows = _table_rows(readme, heading)
    assert rows[0][0] == "MTR"  # the reference first, as in the paper
    # Then the others by Unseen Brier-minFDE6.
    others = sorted(
        (m for m in entries if m != "mtr"),
        key=lambda m: entries[m]["metrics"]["test_unseen"]["headline"]["brier_min_fde"],
    )
    assert [r[0] for r in rows[1:]] == [entries[m]["display_name"] for m in others]
    by_name = {e["display_name"]: e for e in entries.values()}
    columns = [(s, m) for s in ("test_seen", "test_unseen") for m in GAP_METRICS]
    bests = {c: min(e["metrics"][c[0]]["headline"][c[1]] for e in entries.values()) for c in columns}
    for row in rows:
        entry = by_name[row[0]]
        for cell, (split, metric) in zip(row[1:7], columns):
            value = entry["metrics"][split]["headline"][metric]
            std = entry["metrics"][split]["headline_std"]
            text = f"{value:.3f}" + ("" if std is None else f" ± {std[metric]:.3f}")
            if entry["method"] == "mtr" and split == "test_seen":
                text += " (-)"
            else:
                text += f" ({_pct(value / ref_seen[metric] - 1)})"
            assert cell == (f"**{text}**" if value == bests[(split, metric)] else text)
        unseen = entry["metrics"]["test_unseen"]["headline"]
        gap = sum(unseen[m] / ref_seen[m] - 1 for m in GAP_METRICS) / 3
        assert row[7] == _pct(gap)
        assert row[8].startswith(_pct(entry["gap"]["value"]))
        assert row[9].startswith(str(entry["seeds"]["n"]))
    own = entries["mtr"]["gap"]
    assert (
        f"(MTR, Unseen vs Seen): **{_pct(own['value'])}** [{_pct(own['ci'][0])}, {_pct(own['ci'][1])}]"
        in readme
    )
    assert "longcomp train --model mtr_both --setting " + setting in readme
    # Every value averages the classes with at least 50 agents on both sides; the board says which.
    section = readme.split(heading, 1)[1].split("\n## ", 1)[0]
    counts = {
        s: {
            c: entries["mtr"]["metrics"][s]["by_difficulty"].get(c, {"n": 0})["n"]
            for c in ("easy", "medium", "hard")
        }
        for s in ("test_seen", "test_unseen")
    }
    entered = [c for c in ("easy", "medium", "hard") if all(counts[s][c] >= 50 for s in counts)]
    assert entered == ["easy"] and counts["test_seen"]["hard"] == 0
    assert all(e["metrics"][s]["headline_classes"] == entered for e in entries.values() for s in counts)
    assert "The balanced headline averages easy (at least 50 scored agents" in section
    assert (
        f"hard (scored agents: 0 in test\\_seen, {counts['test_unseen']['hard']} in test\\_unseen; fewer than 50"
        in section
    )
    seen_row = next(line for line in section.splitlines() if line.startswith("| Seen (test\\_seen) |"))
    n_seen = entries["mtr"]["metrics"]["test_seen"]["n_scored"]
    assert seen_row == (
        f"| Seen (test\\_seen) | **{counts['test_seen']['easy']}** | {counts['test_seen']['medium']} | 0 | "
        f"0 (0.0% of {n_seen}) |"
    )
    assert RESTATED not in section  # entries scored under the board's rule are shown as they are


def test_render_is_deterministic(world, tmp_path):
    out = render_leaderboard(world["board"], tmp_path)
    assert (out.n_entries, out.n_boards) == (8, 2)
    assert out.readme.read_bytes() == (world["board"] / "README.md").read_bytes()
    assert out.html.read_bytes() == (world["board"] / "index.html").read_bytes()


def test_without_reference(world, tmp_path):
    board = tmp_path / "board"
    shutil.copytree(world["board"], board)
    (board / "toy-synth" / "v1" / "closed_world" / "mtr.json").unlink()
    render_leaderboard(board)
    readme = (board / "README.md").read_text()
    closed = readme.split("· Closed world", 1)[1].split("· Open world", 1)[0]
    assert "relative change from each method's own Seen value" in closed
    entry = _entries(world, "closed_world")["kalman"]
    seen, unseen = entry["metrics"]["test_seen"]["headline"], entry["metrics"]["test_unseen"]["headline"]
    assert f"{seen['min_ade']:.3f} (-)" in closed
    assert f"{unseen['min_ade']:.3f} ({_pct(unseen['min_ade'] / seen['min_ade'] - 1)})" in closed
    # The reference can be any method, or none at all.
    render_leaderboard(world["board"], tmp_path / "ref_kalman", reference="kalman")
    assert (
        "relative change from Kalman (6 modes)'s Seen value"
        in (tmp_path / "ref_kalman" / "README.md").read_text()
    )


def test_html_tables_hold_the_numbers(world):
    page = parse_page((world["board"] / "index.html").read_text())
    check_tables(page, world["entries"])
    breakdown = page.tables["brk-toy-synth-v1-open_world"]
    entry = _entries(world, "open_world")["mtr_both"]
    cells = {c["key"]: c for m, row in breakdown["rows"] if m == "mtr_both" for c in row}
    hard = entry["metrics"]["test_unseen"]["by_difficulty"]["hard"]["brier_min_fde"]
    assert float(cells["test_unseen-by_difficulty-hard-brier_min_fde"]["sort"]) == hard
    assert cells["num_parameters"]["text"] == "2.51M" and cells["external_data"]["text"] == "no"
    # The best of each column is marked.
    bests = [c for _, row in page.tables["tbl-toy-synth-v1-closed_world"]["rows"] for c in row if c["best"]]
    assert len(bests) >= 6


def test_html_is_self_contained(world):
    text = (world["board"] / "index.html").read_text()
    page = parse_page(text)
    # The only URLs are in-page anchors and the entries' own links.
    allowed = {"https://example.org/longcomp"}
    for tag, key, url in page.urls:
        assert url.startswith("#") or (tag == "a" and url in allowed), (tag, key, url)
    assert "<link" not in text and "@import" not in text and "url(" not in text
    assert "default-src 'none'" in text
    assert page.tags.get("svg", 0) == 2 * (
        1 + len(METHODS)
    )  # a gap plot and one heatmap per method, per board
    assert page.tags.get("script", 0) == 1


def test_heatmap_cells(world):
    text = (world["board"] / "index.html").read_text()
    entry = _entries(world, "closed_world")["mtr"]
    section = text.split('id="sec-toy-synth-v1-closed_world"', 1)[1].split("</section>", 1)[0]
    heatmap = section.split('<div class="hm" data-method="mtr"', 1)[1].split("</div>", 1)[0]
    n_comp = sum(len(entry["metrics"][s]["by_composition"]) for s in ("test_seen", "test_unseen"))
    assert heatmap.count("<title>") == 1 + n_comp  # the figure's title and one tooltip per composition
    assert heatmap.count("· Unseen ·") == len(entry["metrics"]["test_unseen"]["by_composition"])
    key, stats = next(iter(entry["metrics"]["test_unseen"]["by_composition"].items()))
    c_e, c_s = key.split("|")
    assert (
        f"{c_e} | {c_s} · Unseen · n = {stats['n']} · Brier-minFDE6 {stats['brier_min_fde']:.3f}" in heatmap
    )


def test_names_are_escaped(world, tmp_path):
    board = tmp_path / "board"
    shutil.copytree(world["board"], board)
    entry = copy.deepcopy(_entries(world, "closed_world")["kalman"])
    entry.update(
        method="evil", display_name="<script>alert(1)</script>", notes="a | b *c*", command="echo `x` | tee y"
    )
    write_entry(entry, board)
    render_leaderboard(board)
    html = (board / "index.html").read_text()
    assert "<script>alert(1)" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    readme = (board / "README.md").read_text()
    assert "a \\| b \\*c\\*" in readme and "echo `x` | tee y" in readme


def test_inconsistent_entry_is_refused(world, tmp_path):
    board = tmp_path / "board"
    shutil.copytree(world["board"], board)
    entry = copy.deepcopy(_entries(world, "open_world")["mtr"])
    entry["metrics"]["test_seen"]["headline"]["min_ade"] = 0.1
    path = board / "toy-synth" / "v1" / "open_world" / "mtr.json"
    path.write_text(entry_json(entry))
    with pytest.raises(EntryError, match=re.escape(str(path))):
        render_leaderboard(board)
    path.write_text("{}")
    with pytest.raises(EntryError, match="missing required field"):
        render_leaderboard(board)


def test_empty_leaderboard(tmp_path):
    out = render_leaderboard(tmp_path)
    assert (out.n_entries, out.n_boards) == (0, 0)
    assert "No entries yet." in out.readme.read_text() and "No entries yet." in out.html.read_text()


def test_cli_render(world, tmp_path, capsys):
    assert main(["leaderboard", "render", str(world["board"]), "--out", str(tmp_path)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == (
        f"rendered 8 entries (2 tables) to {tmp_path / 'README.md'} and {tmp_path / 'index.html'}"
    )
    assert (tmp_path / "index.html").read_bytes() == (world["board"] / "index.html").read_bytes()
    assert (
        main(
            [
                "leaderboard",
                "render",
                str(world["board"]),
                "--out",
                str(tmp_path / "none"),
                "--reference",
                "none",
            ]
        )
        == 0
    )
    assert "own Seen value" in (tmp_path / "none" / "README.md").read_text()


def test_plot_helpers():
    assert viridis(0.0) == "#440154" and viridis(1.0) == "#fde725" and viridis(2.0) == "#fde725"
    assert nice_ticks(0.013, 0.42) == pytest.approx([0.0, 0.2, 0.4, 0.6])
    assert nice_ticks(0.013, 0.42, 8) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert nice_ticks(-0.05, 1.6)[0] <= -0.05 and nice_ticks(-0.05, 1.6)[-1] >= 1.6
    assert nice_ticks(1.0, 1.0) == [1.0]


@pytest.fixture(scope="module")
def paper_board(tmp_path_factory):
    """Closed-world entries scored under the paper's rule (Unseen averages its 6 hard agents, Seen
    has none), some stripped of the rule's record as entries made before it were."""
    import json

    from lb_testdata import build_world

    root = tmp_path_factory.mktemp("lb_paper")
    w = build_world(root, balanced_classes="paper", settings=("closed_world",))
    entries = write_leaderboard(w, root / "board")
    for entry in entries:
        if entry["method"] in ("kalman", "mtr"):
            legacy = copy.deepcopy(entry)
            for split in ("test_seen", "test_unseen"):
                del legacy["metrics"][split]["headline_classes"]
            for key in ("balanced_classes", "min_class_agents"):
                del legacy["evaluation"][key]
            path = root / "board" / "toy-synth" / "v1" / "closed_world" / f"{entry['method']}.json"
            path.write_text(json.dumps(legacy, indent=2) + "\n")
    render_leaderboard(root / "board")
    return {"board": root / "board", "entries": {e["method"]: e for e in entries}}


def _easy(entry, split, metric):
    return entry["metrics"][split]["by_difficulty"]["easy"][metric]


def test_entries_of_the_papers_rule_are_restated_over_the_boards_classes(paper_board):
    entries = paper_board["entries"]
    mtr = entries["mtr"]
    assert mtr["metrics"]["test_unseen"]["headline_classes"] == ["easy", "medium", "hard"]
    assert mtr["metrics"]["test_seen"]["headline_classes"] == ["easy", "medium"]
    readme = (paper_board["board"] / "README.md").read_text()
    rows = {r[0]: r for r in _table_rows(readme, "## toy-synth v1 · Closed world")}
    ref_seen = {m: _easy(mtr, "test_seen", m) for m in GAP_METRICS}
    for method, entry in entries.items():
        row = rows[entry["display_name"]]
        for cell, (split, metric) in zip(
            row[1:7], [(s, m) for s in ("test_seen", "test_unseen") for m in GAP_METRICS]
        ):
            # The board's value: the entry's own easy-class mean, marked, without the seed spread.
            value = _easy(entry, split, metric)
            assert cell.strip("*").startswith(f"{value:.3f}{RESTATED} (") and "±" not in cell
            if not (method == "mtr" and split == "test_seen"):
                assert f"({_pct(value / ref_seen[metric] - 1)})" in cell
        own = sum(_easy(entry, "test_unseen", m) / _easy(entry, "test_seen", m) - 1 for m in GAP_METRICS) / 3
        assert row[8] == f"{_pct(own)}{RESTATED}"  # no interval: the entry's was over other classes
    assert f"{RESTATED} Restated over these classes" in readme
    # The paper's own rule renders the entries as they are.
    boards = build_boards(list(entries.values()), rule="paper")
    row = next(r for r in boards[0].rows if r.method == "mtr")
    assert (
        not row.any_restated
        and row.value("test_unseen", "min_ade") == mtr["metrics"]["test_unseen"]["headline"]["min_ade"]
    )
    assert row.own_gap_ci == mtr["gap"]["ci"]
    page = (paper_board["board"] / "index.html").read_text()
    assert 'class="restated"' in page and 'id="cls-toy-synth-v1-closed_world"' in page
    tables = parse_page(page).tables["tbl-toy-synth-v1-closed_world"]
    cells = {c["key"]: c for m, cells in tables["rows"] if m == "kalman" for c in cells}
    assert float(cells["unseen_min_fde"]["sort"]) == _easy(entries["kalman"], "test_unseen", "min_fde")


def test_a_board_without_a_qualifying_class_shows_no_number(world, tmp_path):
    render_leaderboard(world["board"], tmp_path, min_class_agents=1000)
    readme = (tmp_path / "README.md").read_text()
    assert "No difficulty class qualifies for the balanced headline" in readme
    row = _table_rows(readme, "## toy-synth v1 · Open world")[0]
    assert row[1].startswith("–") and row[4].startswith("–") and row[8].startswith("–")


def test_entries_below_the_reference_budget_are_marked_with_their_budget(world, tmp_path):
    from longcomp_bench.leaderboard.render import BELOW_BUDGET
    from longcomp_bench.leaderboard.schema import REFERENCE_EPOCHS

    board = tmp_path / "board"
    shutil.copytree(world["board"], board)
    entries = _entries(world, "closed_world")
    n_seeds = entries["mtr"]["seeds"]["n"]
    short = {
        "preset": "cpu",
        "epochs": 1,
        "max_steps": 234,
        "epochs_trained": 1,
        "steps": 234,
        "batch_size": 32,
        "n_seeds": n_seeds,
        "device": "cpu",
    }
    full = {
        **short,
        "epochs": REFERENCE_EPOCHS["cpu"],
        "epochs_trained": REFERENCE_EPOCHS["cpu"],
        "max_steps": None,
        "steps": 2340,
    }
    for method, budget in (("mtr", short), ("mtr_both", full)):
        write_entry({**copy.deepcopy(entries[method]), "budget": budget}, board)
    out = render_leaderboard(board)
    readme = out.readme.read_text()
    rows = {r[0]: r for r in _table_rows(readme, "## toy-synth v1 · Closed world")}
    name = {m: entries[m]["display_name"] for m in ("mtr", "mtr_both", "kalman")}
    assert f"{name['mtr']}{BELOW_BUDGET}" in rows
    assert (
        name["mtr_both"] in rows and name["kalman"] in rows
    )  # at the reference budget, or untrained: unmarked
    section = readme.split("## toy-synth v1 · Closed world", 1)[1].split("\n## ", 1)[0]
    note = next(line for line in section.splitlines() if line.startswith(BELOW_BUDGET))
    assert f"{name['mtr']}: cpu preset, 234 steps per seed (1 of 1 epochs, capped at 234 steps)" in note
    assert name["mtr_both"] + ":" not in note
    html = out.html.read_text()
    assert html.count(f"{BELOW_BUDGET} below the reference budget") == 1 and "budget-note" in html
    # The open world's board is untouched.
    assert BELOW_BUDGET not in readme.split("## toy-synth v1 · Open world", 1)[1]
