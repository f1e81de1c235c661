"""Resumable shards: plan a job in shards, pin each finished shard to what it was built from.

Every long stage of the package (WOMD conversion, characterization, the ground-truth cache, the
baselines' data caches) splits its work into shards and writes a *done marker* beside each
finished one. A marker holds the shard's *fingerprint*: a sha256 over

* the content of the shard's input files (streamed, by name and sha256; where a file lives does
  not matter, so a moved database still resumes),
* the stage's configuration (canonical JSON),
* a stage-chosen kind and format version, bumped when the code would build other bytes,
* any further values that decide the output (agent keys, manifest hash, arrays).

``run_shard`` reuses a shard only when its marker's fingerprint equals the one computed now and
its outputs exist; a marker with another fingerprint means the inputs changed since the shard
was built, and the shard is rebuilt with a note on stderr, never silently reused. The marker is
written last, atomically (temporary file, then rename), and removed before a rebuild starts, so
an interruption at any point leaves either a finished shard or one that the next run redoes.

Fingerprints are meant to be computed in the worker that builds the shard, so hashing
parallelizes with the work and no process reads a whole database at once.

Typical use, inside a worker::

    fingerprint = (Fingerprint("characterize", 2, config.to_dict())
                   .add_files(shard_input_paths).hexdigest())
    outcome = run_shard(out / "_part-00003.done.json", fingerprint, build, outputs=[part],
                        label=f"{out}: shard 3")
    outcome.info  # what ``build`` returned (or what the marker recorded, when reused)

Standard library and numpy only.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np

from longcomp_bench.core.atomic import atomic_write_text
from longcomp_bench.core.hashing import canonical_json, update_from_array, update_from_file

MARKER_FORMAT: Final = "longcomp-shard-marker/1"
MARKER_SUFFIX: Final = ".done.json"

ShardStatus = Literal["reused", "built", "rebuilt"]


def plan_shards(count: int, per_shard: int) -> list[range]:
    """Consecutive ranges of at most ``per_shard`` items covering ``range(count)``.

    The plan depends only on the two numbers, so a resumed job finds the same shards.

    Raises:
        ValueError: ``per_shard`` below 1 or a negative ``count``.
    """
    if per_shard < 1:
        raise ValueError(f"per_shard must be positive, got {per_shard}")
    if count < 0:
        raise ValueError(f"count must not be negative, got {count}")
    return [range(start, min(start + per_shard, count)) for start in range(0, count, per_shard)]


def marker_path(output: str | os.PathLike[str]) -> Path:
    """The default marker of a shard output: ``_<name>.done.json`` beside it.

    The leading ``_`` makes pyarrow and pandas skip the marker when they read the folder as a
    parquet dataset.
    """
    path = Path(output)
    return path.with_name(f"_{path.name}{MARKER_SUFFIX}")


class Fingerprint:
    """Incremental sha256 over what one shard is built from.

    Every field is written with its label and its length, so no two different field sequences
    give the same bytes. Methods return ``self`` so calls chain.

    Args:
        kind: what builds the shard (``"characterize"``, ``"womd-shard"``, ...).
        version: the format/code version of that builder; bump it when the same inputs would
            now give other output, so shards built by the old code are redone.
        config: the stage's JSON-able configuration (``None`` when it has none).
    """

    def __init__(self, kind: str, version: int | str, config: Any = None) -> None:
        self._digest = hashlib.sha256()
        self._field("kind", kind.encode("utf-8"))
        self._field("version", str(version).encode("utf-8"))
        self._field("config", canonical_json(config).encode("ascii"))

    def _field(self, label: str, data: bytes) -> None:
        self._digest.update(f"{label}\x00{len(data)}\x00".encode())
        self._digest.update(data)

    def add_file(self, path: str | os.PathLike[str], name: str | None = None) -> Fingerprint:
        """A file's name (``name``, default its base name) and content, streamed.

        Raises:
            OSError: the file cannot be read.
        """
        path = Path(path)
        content = hashlib.sha256()
        size = update_from_file(content, path)
        self._field(
            "file", f"{path.name if name is None else name}\x00{size}\x00{content.hexdigest()}".encode()
        )
        return self

    def add_files(self, paths: Iterable[str | os.PathLike[str]]) -> Fingerprint:
        """``add_file`` for each path, in the order given."""
        for path in paths:
            self.add_file(path)
        return self

    def add_text(self, label: str, text: str) -> Fingerprint:
        """A labelled text field (UTF-8)."""
        self._field(label, text.encode("utf-8"))
        return self

    def add_bytes(self, label: str, data: bytes) -> Fingerprint:
        """A labelled field of raw bytes."""
        self._field(label, bytes(data))
        return self

    def add_json(self, label: str, value: Any) -> Fingerprint:
        """A labelled field holding ``value`` as canonical JSON."""
        self._field(label, canonical_json(value).encode("ascii"))
        return self

    def add_array(self, label: str, array: np.ndarray) -> Fingerprint:
        """An array's dtype, shape and bytes (``core.hashing.update_from_array``)."""
        inner = hashlib.sha256()
        update_from_array(inner, array)
        self._field(label, inner.digest())
        return self

    def hexdigest(self) -> str:
        """The hex sha256 over every field added so far."""
        return self._digest.hexdigest()


