"""``materialize`` / ``longcomp materialize``: a frozen benchmark's database, checked against its cards.

The shipped v1 database itself (1,500 scenarios) is checked in ``test_frozen_v1.py`` on the
regenerated chain; here a small benchmark registered the way a new version would be (one more
``FROZEN_RECIPES`` entry and its cards) exercises the command, the check and the errors.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from longcomp_bench import frozen
from longcomp_bench.cli.main import main
from longcomp_bench.errors import ConfigError, ManifestError
from longcomp_bench.frozen import FrozenRecipe, materialize, materialize_hint, parse_benchmark
from longcomp_bench.io.database import database_fingerprint
from longcomp_bench.resources import splits_dir
from longcomp_bench.splits import load_split

TINY = FrozenRecipe(dataset="longcomp-tiny", version="1", scenarios=3)


def _cards_for(recipe: FrozenRecipe, fingerprint: str, out: Path) -> Path:
    """A splits folder registering ``recipe`` with the shipped v1 manifests and ``fingerprint`` in its cards."""
    src = splits_dir() / "longcomp-synth" / "v1"
    dst = out / recipe.dataset / f"v{recipe.version}"
    dst.mkdir(parents=True)
    registry = json.loads((splits_dir() / "registry.json").read_text())
    for entry in registry["entries"]:
        entry["dataset"] = recipe.dataset
        entry["card"] = entry["card"].replace("longcomp-synth", recipe.dataset)
        entry["manifest"] = entry["manifest"].replace("longcomp-synth", recipe.dataset)
    for setting in ("closed_world", "open_world"):
        shutil.copy(src / f"{setting}.parquet", dst / f"{setting}.parquet")
        card = json.loads((src / f"{setting}.card.json").read_text())
        card["dataset"] = recipe.dataset
        card["source"]["database_fingerprint"] = fingerprint
        (dst / f"{setting}.card.json").write_text(json.dumps(card))
    (out / "registry.json").write_text(json.dumps(registry))
    return out


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> tuple[Path, str]:
    """The tiny benchmark registered, its cards recording what `longcomp synth --scenarios 3 --seed 0` writes."""
    monkeypatch.setitem(frozen.FROZEN_RECIPES, ("longcomp-tiny", "1"), TINY)
    reference = tmp_path / "reference"
    assert main(["synth", "--scenarios", "3", "--seed", "0", "--out", str(reference)]) == 0
    fingerprint = database_fingerprint(reference)
    return _cards_for(TINY, fingerprint, tmp_path / "splits"), fingerprint


def test_materialize_writes_the_recorded_database_and_resumes(tiny, tmp_path: Path, capsys) -> None:
    cards, fingerprint = tiny
    done = materialize(TINY, tmp_path / "db", workers=1, splits_dir=cards, progress=False)
    assert done.fingerprint == fingerprint == database_fingerprint(tmp_path / "db")
    assert done.scenarios == 3 and done.path == tmp_path / "db" and done.seconds > 0
    capsys.readouterr()
    code = main(
        [
            "materialize",
            "longcomp-tiny/v1",
            "--out",
            str(tmp_path / "db"),
            "--workers",
            "1",
            "--splits-dir",
            str(cards),
        ]
    )
    assert code == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"materialized longcomp-tiny/v1: 3 scenarios in {tmp_path / 'db'} in ")
    assert line.endswith(f"(fingerprint {fingerprint[:16]}..., as its split cards record: byte-identical)")
    assert done.exact and done.content is None


def test_a_database_the_cards_do_not_record_is_refused(tiny, tmp_path: Path, capsys) -> None:
    # Another fingerprint sends materialize to the content check, and these manifests (v1's 1,500
    # scenarios) name scenarios the 3-scenario database lacks.
    wrong = _cards_for(TINY, "0" * 64, tmp_path / "other")
    with pytest.raises(ManifestError, match=r"scenarios of longcomp-tiny/v1 are missing from database"):
        materialize(TINY, tmp_path / "db", workers=1, splits_dir=wrong, progress=False)
    code = main(
        ["materialize", "longcomp-tiny/v1", "--out", str(tmp_path / "db"), "--splits-dir", str(wrong)]
    )
    assert code == 1 and "ManifestError" in capsys.readouterr().err


def test_benchmark_names_and_the_hint_come_from_the_recipes() -> None:
    assert parse_benchmark("longcomp-synth/v1") == frozen.recipe("longcomp-synth", "1")
    assert parse_benchmark("longcomp-synth/1") == frozen.recipe("longcomp-synth", "1")
    with pytest.raises(ConfigError, match="known: longcomp-synth v1"):
        parse_benchmark("longcomp-synth/v9")
    assert "longcomp materialize longcomp-synth/v1 --out DB" in materialize_hint("longcomp-synth", "1")
    assert materialize_hint("waymo", "1") == ""


def test_split_scenarios_on_a_smaller_database_names_the_missing_ones_and_the_command(tiny) -> None:
    cards, _ = tiny
    reference = cards.parent / "reference"  # the 3-scenario database: v1 needs 1,500
    split = load_split("closed_world", "test_seen", version="1")
    wanted = len(split.scenario_ids)
    with pytest.raises(ManifestError) as info:
        split.scenarios(reference)
    message = str(info.value)
    assert (
        f"of {wanted} scenarios of longcomp-synth closed_world/test_seen are missing from database {reference}"
        in message
    )
    assert "`longcomp materialize longcomp-synth/v1 --out DB`" in message


SELF = FrozenRecipe(dataset="longcomp-self", version="1", scenarios=8)


@pytest.fixture
def self_built(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """A benchmark whose manifests hold the agents of its own 8-scenario database, with their Kalman
    difficulty computed by the characterization stage, and arbitrary context labels."""
    import numpy as np

    from longcomp_bench.features import FeatureConfig
    from longcomp_bench.features.pipeline import characterize_database
    from longcomp_bench.features.store import read_features
    from longcomp_bench.splits.agents import SplitAgents
    from longcomp_bench.splits.build import write_settings
    from longcomp_bench.synth import write_synthetic_database

    monkeypatch.setitem(frozen.FROZEN_RECIPES, (SELF.dataset, SELF.version), SELF)
    db = write_synthetic_database(tmp_path / "reference", SELF.scenarios, seed=SELF.synth_seed)
    table = read_features(characterize_database(db, tmp_path / "features", FeatureConfig()))
    labels = np.arange(len(table))
    agents = SplitAgents.from_arrays(
        table.scenario_id,
        table.track_id,
        table.object_type,
        np.char.add(np.char.add(table.object_type.astype(str), "/"), (labels % 4).astype(str)),
        np.char.add(np.char.add(table.object_type.astype(str), "/"), (labels // 4 % 3).astype(str)),
        table.kalman,
    )
    write_settings(
        agents, tmp_path / "splits", dataset=SELF.dataset, version=SELF.version, db_fingerprint="f" * 64
    )  # not the database's: materialize must check the content
    return tmp_path / "splits"


def test_a_database_equal_up_to_rounding_is_accepted_and_reported_as_not_exact(
    self_built, tmp_path, capsys
) -> None:
    done = materialize(SELF, tmp_path / "db", workers=1, splits_dir=self_built, progress=False)
    assert not done.exact and done.content is not None and done.content.ok
    assert done.content.scenarios == SELF.scenarios and done.content.kalman_max_abs_diff_m == 0.0
    assert (
        main(
            [
                "materialize",
                "longcomp-self/v1",
                "--out",
                str(tmp_path / "db"),
                "--workers",
                "1",
                "--splits-dir",
                str(self_built),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "differs from its split cards'" in captured.err and "difficulty classes identical" in captured.out


def test_a_database_whose_trajectories_differ_is_refused(self_built, tmp_path) -> None:
    import numpy as np

    from longcomp_bench.frozen import verify_database_content
    from longcomp_bench.io.database import read_database, write_database

    original = read_database(tmp_path / "reference")
    moved = []
    for scenario in original:
        # Every future position 1 m further along x: trajectories a metre apart, not a rounding.
        scenario.tracks.position[:, scenario.current_time_index + 1 :, 0] += 1.0
        moved.append(scenario)
    write_database(moved, tmp_path / "moved")
    check = verify_database_content(tmp_path / "moved", SELF, self_built)
    assert not check.ok and check.kalman_max_abs_diff_m > 0.5
    assert check.kalman_max_abs_diff_m == pytest.approx(np.sqrt(1.0), abs=0.5)
