"""The frozen longcomp-synth v2 benchmark: its promises, and its regeneration with the shipped model.

v2 ships the context model that labelled it. Regenerating any part of it with that model must
give the same contexts on any CPU: at least 99.9% of the ``c_e`` / ``c_s`` labels and at least
99.5% of the split assignments. Labels, and the seen/unseen status they imply, are per agent, so a
sample of the database checks them within the test budget: the first ``SAMPLE_SCENARIOS``
scenarios are generated, characterized and labelled here, and compared agent by agent with the
manifests. The whole chain (about half an hour on two cores) runs with
``LONGCOMP_FULL_FROZEN=1``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from longcomp_bench import load_split
from longcomp_bench.contexts.pipeline import label_features
from longcomp_bench.evaluation.stratify import MIN_CLASS_AGENTS
from longcomp_bench.features import FeatureConfig
from longcomp_bench.features.pipeline import characterize_database
from longcomp_bench.features.store import read_features
from longcomp_bench.frozen import compare_to_frozen, recipe, regenerate
from longcomp_bench.splits.config import SplitConfig
from longcomp_bench.splits.context_model import load_context_model
from longcomp_bench.splits.invariants import check_manifest_invariants
from longcomp_bench.synth import write_synthetic_database

V2 = recipe("longcomp-synth", "2")
SETTINGS = ("closed_world", "open_world")
SPLITS = ("train", "val", "test_seen", "test_unseen")
SAMPLE_SCENARIOS = 64
LABEL_AGREEMENT = 0.999
SPLIT_AGREEMENT = 0.995
# The issue that defined v2 asks for at least 100 agents per class on both sides, twice the
# evaluator's min_class_agents, so that the headline rule leaves no class out.
CLASS_MINIMUM = 2 * MIN_CLASS_AGENTS


def _setting(setting: str) -> pa.Table:
    return pa.concat_tables([load_split(setting, name, V2.dataset, V2.version).manifest for name in SPLITS])


def _keys(table: pa.Table) -> np.ndarray:
    sid = np.asarray(table.column("scenario_id").to_pylist(), dtype=str)
    tid = np.asarray(table.column("track_id").to_pylist()).astype(str)
    return np.char.add(np.char.add(sid, "/"), tid)


def test_v2_is_the_default_version_and_v1_stays_loadable() -> None:
    assert str(load_split("closed_world", "train").card["version"]) == "2"
    assert str(load_split("closed_world", "train", version="1").card["version"]) == "1"


@pytest.mark.parametrize("setting", SETTINGS)
def test_the_manifests_partition_the_agents_without_leakage(setting: str) -> None:
    whole = _setting(setting)
    card = load_split(setting, "train", V2.dataset, V2.version).card
    keys = _keys(whole)
    assert len(np.unique(keys)) == len(keys) == card["source"]["agents"]
    assert check_manifest_invariants(whole, setting)
    assert card["context_model"]["files"], "v2 ships its context model"


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("split", ("test_seen", "test_unseen"))
def test_every_difficulty_class_holds_enough_agents_in_both_test_splits(setting: str, split: str) -> None:
    classes = (
        load_split(setting, split, V2.dataset, V2.version).manifest.column("difficulty_class").to_pylist()
    )
    counts = {c: classes.count(c) for c in ("easy", "medium", "hard")}
    assert min(counts.values()) >= CLASS_MINIMUM, counts


def test_the_settings_hold_out_matched_fractions() -> None:
    fractions = {
        s: len(load_split(s, "test_unseen", V2.dataset, V2.version)) / len(_setting(s)) for s in SETTINGS
    }
    target = SplitConfig().test_unseen_fraction
    assert abs(fractions["closed_world"] - fractions["open_world"]) <= target / 5, fractions


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The first SAMPLE_SCENARIOS scenarios of v2, characterized and labelled with the shipped model."""
    work = tmp_path_factory.mktemp("v2_sample")
    db = write_synthetic_database(work / "db", SAMPLE_SCENARIOS, seed=V2.synth_seed, config=V2.synth_config)
    features = characterize_database(db, work / "features", FeatureConfig(), agents=V2.agents)
    contexts = label_features(
        features, work / "contexts", progress=False, model=load_context_model(V2.dataset, V2.version)
    )
    return features, contexts


