"""Executors: map a function over shards, sequentially, in a process pool, or on a Ray cluster.

Every back end returns results in input order, so a job's output does not depend on the
back end or the worker count. Functions and items must be picklable for the process and Ray
back ends (module-level functions, plain data).

Process-pool workers end when the process that started them dies, even by SIGKILL: on Linux
the kernel sends them SIGKILL (``prctl(PR_SET_PDEATHSIG)``, set as each worker starts), and on
every platform a watcher thread in each worker polls the parent's pid once a second and exits
when it changes. So an interrupted job never leaves workers running and writing behind it.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol, TypeVar

from tqdm.auto import tqdm

from longcomp_bench.errors import ConfigError, MissingDependencyError

T = TypeVar("T")
R = TypeVar("R")

EXECUTOR_NAMES: Final = ("sequential", "process", "ray")
_PR_SET_PDEATHSIG: Final = 1  # from <linux/prctl.h>
PARENT_POLL_SECONDS: Final = 1.0  # how often a pool worker checks that its parent is alive


class Executor(Protocol):
    """Maps a function over items and yields the results in input order."""

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        """Results of ``fn`` over ``items``, in input order; ``desc`` labels the progress bar."""
        ...


@dataclass(frozen=True)
class SequentialExecutor:
    """Runs every item in this process; the reference back end."""

    progress: bool = True

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        """Results of ``fn`` over ``items`` computed in this process, in input order."""
        for item in tqdm(items, desc=desc, disable=not self.progress, leave=False):
            yield fn(item)


@dataclass(frozen=True)
class ProcessExecutor:
    """A local process pool. ``workers`` defaults to the number of CPUs."""

    workers: int | None = None
    progress: bool = True

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        """Results of ``fn`` over ``items`` from a process pool, in input order."""
        workers = self.workers or os.cpu_count() or 1
        if workers <= 1 or len(items) <= 1:
            yield from SequentialExecutor(self.progress).map(fn, items, desc)
            return
        # "spawn" avoids forking a process that holds torch or Ray threads.
        ctx = mp.get_context("spawn")
        # The kernel's parent-death signal follows the *thread* that starts a worker: use it only
        # when that is the main thread (workers are started here, by submit), else rely on polling.
        on_main_thread = threading.current_thread() is threading.main_thread()
        with cf.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=exit_with_parent,
            initargs=(os.getpid(), on_main_thread),
        ) as pool:
            futures = [pool.submit(fn, item) for item in items]
            with tqdm(total=len(futures), desc=desc, disable=not self.progress, leave=False) as bar:
                for future in futures:
                    result = future.result()
                    bar.update(1)
                    yield result


@dataclass(frozen=True)
class RayExecutor:
    """Ray tasks, on a local instance or on a cluster started with ``ray start --head``.

    Args:
        address: cluster address (``"auto"`` or ``"host:port"``); ``None`` starts a local instance.
        workers: CPUs of a local instance; ignored when joining a cluster.
    """

    address: str | None = None
    workers: int | None = None
    progress: bool = True

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        """Results of ``fn`` over ``items`` from Ray tasks, in input order."""
        ray = require_ray()
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
            if self.address:
                kwargs["address"] = self.address
            elif self.workers:
                kwargs["num_cpus"] = self.workers
            ray.init(**kwargs)
        # Wrapping lets any picklable callable run remotely (ray.remote rejects builtins and partials).
        remote_apply = ray.remote(_apply)
        fn_ref = ray.put(fn)
        refs = [remote_apply.remote(fn_ref, item) for item in items]
        with tqdm(total=len(refs), desc=desc, disable=not self.progress, leave=False) as bar:
            for ref in refs:
                result = ray.get(ref)
                bar.update(1)
                yield result


def exit_with_parent(parent_pid: int, parent_death_signal: bool = True) -> None:
    """Worker initializer: make this process exit as soon as ``parent_pid`` (its parent) dies.

    Args:
        parent_pid: the pid of the process that started this worker.
        parent_death_signal: also ask Linux for SIGKILL on the parent's death (only correct
            when the worker was started from the parent's main thread).
    """
    if parent_death_signal and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl (an unusual libc): polling below still works
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="longcomp-parent-watch", daemon=True
    ).start()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_POLL_SECONDS)
        if os.getppid() != parent_pid:
            # Reparented: the job is gone and nobody will read what this worker computes.
            os._exit(1)


def _apply(fn: Callable[[T], R], item: T) -> R:
    return fn(item)


def require_ray() -> Any:
    """Import ray, or raise a clear error naming the extra that provides it."""
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("ray", "ray", "The Ray executor") from exc
    return ray


def get_executor(
    name: str = "sequential",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> Executor:
    """Build an executor by name: ``sequential``, ``process`` or ``ray``."""
    if name == "sequential":
        return SequentialExecutor(progress=progress)
    if name == "process":
        return ProcessExecutor(workers=workers, progress=progress)
    if name == "ray":
        require_ray()
        return RayExecutor(address=address, workers=workers, progress=progress)
    raise ConfigError(f"unknown executor {name!r}; expected one of {', '.join(EXECUTOR_NAMES)}")


def chunked(items: Iterable[T], size: int) -> Iterator[list[T]]:
    """Split ``items`` into consecutive lists of at most ``size`` elements."""
    if size < 1:
        raise ConfigError(f"chunk size must be positive, got {size}")
    chunk: list[T] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk
