from __future__ import annotations

import contextlib
import operator
import os
import signal
import subprocess
import sys
import time

import pytest

from longcomp_bench.errors import ConfigError
from longcomp_bench.parallel import ProcessExecutor, SequentialExecutor, chunked, get_executor


def _square(x: int) -> int:
    return x * x


def test_sequential_and_process_agree_and_keep_order() -> None:
    items = list(range(17))
    expected = [x * x for x in items]
    assert list(SequentialExecutor(progress=False).map(_square, items)) == expected
    assert list(ProcessExecutor(workers=2, progress=False).map(_square, items)) == expected


def test_unknown_executor_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="unknown executor 'dask'"):
        get_executor("dask")


def test_chunked() -> None:
    assert list(chunked(range(5), 2)) == [[0, 1], [2, 3], [4]]
    with pytest.raises(ConfigError):
        list(chunked(range(5), 0))


def test_ray_executor_on_local_instance() -> None:
    ray = pytest.importorskip("ray")
    try:
        executor = get_executor("ray", workers=2, progress=False)
        # Ray workers import functions by module; a test module is not importable there.
        assert list(executor.map(operator.neg, list(range(6)))) == [0, -1, -2, -3, -4, -5]
    finally:
        ray.shutdown()


_DRIVER = """
import os, sys, time
from longcomp_bench.parallel import ProcessExecutor

def work(path):
    with open(path, "w") as fh:
        fh.write(str(os.getpid()))
    time.sleep(300)
    return 0

if __name__ == "__main__":
    folder = sys.argv[1]
    list(ProcessExecutor(workers=2, progress=False).map(work, [os.path.join(folder, f"w{i}") for i in range(4)]))
"""


# The portable fallback alone (no parent-death signal): a child that only polls its parent's pid.
_POLLING_DRIVER = """
import os, subprocess, sys, time

child = (
    "import os, sys, time\\n"
    "from longcomp_bench.parallel import exit_with_parent\\n"
    "exit_with_parent(os.getppid(), parent_death_signal=False)\\n"
    "open(sys.argv[1], 'w').write(str(os.getpid()))\\n"
    "time.sleep(300)\\n"
)
if __name__ == "__main__":
    for i in range(2):
        subprocess.Popen([sys.executable, "-c", child, os.path.join(sys.argv[1], f"w{i}")])
    time.sleep(300)
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting to be reaped by an init that never reaps counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
@pytest.mark.parametrize("driver", [_DRIVER, _POLLING_DRIVER], ids=["process-pool", "polling-only"])
def test_pool_workers_exit_when_their_parent_is_killed(tmp_path, driver: str) -> None:
    """A SIGKILLed job must not leave workers running (and writing) for minutes."""
    script = tmp_path / "driver.py"
    script.write_text(driver)
    out = tmp_path / "pids"
    out.mkdir()
    parent = subprocess.Popen([sys.executable, str(script), str(out)])
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 2 and time.monotonic() < deadline and parent.poll() is None:
            time.sleep(0.2)
            workers = [int(p.read_text()) for p in out.iterdir() if p.read_text()]
        assert len(workers) == 2, "the workers did not start"
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 20
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(pid) for pid in workers), "pool workers outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid in workers:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
