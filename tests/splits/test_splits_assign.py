from __future__ import annotations

import numpy as np
import pytest
from splits_testdata import make_agents

from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.assign import SPLIT_CODE, agent_keys, assign_splits, seen_split_sizes, splitmix64
from longcomp_bench.splits.config import SplitConfig

MASK64 = (1 << 64) - 1


def reference_splitmix64(x: int) -> int:
    z = (x + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def test_splitmix64_matches_reference() -> None:
    xs = [0, 1, 12345, MASK64, 2**63]
    got = splitmix64(np.array(xs, dtype=np.uint64))
    assert [int(v) for v in got] == [reference_splitmix64(x) for x in xs]
    assert int(got[0]) == 0xE220A8397B1DCDAF  # first output of the SplitMix64 generator seeded with 0


def test_keys_depend_on_identity_and_seed_only() -> None:
    sid = np.array(["a", "a", "b"])
    tid = np.array([1, 2, 1], dtype=np.int64)
    k = agent_keys(sid, tid, 0)
    assert len(set(k.tolist())) == 3
    perm = np.array([2, 0, 1])
    np.testing.assert_array_equal(agent_keys(sid[perm], tid[perm], 0), k[perm])
    assert not np.array_equal(agent_keys(sid, tid, 1), k)


def test_sizes_and_uniformity() -> None:
    agents = make_agents(n_scenarios=250, agents_per_scenario=8)
    n = len(agents)
    unseen = np.zeros(n, dtype=bool)
    unseen[::7] = True
    config = SplitConfig()
    a = assign_splits(agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, unseen, config)
    np.testing.assert_array_equal(a.code == SPLIT_CODE["test_unseen"], unseen)
    n_val = (a.code == SPLIT_CODE["val"]).sum()
    n_ts = (a.code == SPLIT_CODE["test_seen"]).sum()
    # The draw deals round(0.1 n) to each; the train repair may only take agents back from them.
    assert n_val <= round(0.1 * n) and n_ts <= round(0.1 * n)
    assert (round(0.1 * n) - n_val) + (round(0.1 * n) - n_ts) == a.repaired.size
    assert np.all(a.code[a.repaired] == SPLIT_CODE["train"])
    # Uniform over the seen agents: the val share of each object type is close to the overall one.
    seen = ~unseen
    for t in np.unique(agents.object_type):
        m = seen & (agents.object_type == t)
        share = (a.code[m] == SPLIT_CODE["val"]).mean()
        assert abs(share - n_val / seen.sum()) < 0.06


def test_row_order_does_not_matter_and_seed_does() -> None:
    agents = make_agents(n_scenarios=60, agents_per_scenario=5)
    unseen = np.zeros(len(agents), dtype=bool)
    unseen[:40] = True
    a = assign_splits(agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, unseen, SplitConfig())
    perm = np.random.default_rng(3).permutation(len(agents))
    b = assign_splits(
        agents.scenario_id[perm],
        agents.track_id[perm],
        agents.c_e[perm],
        agents.c_s[perm],
        unseen[perm],
        SplitConfig(),
    )
    np.testing.assert_array_equal(b.code, a.code[perm])
    c = assign_splits(
        agents.scenario_id, agents.track_id, agents.c_e, agents.c_s, unseen, SplitConfig(seed=7)
    )
    assert not np.array_equal(c.code, a.code)


def test_repair_puts_every_seen_context_into_train() -> None:
    # Context "rare" has one seen agent; with 60% of agents in val + test_seen it often misses train.
    n = 50
    sid = np.array([f"s{i // 5}" for i in range(n)])
    tid = np.arange(n, dtype=np.int64) % 5
    c_e = np.array(["common"] * (n - 1) + ["rare"])
    c_s = np.array(["x"] * n)
    unseen = np.zeros(n, dtype=bool)
    unseen[:5] = True
    config_kw = dict(test_unseen_fraction=0.1, val_fraction=0.3, test_seen_fraction=0.3)
    repaired_any = False
    for seed in range(20):
        a = assign_splits(sid, tid, c_e, c_s, unseen, SplitConfig(seed=seed, **config_kw))
        assert a.code[-1] == SPLIT_CODE["train"]
        if a.repaired.size:
            repaired_any = True
            assert a.repaired.tolist() == [n - 1]
    assert repaired_any


def test_train_cannot_be_empty() -> None:
    assert seen_split_sizes(100, 85, SplitConfig()) == (65, 10, 10)
    with pytest.raises(ConfigError, match="train"):
        seen_split_sizes(100, 20, SplitConfig())
