"""Reading the leaderboard page back: its tables, URLs and tags, and the entries' numbers in them."""

from __future__ import annotations

from html.parser import HTMLParser

from longcomp_bench.evaluation.constants import GAP_METRICS


class PageCollector(HTMLParser):
    """Tables (cells' data-sort and text), every tag with a URL attribute, scripts and SVG counts."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, dict] = {}
        self.urls: list[tuple[str, str, str]] = []
        self.tags: dict[str, int] = {}
        self._table: str | None = None
        self._cell: dict | None = None
        self._row: list | None = None
        self.attrs_of: dict[str, dict] = {}

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags[tag] = self.tags.get(tag, 0) + 1
        if "id" in a:
            self.attrs_of[a["id"]] = a
        for key in ("src", "href", "xlink:href", "action", "data"):
            if key in a:
                self.urls.append((tag, key, a[key]))
        if tag == "table":
            self._table = a.get("id")
            self.tables[self._table] = {"keys": [], "rows": []}
        elif tag == "th" and self._table:
            self.tables[self._table]["keys"].append(a.get("data-key"))
        elif tag == "tr" and self._table and "data-method" in a:
            self._row = []
            self.tables[self._table]["rows"].append((a["data-method"], self._row))
        elif tag == "td" and self._row is not None:
            self._cell = {
                "key": a.get("data-key"),
                "sort": a.get("data-sort"),
                "text": "",
                "best": a.get("class") == "best",
            }
            self._row.append(self._cell)

    def handle_endtag(self, tag):
        if tag == "td":
            self._cell = None
        elif tag == "tr":
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell["text"] += data


def parse_page(text: str) -> PageCollector:
    collector = PageCollector()
    collector.feed(text)
    return collector


def check_tables(page: PageCollector, entries: list[dict]) -> None:
    """Every board table holds every entry's headline numbers (sort value and shown text)."""
    for setting in ("closed_world", "open_world"):
        table = page.tables[f"tbl-toy-synth-v1-{setting}"]
        mine = {e["method"]: e for e in entries if e["setting"] == setting}
        assert sorted(m for m, _ in table["rows"]) == sorted(mine)
        for method, cells in table["rows"]:
            by_key = {c["key"]: c for c in cells}
            for split, short in (("test_seen", "seen"), ("test_unseen", "unseen")):
                for metric in GAP_METRICS:
                    value = mine[method]["metrics"][split]["headline"][metric]
                    cell = by_key[f"{short}_{metric}"]
                    assert float(cell["sort"]) == value
                    assert cell["text"].startswith(f"{value:.3f}")
            assert float(by_key["own_gap"]["sort"]) == mine[method]["gap"]["value"]
