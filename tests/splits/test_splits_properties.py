from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from longcomp_bench.errors import ConfigError
from longcomp_bench.splits.agents import SplitAgents
from longcomp_bench.splits.build import build_setting
from longcomp_bench.splits.manifest import manifest_bytes


@st.composite
def agent_tables(draw) -> SplitAgents:
    n = draw(st.integers(60, 240))
    n_e = draw(st.integers(3, 8))
    n_s = draw(st.integers(3, 8))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    c_e = np.array([f"E/{k}" for k in rng.integers(0, n_e, n)])
    c_s = np.array([f"S/{k}" for k in rng.integers(0, n_s, n)])
    kalman = rng.exponential(10.0, size=(n, 3))
    kalman[rng.random(n) < 0.1] = -1.0
    sid = np.array([f"scn{i // 4}" for i in range(n)])
    tid = np.arange(n, dtype=np.int64) % 4
    return SplitAgents.from_arrays(sid, tid, ["VEHICLE"] * n, c_e, c_s, kalman)


def independent_check(setting: str, table) -> None:
    rows = table.to_pylist()
    keys = [(r["scenario_id"], r["track_id"]) for r in rows]
    assert len(keys) == len(set(keys))
    seen_pairs = {(r["c_e"], r["c_s"]) for r in rows if r["split"] != "test_unseen"}
    unseen_pairs = {(r["c_e"], r["c_s"]) for r in rows if r["split"] == "test_unseen"}
    assert unseen_pairs and not seen_pairs & unseen_pairs
    train_e = {r["c_e"] for r in rows if r["split"] == "train"}
    train_s = {r["c_s"] for r in rows if r["split"] == "train"}
    seen_e = {e for e, _ in seen_pairs}
    seen_s = {s for _, s in seen_pairs}
    assert seen_e == train_e and seen_s == train_s  # the train repair
    for e, s in unseen_pairs:
        if setting == "closed_world":
            assert e in train_e and s in train_s
        else:
            assert e not in train_e or s not in train_s


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow]
)
@given(agents=agent_tables(), setting=st.sampled_from(["closed_world", "open_world"]), data=st.data())
def test_built_settings_satisfy_invariants_and_ignore_row_order(
    agents: SplitAgents, setting: str, data
) -> None:
    try:
        built = build_setting(agents, setting)
    except ConfigError:
        assume(False)
        return
    independent_check(setting, built.table)
    perm = np.asarray(data.draw(st.permutations(range(len(agents)))))
    assert manifest_bytes(build_setting(agents.take(perm), setting).table) == manifest_bytes(built.table)
