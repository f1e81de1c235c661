"""The package's text cites pages of ``docs/`` for its choices, never a reference sheet it does not ship."""

from __future__ import annotations

import re
from pathlib import Path

import longcomp_bench

PACKAGE_ROOT = Path(longcomp_bench.__file__).parent
DOCS = PACKAGE_ROOT.parent / "docs"
# "algorithms.md", "the algorithms sheet", "section 8 of ...": a document outside the repository.
OUTSIDE_REFERENCE = re.compile(r"algorithms(\.md| sheet)|\bsection \d", re.IGNORECASE)
DOCS_CITATION = re.compile(r"docs/([\w-]+\.md)")


def _sources() -> list[Path]:
    return sorted(PACKAGE_ROOT.rglob("*.py"))


def test_no_module_cites_a_reference_sheet_outside_the_repository():
    offenders = [
        f"{p.relative_to(PACKAGE_ROOT)}:{i}"
        for p in _sources()
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if OUTSIDE_REFERENCE.search(line)
    ]
    assert offenders == []


def test_every_cited_docs_page_exists():
    if not DOCS.is_dir():  # an installed wheel ships no docs
        return
    cited = {m.group(1) for p in _sources() for m in DOCS_CITATION.finditer(p.read_text(encoding="utf-8"))}
    assert cited and sorted(c for c in cited if not (DOCS / c).is_file()) == []
