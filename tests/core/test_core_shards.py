"""Resumable shards: reuse only what was built from the same inputs; rebuild, and say so, otherwise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.core.shards import (
    MARKER_FORMAT,
    Fingerprint,
    finished_info,
    marker_path,
    plan_shards,
    read_marker,
    run_shard,
    write_marker,
)


def test_plan_covers_every_item_once_in_order() -> None:
    plan = plan_shards(10, 4)
    assert [list(r) for r in plan] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert plan_shards(0, 3) == []
    with pytest.raises(ValueError):
        plan_shards(3, 0)


def test_fingerprint_pins_file_content_and_name_but_not_location(tmp_path: Path) -> None:
    a, b = tmp_path / "a" / "x.pkl", tmp_path / "b" / "x.pkl"
    for p in (a, b):
        p.parent.mkdir()
        p.write_bytes(b"same bytes")

    def fp(*paths: Path, config: object = None) -> str:
        return Fingerprint("test", 1, config).add_files(paths).hexdigest()

    assert fp(a) == fp(b)  # a moved database resumes
    b.write_bytes(b"same bytez")  # same size, other content
    assert fp(a) != fp(b)
    renamed = tmp_path / "a" / "y.pkl"
    renamed.write_bytes(b"same bytes")
    assert fp(a) != fp(renamed)
    assert fp(a) != fp(a, config={"k": 1}) != fp(a, config={"k": 2})
    assert Fingerprint("test", 1).hexdigest() != Fingerprint("test", 2).hexdigest()
    assert Fingerprint("test", 1).hexdigest() != Fingerprint("other", 1).hexdigest()
    # Labelled, length-prefixed fields: moving bytes between fields changes the digest.
    assert (
        Fingerprint("t", 1).add_text("k", "ab").add_text("k", "c").hexdigest()
        != Fingerprint("t", 1).add_text("k", "a").add_text("k", "bc").hexdigest()
    )
    assert (
        Fingerprint("t", 1).add_array("a", np.zeros(2)).hexdigest()
        != Fingerprint("t", 1).add_array("a", np.zeros(3)).hexdigest()
    )


def test_run_shard_reuses_builds_and_rebuilds_with_a_note(tmp_path: Path) -> None:
    out = tmp_path / "part-00000.bin"
    marker = marker_path(out)
    assert marker.name == "_part-00000.bin.done.json"
    calls: list[str] = []
    notes: list[str] = []

    def build(content: bytes) -> dict:
        def run() -> dict:
            calls.append(content.decode())
            out.write_bytes(content)
            return {"rows": len(content)}

        return run

    first = run_shard(marker, "f1", build(b"one"), outputs=[out], note=notes.append)
    assert (first.status, first.info, calls, notes) == ("built", {"rows": 3}, ["one"], [])
    assert read_marker(marker) == {"format": MARKER_FORMAT, "fingerprint": "f1", "info": {"rows": 3}}
    again = run_shard(marker, "f1", build(b"two"), outputs=[out], note=notes.append)
    assert (again.status, again.info, calls) == ("reused", {"rows": 3}, ["one"])
    changed = run_shard(marker, "f2", build(b"three"), outputs=[out], label="shard 0", note=notes.append)
    assert (changed.status, changed.info, out.read_bytes()) == ("rebuilt", {"rows": 5}, b"three")
    assert notes == [
        "shard 0: rebuilding it, as its inputs, configuration or format changed since it was built"
    ]
    out.unlink()  # the marker matches, the output is gone: rebuilt
    assert run_shard(marker, "f2", build(b"four"), outputs=[out], note=notes.append).status == "rebuilt"
    assert "output is missing" in notes[-1]


def test_an_interrupted_rebuild_leaves_no_marker(tmp_path: Path) -> None:
    marker = tmp_path / "_m.done.json"
    write_marker(marker, "old", {"rows": 1})

    def crash() -> dict:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_shard(marker, "new", crash, note=lambda _: None)
    assert not marker.exists()
    assert finished_info(marker, "old") is None


def test_markers_of_another_format_are_stale(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "_m.done.json"
    marker.write_text(json.dumps({"fingerprint": "f", "rows": 3}))  # an older layout
    assert read_marker(marker) is None
    assert run_shard(marker, "f", lambda: {"rows": 4}, label="old shard").status == "rebuilt"
    assert "old shard: rebuilding it" in capsys.readouterr().err
    marker.write_text("{not json")
    assert read_marker(marker) is None
