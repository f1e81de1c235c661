"""Agent identities: vectorised lookup of (scenario_id, track_id) keys, duplicates, and readable ids.

Every agent in a manifest, a ground-truth cache and a submission is named by the pair
(scenario_id, track_id). Lookups run on sorted integer codes with ``np.searchsorted``, never with a
per-agent Python loop.
"""

from __future__ import annotations

import hashlib
from typing import Final

import numpy as np

from longcomp_bench.typing import BoolArray, Int64Array, IntArray, StrArray

MAX_NAMED_AGENTS: Final = 5  # agents quoted by name in an error message


def describe_agents(scenario_id: StrArray, track_id: IntArray, limit: int = MAX_NAMED_AGENTS) -> str:
    """The first ``limit`` agents as ``(scenario_id, track_id)`` text, for error messages.

    Args:
        scenario_id: (M,) scenario ids.
        track_id: (M,) track ids.
        limit: most agents quoted.

    Returns:
        e.g. ``"(ee51a0, 625), (ee51a0, 626), ..."``; "..." marks that more exist.
    """
    shown = [f"({s}, {int(t)})" for s, t in zip(scenario_id[:limit].tolist(), track_id[:limit].tolist())]
    more = ", ..." if len(scenario_id) > limit else ""
    return ", ".join(shown) + more


def _codes(values: np.ndarray, vocabulary: np.ndarray) -> tuple[Int64Array, BoolArray]:
    """Positions of ``values`` in the sorted unique ``vocabulary`` and whether each is present."""
    if len(vocabulary) == 0:
        return np.zeros(len(values), dtype=np.int64), np.zeros(len(values), dtype=bool)
    pos = np.searchsorted(vocabulary, values)
    clipped = np.minimum(pos, len(vocabulary) - 1)
    found = vocabulary[clipped] == values
    return clipped.astype(np.int64), np.asarray(found, dtype=bool)


class AgentIndex:
    """Row lookup for a fixed set of unique agent keys (a manifest or a ground-truth cache).

    Args:
        scenario_id: (N,) scenario ids of the reference agents.
        track_id: (N,) int64 track ids.

    Raises:
        ValueError: if a key occurs twice (callers turn it into their own error type).
    """

    def __init__(self, scenario_id: StrArray, track_id: Int64Array) -> None:
        scenario_id = np.asarray(scenario_id).astype(str)
        track_id = np.asarray(track_id, dtype=np.int64)
        self._scenarios = np.unique(scenario_id)
        self._tracks = np.unique(track_id)
        s_code, _ = _codes(scenario_id, self._scenarios)
        t_code, _ = _codes(track_id, self._tracks)
        if len(self._scenarios) * max(len(self._tracks), 1) >= 2**62:
            raise ValueError("too many distinct scenarios x track ids for 64-bit composite keys")
        composite = s_code * len(self._tracks) + t_code
        order = np.argsort(composite, kind="stable")
        self._sorted = composite[order]
        self._rows = order.astype(np.int64)
        dup = np.flatnonzero(self._sorted[1:] == self._sorted[:-1])
        if dup.size:
            rows = self._rows[dup + 1]
            raise ValueError(
                f"{dup.size} duplicate agent keys, e.g. {describe_agents(scenario_id[rows], track_id[rows])}"
            )
        self.size = len(scenario_id)

    def __len__(self) -> int:
        return self.size

    def lookup(self, scenario_id: StrArray, track_id: IntArray) -> Int64Array:
        """Rows of the queried agents in the reference order; -1 where an agent is not in the set.

        Args:
            scenario_id: (M,) scenario ids.
            track_id: (M,) track ids.

        Returns:
            (M,) int64 row indices, -1 for unknown agents.
        """
        scenario_id = np.asarray(scenario_id).astype(str)
        track_id = np.asarray(track_id, dtype=np.int64)
        s_code, s_found = _codes(scenario_id, self._scenarios)
        t_code, t_found = _codes(track_id, self._tracks)
        composite = s_code * len(self._tracks) + t_code
        rows = np.full(len(scenario_id), -1, dtype=np.int64)
        if self.size == 0:
            return rows
        pos = np.minimum(np.searchsorted(self._sorted, composite), self.size - 1)
        hit = s_found & t_found & (self._sorted[pos] == composite)
        rows[hit] = self._rows[pos[hit]]
        return rows


def duplicate_mask(scenario_id: StrArray, track_id: IntArray) -> BoolArray:
    """(M,) True on every occurrence after the first of a repeated (scenario_id, track_id) key."""
    scenario_id = np.asarray(scenario_id).astype(str)
    track_id = np.asarray(track_id, dtype=np.int64)
    mask = np.zeros(len(scenario_id), dtype=bool)
    if len(scenario_id) < 2:
        return mask
    order = np.lexsort((track_id, scenario_id))
    s, t = scenario_id[order], track_id[order]
    repeat = (s[1:] == s[:-1]) & (t[1:] == t[:-1])
    mask[order[1:][repeat]] = True
    return mask


def repeated_rows(rows: IntArray) -> BoolArray:
    """(M,) True on every occurrence after the first of a repeated integer row index (cheap duplicates)."""
    mask = np.zeros(len(rows), dtype=bool)
    if len(rows) < 2:
        return mask
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    mask[order[1:][sorted_rows[1:] == sorted_rows[:-1]]] = True
    return mask


def key_digest(scenario_id: StrArray, track_id: IntArray) -> str:
    """sha256 hex of an ordered key list: identifies the agents (and their order) of a ground truth."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(np.asarray(track_id, dtype="<i8")).tobytes())
    digest.update("\x00".join(np.asarray(scenario_id).astype(str).tolist()).encode("utf-8"))
    return digest.hexdigest()