def test_a_sample_regenerates_its_agents_labels_and_splits_with_the_shipped_model(
    sample: tuple[Path, Path],
) -> None:
    features, contexts = sample
    labels = pq.read_table(contexts)
    mine = _keys(labels)
    assert len(mine) == len(read_features(features).track_id) > 300
    for setting in SETTINGS:
        whole = _setting(setting)
        keys = _keys(whole)
        in_sample = np.isin(
            np.asarray(whole.column("scenario_id").to_pylist(), dtype=str),
            np.unique(np.asarray(labels.column("scenario_id").to_pylist(), dtype=str)),
        )
        # The same agents: the sample's scenarios contribute exactly these agents to the manifests.
        assert sorted(keys[in_sample]) == sorted(mine)
        order = {k: i for i, k in enumerate(keys)}
        rows = np.array([order[k] for k in mine])
        agree = {}
        for axis in ("c_e", "c_s"):
            shipped = np.asarray(whole.column(axis).to_pylist(), dtype=str)[rows]
            agree[axis] = float(np.mean(shipped == np.asarray(labels.column(axis).to_pylist(), dtype=str)))
        assert min(agree.values()) >= LABEL_AGREEMENT, (setting, agree)
        # The split an agent's regenerated composition implies (held out or seen, as the manifest
        # assigns that composition), against the split the manifest gives the agent.
        split = np.asarray(whole.column("split").to_pylist(), dtype=str)
        pair = np.char.add(
            np.char.add(np.asarray(whole.column("c_e").to_pylist(), dtype=str), "|"),
            np.asarray(whole.column("c_s").to_pylist(), dtype=str),
        )
        unseen_pairs = set(pair[split == "test_unseen"])
        seen_pairs = set(pair[split != "test_unseen"])
        regenerated = np.char.add(
            np.char.add(np.asarray(labels.column("c_e").to_pylist(), dtype=str), "|"),
            np.asarray(labels.column("c_s").to_pylist(), dtype=str),
        )
        implied = np.array(
            [
                ("test_unseen" if p in unseen_pairs else "seen" if p in seen_pairs else "?")
                for p in regenerated
            ]
        )
        actual = np.where(split[rows] == "test_unseen", "test_unseen", "seen")
        assert float(np.mean(implied == actual)) >= SPLIT_AGREEMENT, setting


@pytest.mark.skipif(
    os.environ.get("LONGCOMP_FULL_FROZEN") != "1",
    reason="the whole v2 chain takes about half an hour; set LONGCOMP_FULL_FROZEN=1",
)
def test_regenerating_v2_with_the_shipped_model_reproduces_the_manifests(tmp_path: Path) -> None:
    splits = regenerate(V2, tmp_path / "work", workers=2, progress=False)
    for setting, report in compare_to_frozen(splits, V2).items():
        assert report["same_agents"], setting
        assert min(report["c_e_agreement"], report["c_s_agreement"]) >= LABEL_AGREEMENT, (setting, report)
        assert report["split_agreement"] >= SPLIT_AGREEMENT, (setting, report)


def test_the_recipe_names_the_generator_and_the_fitting_procedure() -> None:
    synth, _, label, splits = V2.commands("work")
    assert "--generator v2" in synth and "--scenarios 10000" in synth
    assert "--fits 3" in label and "--dec-init anchor" in label and "--max-fit-agents 10000" in label
    assert "--version 2" in splits
    assert (
        V2.regeneration_commands("work")[2]
        == "longcomp label work/features --out work/contexts --model longcomp-synth/v2"
    )
    card = load_split("closed_world", "train", V2.dataset, V2.version).card
    assert card["source"]["scenarios"] == V2.scenarios
