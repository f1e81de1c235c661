"""The light paths in a bare environment: the built wheel with nothing but numpy and pyarrow beside it.

Writing a submission needs numpy only; loading a split and validating a submission (Python and
``longcomp validate``) need numpy and pyarrow. The environment is a fresh virtual environment
(no pip, no site packages) holding the wheel (installed ``--no-deps``) and this environment's own
numpy and pyarrow, linked in, so the test needs no network.
"""

from __future__ import annotations

import importlib.metadata
import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

_WRITE = """
import sys
import numpy as np
from longcomp_bench import Submission
sub = Submission.from_arrays(["s0", "s1"], [1, 2], np.zeros((2, 6, 80, 2)), np.full((2, 6), 1 / 6),
                             dataset="longcomp-synth", setting="closed_world", split="test_unseen",
                             method="m", manifest_sha256="ab" * 32)
sub.write(sys.argv[1])
assert "pyarrow" not in sys.modules, "writing an .npz submission imported pyarrow"
"""

_LIGHT = """
import json, sys, sysconfig
import numpy as np
from longcomp_bench import Submission, load_split
from longcomp_bench.evaluation import validate_submission
from longcomp_bench.cli.main import main
split = load_split("closed_world", "test_unseen")
keys = split.manifest
n = len(split)
sub = Submission.from_arrays(keys.column("scenario_id").to_pylist(), keys.column("track_id").to_numpy(),
                             np.zeros((n, 6, 80, 2), np.float32), np.full((n, 6), 1 / 6), dataset=split.dataset,
                             setting=split.setting, split=split.split, method="m", manifest_sha256=split.sha256)
out = sys.argv[1]
paths = [sub.write(out + "/sub.npz"), sub.write(out + "/sub.parquet")]
reports = validate_submission(paths[1], setting="closed_world", split="test_unseen")
assert reports[0].n_agents == n and reports[0].keys_checked
assert len(Submission.read(paths[0])) == n
code = main(["validate", str(paths[0]), "--setting", "closed_world", "--split", "test_unseen"])
site = sysconfig.get_paths()["purelib"]
third_party = sorted({m.split(".")[0] for m, mod in list(sys.modules.items())
                      if (getattr(mod, "__file__", None) or "").startswith(site)} - {"longcomp_bench"})
print(json.dumps({"code": code, "agents": n, "third_party": third_party}))
"""


def _link_distribution(name: str, site: Path) -> None:
    """Make an installed distribution importable from ``site`` by linking its top-level entries."""
    dist = importlib.metadata.distribution(name)
    tops = {Path(str(f)).parts[0] for f in dist.files or () if not str(f).startswith("..")}
    for top in sorted(tops):
        source = Path(str(dist.locate_file(top)))
        if source.exists() and not (site / top).exists():
            (site / top).symlink_to(source, target_is_directory=source.is_dir())


@pytest.fixture(scope="module")
def bare_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("hatchling")
    root = tmp_path_factory.mktemp("bare")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(root / "wheel"),
            str(REPO),
        ],
        check=True,
    )
    wheel = next((root / "wheel").glob("longcomp_bench-*.whl"))
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root / "venv")], check=True)
    python = root / "venv" / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    for name in ("numpy", "pyarrow"):
        _link_distribution(name, site)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-compile",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        check=True,
    )
    return python


def _run(python: Path, code: str, *args: str) -> subprocess.CompletedProcess:
    # -I: no user site, no PYTHONPATH, no current folder: only what the environment holds.
    return subprocess.run(
        [str(python), "-I", "-c", code, *args], capture_output=True, text=True, cwd=python.parent
    )


def test_the_environment_is_bare(bare_python: Path) -> None:
    for module in ("tqdm", "scipy", "torch", "pandas", "sklearn", "matplotlib", "datasets"):
        assert _run(bare_python, f"import {module}").returncode != 0, (
            f"{module} is importable in the bare environment"
        )
    assert _run(bare_python, "import numpy, pyarrow, longcomp_bench").returncode == 0
    assert sysconfig.get_paths()["purelib"] not in _run(bare_python, "import sys; print(sys.path)").stdout


def test_writing_an_npz_submission_needs_numpy_only(bare_python: Path, tmp_path: Path) -> None:
    done = _run(bare_python, _WRITE, str(tmp_path / "sub.npz"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "sub.npz").is_file()


def test_load_split_and_validate_need_numpy_and_pyarrow_only(bare_python: Path, tmp_path: Path) -> None:
    done = _run(bare_python, _LIGHT, str(tmp_path))
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["code"] == 0 and result["agents"] > 1000
    assert result["third_party"] == ["numpy", "pyarrow"]
    assert f"valid submission for closed_world/test_unseen ({result['agents']} agents" in done.stdout
