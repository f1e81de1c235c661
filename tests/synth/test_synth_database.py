"""write_synthetic_database and ``longcomp synth``: ScenarioNet output, determinism across worker
counts, resumability, and reading back through read_database."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from synth_helpers import SEED

from longcomp_bench.cli.main import main
from longcomp_bench.errors import ConfigError
from longcomp_bench.io.database import database_fingerprint, read_database
from longcomp_bench.io.validate import assert_scenarios_equal, validate_scenario
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor
from longcomp_bench.synth import SynthConfig, generate, write_synthetic_database
from longcomp_bench.synth.database import CONFIG_FILE, DONE_MARKER, shard_name

TINY = SynthConfig(batch_size=4)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_identical_files_whatever_the_worker_count(tmp_path: Path) -> None:
    one = write_synthetic_database(
        tmp_path / "one", 10, SEED, TINY, SequentialExecutor(progress=False), shard_size=4
    )
    two = write_synthetic_database(
        tmp_path / "two", 10, SEED, TINY, ProcessExecutor(workers=2, progress=False), shard_size=4
    )
    a, b = files(one), files(two)
    assert a == b
    assert sum(name.endswith(".pkl") and "/sd_" in name for name in a) == 10
    assert {shard_name(k) for k in range(3)} <= {name.split("/")[0] for name in a}
    assert database_fingerprint(one) == database_fingerprint(two)


def test_reads_back_as_the_generated_scenarios(tmp_path: Path) -> None:
    out = write_synthetic_database(tmp_path / "db", 6, SEED, TINY, shard_size=4, float_dtype="float64")
    db = read_database(out)
    expected = list(generate(6, seed=SEED, config=TINY))
    assert len(db) == 6
    assert db.scenario_ids == [s.scenario_id for s in expected]
    for got, want in zip(db, expected):
        validate_scenario(got)
        assert_scenarios_equal(got, want)
    meta = json.loads((out / CONFIG_FILE).read_text())
    assert meta["seed"] == SEED and meta["num_scenarios"] == 6 and meta["dataset"] == "longcomp-synth"
    assert SynthConfig.from_dict(meta["config"]) == TINY


def test_float32_storage_is_close(tmp_path: Path) -> None:
    out = write_synthetic_database(tmp_path / "db32", 2, SEED, TINY, shard_size=4)
    for got, want in zip(read_database(out), generate(2, seed=SEED, config=TINY)):
        valid = want.tracks.valid
        err = np.abs(got.tracks.position - want.tracks.position)[valid]
        assert err.max() < 2e-3  # float32 at kilometre coordinates, as in WOMD's ScenarioNet files


def test_resumes_finished_shards(tmp_path: Path) -> None:
    out = write_synthetic_database(tmp_path / "db", 8, SEED, TINY, shard_size=4)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("sd_*.pkl")}
    (out / shard_name(1) / DONE_MARKER).unlink()
    os.utime(out / shard_name(0) / DONE_MARKER)
    write_synthetic_database(out, 8, SEED, TINY, shard_size=4)
    after = {p: p.stat().st_mtime_ns for p in out.rglob("sd_*.pkl")}
    assert before.keys() == after.keys()
    kept = [p for p in before if p.parent.name == shard_name(0)]
    redone = [p for p in before if p.parent.name == shard_name(1)]
    assert kept and all(before[p] == after[p] for p in kept)
    assert redone and all(before[p] != after[p] for p in redone)


def test_refuses_to_mix_datasets_and_bad_shards(tmp_path: Path) -> None:
    out = write_synthetic_database(tmp_path / "db", 4, SEED, TINY, shard_size=4)
    with pytest.raises(ConfigError, match="other settings"):
        write_synthetic_database(out, 4, SEED + 1, TINY, shard_size=4)
    with pytest.raises(ConfigError, match="multiple"):
        write_synthetic_database(tmp_path / "x", 4, SEED, TINY, shard_size=6)
    with pytest.raises(ConfigError, match="n_scenarios"):
        write_synthetic_database(tmp_path / "y", 0, SEED, TINY)
    with pytest.raises(ConfigError, match="float_dtype"):
        write_synthetic_database(tmp_path / "z", 1, SEED, TINY, shard_size=4, float_dtype="float16")


def test_cli_writes_a_database(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    code = main(["synth", "--scenarios", "3", "--seed", "4", "--out", str(out), "--shard-size", "32"])
    assert code == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert str(out) in last and "3" in last
    db = read_database(out)
    assert len(db) == 3 and db[0].dataset == "longcomp-synth"


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("LONGCOMP_SLOW") != "1", reason="2,000 scenarios; set LONGCOMP_SLOW=1")
def test_two_thousand_scenarios_read_back_and_validate(tmp_path: Path) -> None:
    out = write_synthetic_database(
        tmp_path / "big", 2000, 0, SynthConfig(), ProcessExecutor(workers=2, progress=False)
    )
    db = read_database(out)
    assert len(db) == 2000 and len(set(db.scenario_ids)) == 2000
    for scenario in db:
        validate_scenario(scenario)


def test_cli_generator_v2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli_v2"
    code = main(
        [
            "synth",
            "--scenarios",
            "2",
            "--seed",
            "4",
            "--out",
            str(out),
            "--generator",
            "v2",
            "--shard-size",
            "64",
        ]
    )
    assert code == 0
    assert "generator v2" in capsys.readouterr().out.strip().splitlines()[-1]
    db = read_database(out)
    assert len(db) == 2 and db[0].version == "v2.0"
    meta = json.loads((out / CONFIG_FILE).read_text())
    assert meta["version"] == "v2.0" and SynthConfig.from_dict(meta["config"]) == SynthConfig.preset("v2")
    with pytest.raises(SystemExit):
        main(["synth", "--scenarios", "2", "--out", str(tmp_path / "x"), "--generator", "v7"])
