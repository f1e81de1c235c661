from __future__ import annotations

import json
from pathlib import Path

import pytest
from splits_testdata import make_agents

from longcomp_bench.errors import ManifestError
from longcomp_bench.splits.build import write_settings
from longcomp_bench.splits.config import SplitConfig
from longcomp_bench.splits.registry import (
    REGISTRY_FILE,
    RegistryEntry,
    lookup,
    normalize_version,
    read_registry,
    register,
    versions,
)


@pytest.fixture(scope="module")
def agents():
    return make_agents(n_scenarios=80, agents_per_scenario=6, n_clusters=5)


def test_rebuild_is_idempotent_and_change_gets_new_version(agents, tmp_path: Path) -> None:
    first = write_settings(agents, tmp_path, dataset="toy", command="one")
    registry_bytes = (tmp_path / REGISTRY_FILE).read_bytes()
    card = first["closed_world"].with_name("closed_world.card.json")
    card_bytes = card.read_bytes()
    # Same content again: same version, nothing rewritten (even the card with another command).
    again = write_settings(agents, tmp_path, dataset="toy", command="two")
    assert again == first
    assert (tmp_path / REGISTRY_FILE).read_bytes() == registry_bytes
    assert card.read_bytes() == card_bytes
    # A changed split (another seed): version 2, version 1 untouched.
    v1_bytes = first["open_world"].read_bytes()
    second = write_settings(agents, tmp_path, config=SplitConfig(seed=1), dataset="toy")
    assert second["open_world"].parent.name == "v2"
    assert first["open_world"].read_bytes() == v1_bytes
    assert versions(tmp_path, "toy") == ["1", "2"]
    assert lookup(tmp_path, "toy", "open_world").version == "2"
    assert lookup(tmp_path, "toy", "open_world", 1).version == "1"
    assert lookup(tmp_path, "toy", "open_world", 3) is None
    assert len(read_registry(tmp_path)) == 4


def test_existing_version_with_other_content_is_refused(agents, tmp_path: Path) -> None:
    write_settings(agents, tmp_path, dataset="toy", version=1)
    before = sorted(p.read_bytes() for p in tmp_path.rglob("*") if p.is_file())
    with pytest.raises(ManifestError, match="never overwritten"):
        write_settings(agents, tmp_path, config=SplitConfig(seed=3), dataset="toy", version=1)
    after = sorted(p.read_bytes() for p in tmp_path.rglob("*") if p.is_file())
    assert before == after


def test_unregistered_file_is_not_overwritten(agents, tmp_path: Path) -> None:
    target = tmp_path / "toy" / "v1" / "open_world.parquet"
    target.parent.mkdir(parents=True)
    target.write_bytes(b"someone else's file")
    with pytest.raises(ManifestError, match="refusing to overwrite"):
        write_settings(agents, tmp_path, settings=["open_world"], dataset="toy", version=1)
    assert target.read_bytes() == b"someone else's file"


def test_register_rules(tmp_path: Path) -> None:
    entry = RegistryEntry(
        "toy",
        "open_world",
        "1",
        "toy/v1/open_world.parquet",
        "toy/v1/open_world.card.json",
        "a" * 64,
        "b" * 64,
    )
    assert register(tmp_path, entry) is True
    assert register(tmp_path, entry) is False
    with pytest.raises(ManifestError, match="already registered"):
        register(tmp_path, RegistryEntry(**{**entry.__dict__, "sha256": "c" * 64}))
    doc = json.loads((tmp_path / REGISTRY_FILE).read_text())
    assert doc["format"].startswith("longcomp-split-registry") and len(doc["entries"]) == 1


def test_versions_and_bad_registry(tmp_path: Path) -> None:
    assert normalize_version(3) == normalize_version("v3") == normalize_version("3") == "3"
    for bad in ("0", "x", "1.5", -2):
        with pytest.raises(ManifestError):
            normalize_version(bad)
    assert read_registry(tmp_path) == []
    (tmp_path / REGISTRY_FILE).write_text("{not json")
    with pytest.raises(ManifestError, match="not valid JSON"):
        read_registry(tmp_path)
    (tmp_path / REGISTRY_FILE).write_text('{"format": "other", "entries": []}')
    with pytest.raises(ManifestError, match="not a split registry"):
        read_registry(tmp_path)
