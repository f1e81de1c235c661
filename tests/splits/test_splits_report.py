from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from splits_testdata import make_agents

from longcomp_bench.splits.build import build_setting
from longcomp_bench.splits.config import SPLITS
from longcomp_bench.splits.report import (
    composition_matrix,
    format_statistics,
    split_statistics,
    write_report,
)


@pytest.fixture(scope="module")
def table():
    return build_setting(
        make_agents(n_scenarios=100, agents_per_scenario=6, n_clusters=5), "open_world"
    ).table


def test_statistics_match_an_independent_pandas_computation(table) -> None:
    df = table.to_pandas()
    stats = split_statistics(table)
    assert stats["agents"] == len(df) and stats["scenarios"] == df.scenario_id.nunique()
    for name in SPLITS:
        part = df[df.split == name]
        s = stats["splits"][name]
        assert s["agents"] == len(part)
        assert s["scenarios"] == part.scenario_id.nunique()
        assert s["ego_contexts"] == part.c_e.nunique() and s["social_contexts"] == part.c_s.nunique()
        assert s["pairs"] == len(part.groupby(["c_e", "c_s"]))
        defined = part.kalman_mean[part.kalman_mean >= 0]
        assert s["kalman_mean"] == pytest.approx(defined.mean(), abs=1e-6)
        assert sum(s["difficulty_classes"].values()) == len(part)
    ratio = stats["splits"]["test_unseen"]["kalman_mean"] / stats["splits"]["val"]["kalman_mean"]
    assert stats["difficulty_ratio"]["test_unseen_vs_val"] == pytest.approx(ratio, abs=1e-5)
    per_scenario = df.groupby("scenario_id").split.nunique()
    assert stats["scenarios_shared"]["multiple_splits"] == int((per_scenario > 1).sum())
    both = df.groupby("scenario_id").split.agg(lambda s: {"train", "test_unseen"} <= set(s))
    assert stats["scenarios_shared"]["by_split_pair"]["train|test_unseen"] == int(both.sum())
    assert stats["seen_pairs"] + stats["unseen_pairs"] == stats["pairs"]
    absent = set(df.c_e) - set(df[df.split == "train"].c_e)
    assert stats["contexts_absent_from_train"]["ego"] == len(absent)
    json.dumps(stats, allow_nan=False)


def test_format_and_matrix(table) -> None:
    text = format_statistics(split_statistics(table), title="toy")
    assert text.splitlines()[0] == "toy" and "test_unseen" in text and "Kalman difficulty vs val" in text
    ego, soc, counts, unseen = composition_matrix(table)
    assert counts.sum() == table.num_rows and counts.shape == (len(ego), len(soc))
    df = table.to_pandas()
    u = df[df.split == "test_unseen"]
    assert unseen.sum() == len(u.groupby(["c_e", "c_s"]))
    assert np.all(counts[unseen] > 0)


def test_write_report(table, tmp_path: Path) -> None:
    stats_path, fig_path = write_report(table, tmp_path, "toy_open_world")
    assert json.loads(stats_path.read_text())["agents"] == table.num_rows
    assert fig_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_manifests(table) -> None:
    from longcomp_bench.splits.report import compare_manifests

    same = compare_manifests(table, table)
    assert same["same_agents"] and same["split_agreement"] == 1.0 and same["kalman_mean_max_abs_diff"] == 0.0
    split = table.column("split").to_pylist()
    flipped = ["val" if s == "train" else s for s in split]
    other = table.set_column(3, table.schema.field("split"), pa.array(flipped)).slice(5)
    cmp = compare_manifests(table, other)
    assert not cmp["same_agents"] and cmp["only_in_a"] == 5 and cmp["agents"] == table.num_rows - 5
    expected = np.mean(np.array(split[5:]) != "train")
    assert cmp["split_agreement"] == pytest.approx(expected, abs=1e-6)
    assert cmp["c_e_agreement"] == 1.0
