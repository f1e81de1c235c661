"""The context stage on a real WOMD scenario (skipped when the sample is absent)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.contexts import ContextFallbackWarning, ContextModel, fit_contexts


def test_real_womd_scenario_gets_labels_for_every_type(womd_tfrecord: Path, tmp_path: Path) -> None:
    womd = pytest.importorskip("longcomp_bench.io.womd")
    features = pytest.importorskip("longcomp_bench.features")
    scenarios = list(womd.read_womd_tfrecord(womd_tfrecord))
    table = features.characterize_scenarios(scenarios, agents="all")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ContextFallbackWarning)
        model = fit_contexts(table)
    # One scenario has far fewer than k x 10 agents of any type: every space is a fallback.
    assert {s.method for s in model.spaces.values()} == {"pca_fallback"}
    assert sum(issubclass(w.category, ContextFallbackWarning) for w in caught) == len(model.spaces)
    c_e, c_s = model.predict(table)
    for object_type in np.unique(table.object_type):
        rows = table.object_type == object_type
        clusters = {label.rpartition("/")[2] for label in c_e[rows]}
        assert len(clusters) == min(11, int(rows.sum()))  # distinct agents, each cluster used
        assert all(label.startswith(f"{object_type}/") for label in c_s[rows])
    loaded = ContextModel.load(model.save(tmp_path / "model"))
    np.testing.assert_array_equal(loaded.predict(table)[1], c_s)
