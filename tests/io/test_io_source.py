"""One scenario-access protocol: the database is every variant, and no stage defines its own."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from io_test_scenarios import full_scenario

import longcomp_bench
from longcomp_bench.baselines.common import InMemoryScenarios
from longcomp_bench.io.database import read_database, write_database
from longcomp_bench.io.source import ScenarioCatalog, ScenarioFileSource, ScenarioSource


def test_the_database_is_a_source_a_catalog_and_a_file_source(tmp_path):
    scenario = full_scenario(num_steps=12, scenario_id="s0000")
    db = read_database(write_database([scenario], tmp_path / "db", progress=False))
    for protocol in (ScenarioSource, ScenarioCatalog, ScenarioFileSource):
        assert isinstance(db, protocol)
    assert db.get("s0000").scenario_id == "s0000" and db.scenario_ids == ["s0000"]
    loaded = InMemoryScenarios((scenario,))
    assert isinstance(loaded, ScenarioSource) and not isinstance(loaded, ScenarioFileSource)


def test_a_missing_scenario_is_a_viz_error_from_a_dict_or_a_database(tmp_path):
    from longcomp_bench.viz.contexts import _scenario
    from longcomp_bench.viz.scenario import VizError

    db = read_database(
        write_database([full_scenario(num_steps=12, scenario_id="s0000")], tmp_path / "db", progress=False)
    )
    for source in ({}, db):
        with pytest.raises(VizError, match="scenario nope is not in the scenario database"):
            _scenario(source, "nope")


def test_no_other_module_defines_a_scenario_source_protocol():
    root = Path(longcomp_bench.__file__).parent
    defined = sorted(
        f"{path.relative_to(root)}:{node.name}"
        for path in root.rglob("*.py")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.ClassDef)
        and "Source" in node.name
        and any(isinstance(b, ast.Name) and b.id == "Protocol" for b in node.bases)
    )
    assert defined == ["io/source.py:ScenarioFileSource", "io/source.py:ScenarioSource"]
