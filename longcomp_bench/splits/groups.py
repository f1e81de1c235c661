"""The same physical agent in overlapping windows of one log: grouped so no split leaks into another.

A long log (a ScenarioNet 20 s WOMD log, a nuScenes scene) cut into 91-step windows with a stride
below 91 steps yields windows that share steps, and a track seen in two of them is the same agent
at overlapping times. Were one window in ``train`` and the other in a test split, the model would
have trained on part of the test trajectory. So the split construction treats the windows of one
track of one log that overlap (directly or through a chain of overlapping windows) as one
*group*:

* the uniform draw deals whole groups to train, val and test_seen (``assign_splits``), and the
  train repair moves whole groups;
* a group with agents in held-out (unseen) pairs and agents in seen pairs cannot be split either
  way without moving a pair, so its unseen members are left out of the manifest (counted in the
  card as ``overlap.dropped_unseen``), and the seen ones stay.

Window provenance comes from the scenario database (``extra_metadata["window"]``, written by
``longcomp_bench.io.windowing``; its ``source_id`` and ``start``, and the window's length). A
scenario that is not a window is its own source, so every agent of it is its own group and
nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from longcomp_bench.typing import Int64Array, StrArray

WINDOW_KEY = "window"  # metadata key of a window's provenance (io.windowing.WINDOW_KEY)


@dataclass(frozen=True)
class WindowSources:
    """Per scenario: the log it was cut from, its start step there and its length in steps."""

    source_id: dict[str, str]
    start: dict[str, int]
    length: dict[str, int]

    @property
    def has_windows(self) -> bool:
        """Whether some scenarios are windows cut from a longer source scenario."""
        return any(self.source_id[s] != s for s in self.source_id)


def window_sources(db: Any, scenario_ids: StrArray) -> WindowSources:
    """The provenance of ``scenario_ids`` in the database ``db`` (a ``ScenarioDatabase``).

    Read from its summary metadata: no scenario file is opened when the database has a summary.
    """
    source, start, length = {}, {}, {}
    for sid in np.unique(np.asarray(scenario_ids, dtype=str)).tolist():
        meta = db.summary(sid)
        window = meta.get(WINDOW_KEY)
        steps = int(meta.get("track_length") or 0)
        if isinstance(window, dict) and "source_id" in window:
            source[sid], start[sid], length[sid] = str(window["source_id"]), int(window["start"]), steps
        else:
            source[sid], start[sid], length[sid] = sid, 0, steps
    return WindowSources(source, start, length)


def overlap_groups(scenario_id: StrArray, track_id: Int64Array, sources: WindowSources | None) -> Int64Array:
    """(N,) group index of every agent: equal for the same track of one log in overlapping windows.

    Two windows of one log overlap when their start steps differ by less than the earlier
    window's length; overlap is chained (w0 ~ w20 ~ w40 form one group even if w0 and w40 do not
    share a step). Without ``sources``, every agent is its own group.
    """
    n = len(scenario_id)
    if sources is None or n == 0:
        return np.arange(n, dtype=np.int64)
    sid = np.asarray(scenario_id, dtype=str)
    unique, inverse = np.unique(sid, return_inverse=True)
    src_names, src_code = np.unique([sources.source_id[s] for s in unique.tolist()], return_inverse=True)
    src = src_code[inverse]
    start = np.array([sources.start[s] for s in unique.tolist()], dtype=np.int64)[inverse]
    length = np.array([sources.length[s] for s in unique.tolist()], dtype=np.int64)[inverse]
    tid = np.asarray(track_id, dtype=np.int64)
    order = np.lexsort((start, tid, src))
    same_track = np.zeros(n, dtype=bool)
    same_track[1:] = (src[order][1:] == src[order][:-1]) & (tid[order][1:] == tid[order][:-1])
    overlaps = np.zeros(n, dtype=bool)
    overlaps[1:] = start[order][1:] - start[order][:-1] < length[order][:-1]
    new_group = ~(same_track & overlaps)
    group = np.empty(n, dtype=np.int64)
    group[order] = np.cumsum(new_group) - 1
    return group