@dataclass(frozen=True)
class ShardOutcome:
    """What ``run_shard`` did with one shard.

    Attributes:
        status: ``reused`` (finished before, inputs unchanged), ``built`` (no finished shard
            was there) or ``rebuilt`` (a finished shard was there, built from other inputs).
        info: the facts ``build`` returned, as recorded in the marker (JSON values).
    """

    status: ShardStatus
    info: dict[str, Any] = field(default_factory=dict)


def read_marker(marker: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The content of a done marker; None when it is absent, unreadable or of another format."""
    try:
        data = json.loads(Path(marker).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != MARKER_FORMAT:
        return None
    return data


def write_marker(
    marker: str | os.PathLike[str], fingerprint: str, info: Mapping[str, Any] | None = None
) -> None:
    """Write a done marker atomically (temporary file, flushed, then renamed)."""
    payload = {"format": MARKER_FORMAT, "fingerprint": fingerprint, "info": dict(info or {})}
    atomic_write_text(marker, json.dumps(payload, sort_keys=True, indent=1) + "\n")


def finished_info(
    marker: str | os.PathLike[str], fingerprint: str, outputs: Sequence[str | os.PathLike[str]] = ()
) -> dict[str, Any] | None:
    """The recorded info of a shard finished from these very inputs; None when it must be (re)built."""
    data = read_marker(marker)
    if data is None or data.get("fingerprint") != fingerprint:
        return None
    if not all(Path(p).exists() for p in outputs):
        return None
    info = data.get("info")
    return dict(info) if isinstance(info, dict) else {}


def _stderr_note(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run_shard(
    marker: str | os.PathLike[str],
    fingerprint: str,
    build: Callable[[], Mapping[str, Any] | None],
    *,
    outputs: Sequence[str | os.PathLike[str]] = (),
    label: str | None = None,
    note: Callable[[str], None] | None = None,
) -> ShardOutcome:
    """Reuse a finished shard whose inputs are unchanged, else (re)build it and mark it done.

    Args:
        marker: the shard's done marker (``marker_path(output)`` for a one-file shard).
        fingerprint: what the shard is built from, computed now (``Fingerprint``).
        build: writes the shard's outputs (atomically) and returns JSON-able facts to record in
            the marker (row counts, ...); it runs only when the shard is not reusable.
        outputs: files or folders that must exist for the marker to count.
        label: names the shard in the note printed when it is rebuilt (default: the marker).
        note: receives that note (default: printed on stderr).

    Returns:
        What was done, and the recorded facts.
    """
    info = finished_info(marker, fingerprint, outputs)
    if info is not None:
        return ShardOutcome("reused", info)
    marker = Path(marker)
    previous = read_marker(marker)
    stale = marker.exists()
    if stale:
        if previous is not None and previous.get("fingerprint") == fingerprint:
            reason = "its output is missing"
        else:
            reason = "its inputs, configuration or format changed since it was built"
        (note or _stderr_note)(f"{label or marker}: rebuilding it, as {reason}")
        # Removed first: an interruption during the rebuild must not leave a marker behind.
        marker.unlink()
    built = dict(build() or {})
    write_marker(marker, fingerprint, built)
    return ShardOutcome("rebuilt" if stale else "built", built)
