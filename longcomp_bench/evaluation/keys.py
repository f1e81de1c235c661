"""Agent identities: vectorised lookup of (scenario_id, track_id) keys, duplicates, and readable ids.

Every agent in a manifest, a ground-truth cache and a submission is named by the pair
(scenario_id, track_id). Lookups run on sorted integer codes with ``np.searchsorted``, never with a
per-agent Python loop.
"""

from __future__ import annotations

import hashlib
from typing import Final

import numpy as np

from longcomp_bench.errors import AgentKeyError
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


_HASH_MULTIPLIER: Final = np.uint64(0x9E3779B97F4A7C15)  # odd 64-bit constant: mixes every word
_LABEL_SAMPLE: Final = 4096  # values sampled to guess the distinct labels of a column


def encode_labels(values: np.ndarray) -> tuple[np.ndarray, Int64Array]:
    """``np.unique(values, return_inverse=True)``, fast for the few distinct labels of a manifest.

    ``np.unique`` sorts all N values; for strings that costs tens of milliseconds per 100k.
    Labels (splits, classes, object types, contexts) take a few dozen distinct values, so the
    distinct values of a strided sample are found first, every value is looked up among them by
    binary search, and the values the sample missed (rare labels) are added in a second round.
    Each value is checked to equal the label its code names, so the result is exact.

    Args:
        values: (N,) strings (numpy ``U``, or anything ``astype(str)`` takes) or integers (these
            go to ``np.unique`` directly).

    Returns:
        (G,) sorted distinct values and (N,) int64 codes into them, exactly as ``np.unique``.
    """
    values = np.asarray(values)
    n = len(values)
    if values.dtype.kind in "iub" or n == 0:  # integers sort fast as they are
        names, inverse = np.unique(values, return_inverse=True)
        return names, inverse.reshape(-1).astype(np.int64, copy=False)
    values = values.astype(str, copy=False)
    names = np.unique(values[:: max(1, n // _LABEL_SAMPLE)])
    while True:  # at most twice: the second round knows every label
        codes = np.minimum(np.searchsorted(names, values), len(names) - 1)
        missed = names[codes] != values
        if not missed.any():
            return names, codes.astype(np.int64, copy=False)
        names = np.union1d(names, values[missed])


def _codes(values: np.ndarray, vocabulary: np.ndarray) -> tuple[Int64Array, BoolArray]:
    """Positions of ``values`` in the sorted unique ``vocabulary`` and whether each is present."""
    if len(vocabulary) == 0:
        return np.zeros(len(values), dtype=np.int64), np.zeros(len(values), dtype=bool)
    pos = np.searchsorted(vocabulary, values)
    clipped = np.minimum(pos, len(vocabulary) - 1)
    found = vocabulary[clipped] == values
    return clipped.astype(np.int64), np.asarray(found, dtype=bool)


def _string_digest(values: StrArray) -> np.ndarray:
    """(N,) uint64 hash of each string's fixed-width buffer (equal strings, equal hashes)."""
    n = len(values)
    width = values.dtype.itemsize
    digest = np.zeros(n, dtype=np.uint64)
    if n == 0 or width == 0:
        return digest
    words = np.ascontiguousarray(values).view(np.uint8).reshape(n, width)
    words = words.view(np.uint64) if width % 8 == 0 else words.view(np.uint32)
    for column in words.T:  # a loop over the words of one string (a handful), not over values
        digest *= _HASH_MULTIPLIER
        digest += column
    return digest


def _key_digest(scenario_id: StrArray, track_id: Int64Array) -> np.ndarray:
    """(N,) uint64 hash of each (scenario_id, track_id) key."""
    digest = _string_digest(scenario_id)
    digest *= _HASH_MULTIPLIER
    digest += track_id.view(np.uint64)
    # A final mix (xor-shift, multiply) so that keys of one scenario do not hash to neighbours.
    digest ^= digest >> np.uint64(29)
    digest *= _HASH_MULTIPLIER
    digest ^= digest >> np.uint64(32)
    return digest


class AgentIndex:
    """Row lookup for a fixed set of unique agent keys (a manifest or a ground-truth cache).

    Keys are hashed to uint64 and the hashes sorted, so a lookup is an integer binary search
    plus one comparison of the found keys with the queried ones (an exact check: a hash
    collision can never return a wrong row). Should two reference keys share a hash, the index
    falls back to sorted integer codes of the scenario ids and track ids (exact, slower).

    Args:
        scenario_id: (N,) scenario ids of the reference agents.
        track_id: (N,) int64 track ids.
        source: what the keys belong to (``"ground truth"``, ``"features"``, a file), for messages.

    Raises:
        AgentKeyError: a key occurs twice (a ``ValueError``: callers may turn it into their own
            error type).
    """

    def __init__(self, scenario_id: StrArray, track_id: Int64Array, source: str = "agent table") -> None:
        scenario_id = np.asarray(scenario_id).astype(str, copy=False)
        track_id = np.asarray(track_id, dtype=np.int64)
        self.size = len(scenario_id)
        self._scenario_id, self._track_id = scenario_id, track_id
        self._source = source
        digest = _key_digest(scenario_id, track_id)
        order = np.argsort(digest, kind="stable")
        self._rows = order.astype(np.int64)
        self._sorted = digest[order]
        self._hashed = True
        same = np.flatnonzero(self._sorted[1:] == self._sorted[:-1])
        if same.size:
            a, b = self._rows[same], self._rows[same + 1]
            dup = (scenario_id[a] == scenario_id[b]) & (track_id[a] == track_id[b])
            if dup.any():
                rows = b[dup]
                raise AgentKeyError(
                    f"{source}: {int(dup.sum())} duplicate agent keys, e.g. {describe_agents(scenario_id[rows], track_id[rows])}"
                )
            self._build_exact()  # distinct keys sharing a hash: exact codes instead

    def _build_exact(self) -> None:
        """Sorted composite integer codes of (scenario, track): exact, with string sorts."""
        self._hashed = False
        self._scenarios = np.unique(self._scenario_id)
        self._tracks = np.unique(self._track_id)
        s_code, _ = _codes(self._scenario_id, self._scenarios)
        t_code, _ = _codes(self._track_id, self._tracks)
        if len(self._scenarios) * max(len(self._tracks), 1) >= 2**62:
            raise AgentKeyError(
                f"{self._source}: too many distinct scenarios x track ids for 64-bit composite keys"
            )
        composite = s_code * len(self._tracks) + t_code
        order = np.argsort(composite, kind="stable")
        self._sorted = composite[order]
        self._rows = order.astype(np.int64)
        # Equal keys are neighbours here, whatever the hashes did: the exact duplicate check.
        repeat = self._rows[1:][self._sorted[1:] == self._sorted[:-1]]
        if repeat.size:
            raise AgentKeyError(
                f"{self._source}: {repeat.size} duplicate agent keys, e.g. "
                f"{describe_agents(self._scenario_id[repeat], self._track_id[repeat])}"
            )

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
        scenario_id = np.asarray(scenario_id).astype(str, copy=False)
        track_id = np.asarray(track_id, dtype=np.int64)
        rows = np.full(len(scenario_id), -1, dtype=np.int64)
        if self.size == 0:
            return rows
        if self._hashed:
            query = _key_digest(scenario_id, track_id)
            pos = np.minimum(np.searchsorted(self._sorted, query), self.size - 1)
            found = self._rows[pos]
            # Reference hashes are distinct, so the found row is the only candidate for the key.
            hit = (
                (self._sorted[pos] == query)
                & (self._track_id[found] == track_id)
                & (self._scenario_id[found] == scenario_id)
            )
            rows[hit] = found[hit]
            return rows
        s_code, s_found = _codes(scenario_id, self._scenarios)
        t_code, t_found = _codes(track_id, self._tracks)
        composite = s_code * len(self._tracks) + t_code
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
