"""Agent keys: the hashed index (collisions included) and the label encoding against plain numpy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from longcomp_bench.errors import AgentKeyError, LongCompError
from longcomp_bench.evaluation import keys
from longcomp_bench.evaluation.keys import AgentIndex, encode_labels


def _keys(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    scenario_id = np.array([f"{s:016x}" for s in rng.integers(0, 2**40, n // 4 + 1)])[
        rng.integers(0, n // 4 + 1, n)
    ]
    track_id = rng.integers(0, 3000, n).astype(np.int64)
    unique = np.unique(np.char.add(scenario_id, track_id.astype(str)), return_index=True)[1]
    return scenario_id[np.sort(unique)], track_id[np.sort(unique)]


def _lookup_by_dict(ref_sid, ref_tid, sid, tid) -> np.ndarray:
    table = {(s, int(t)): i for i, (s, t) in enumerate(zip(ref_sid.tolist(), ref_tid.tolist()))}
    return np.array([table.get((s, int(t)), -1) for s, t in zip(sid.tolist(), tid.tolist())], dtype=np.int64)


@pytest.mark.parametrize("force_exact", [False, True])
def test_lookup_matches_a_dictionary_for_present_and_absent_agents(monkeypatch, force_exact):
    ref_sid, ref_tid = _keys(3000, seed=1)
    index = AgentIndex(ref_sid, ref_tid)
    if force_exact:
        index._build_exact()
    rng = np.random.default_rng(2)
    pick = rng.integers(0, len(ref_sid), 2000)
    sid, tid = ref_sid[pick].copy(), ref_tid[pick].copy()
    tid[:300] += 5000  # unknown track of a known scenario
    sid[300:500] = "ffffffffffffffff"  # unknown scenario
    got = index.lookup(sid, tid)
    np.testing.assert_array_equal(got, _lookup_by_dict(ref_sid, ref_tid, sid, tid))
    assert (got[:500] == -1).all() and (got[500:] == pick[500:]).all()


def _ignore_scenarios(monkeypatch):
    """Make every string hash to 0, so that keys differing only in their scenario collide."""
    monkeypatch.setattr(keys, "_string_digest", lambda values: np.zeros(len(values), dtype=np.uint64))


def test_a_hash_collision_between_reference_keys_falls_back_to_exact_codes(monkeypatch):
    _ignore_scenarios(monkeypatch)
    sid = np.array(["a", "b", "c", "a"])
    tid = np.array([1, 1, 1, 2], dtype=np.int64)
    index = AgentIndex(sid, tid)
    assert not index._hashed
    np.testing.assert_array_equal(
        index.lookup(np.array(["c", "a", "b", "d"]), np.array([1, 2, 1, 1])), [2, 3, 1, -1]
    )


def test_a_colliding_query_is_not_found(monkeypatch):
    _ignore_scenarios(monkeypatch)
    index = AgentIndex(np.array(["a", "b"]), np.array([1, 2], dtype=np.int64))
    assert index._hashed  # distinct track ids: distinct hashes even without the scenario
    # ("z", 1) hashes like ("a", 1) but is another agent.
    np.testing.assert_array_equal(index.lookup(np.array(["z", "b"]), np.array([1, 2])), [-1, 1])


def test_duplicate_reference_keys_are_rejected():
    with pytest.raises(ValueError, match="1 duplicate agent keys"):
        AgentIndex(np.array(["a", "b", "a"]), np.array([1, 1, 1], dtype=np.int64))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.sampled_from(["", "a", "VEHICLE/0", "VEHICLE/10", "PEDESTRIAN/3", "ü/ß", "x" * 17, "b\x00c"]),
        min_size=0,
        max_size=60,
    )
)
def test_encode_labels_equals_np_unique(labels):
    values = np.array(labels, dtype=str)
    names, codes = encode_labels(values)
    ref_names, ref_inverse = np.unique(values, return_inverse=True)
    np.testing.assert_array_equal(names, ref_names)
    np.testing.assert_array_equal(codes, ref_inverse.reshape(-1))
    assert codes.dtype == np.int64


def test_encode_labels_finds_labels_the_sample_missed_and_takes_integers(monkeypatch):
    monkeypatch.setattr(keys, "_LABEL_SAMPLE", 4)  # sample every 3rd value of 12
    values = np.array(["VEHICLE/1", "CYCLIST/1", "VEHICLE/1", "VEHICLE/1", "PEDESTRIAN/2", "VEHICLE/1"] * 2)
    names, codes = encode_labels(values)
    ref_names, ref_inverse = np.unique(values, return_inverse=True)
    np.testing.assert_array_equal(names, ref_names)
    np.testing.assert_array_equal(codes, ref_inverse)
    names, codes = encode_labels(np.array([7, 3, 7, 5]))
    np.testing.assert_array_equal(names, [3, 5, 7])
    np.testing.assert_array_equal(codes, [2, 0, 2, 1])


@pytest.mark.parametrize("force_exact", [False, True])
def test_a_repeated_key_is_an_agent_key_error_naming_the_table(monkeypatch, force_exact):
    if force_exact:  # every key hashes alike: the exact fallback must find the repeat too
        monkeypatch.setattr(keys, "_key_digest", lambda sid, tid: np.zeros(len(sid), dtype=np.uint64))
    sid = np.array(["a", "b", "a"])
    tid = np.array([1, 2, 1], dtype=np.int64)
    with pytest.raises(AgentKeyError, match=r"feature table: 1 duplicate agent keys") as caught:
        AgentIndex(sid, tid, source="feature table")
    assert isinstance(caught.value, LongCompError) and isinstance(caught.value, ValueError)
