"""Executors: map a function over shards, sequentially, in a process pool, or on a Ray cluster.

Every back end returns results in input order, so a job's output does not depend on the
back end or the worker count. Functions and items must be picklable for the process and Ray
back ends (module-level functions, plain data).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol, TypeVar

from tqdm.auto import tqdm

from longcomp_bench.errors import ConfigError, MissingDependencyError

T = TypeVar("T")
R = TypeVar("R")

EXECUTOR_NAMES: Final = ("sequential", "process", "ray")


class Executor(Protocol):
    """Maps a function over items and yields the results in input order."""

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]: ...


@dataclass(frozen=True)
class SequentialExecutor:
    """Runs every item in this process; the reference back end."""

    progress: bool = True

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        for item in tqdm(items, desc=desc, disable=not self.progress, leave=False):
            yield fn(item)


@dataclass(frozen=True)
class ProcessExecutor:
    """A local process pool. ``workers`` defaults to the number of CPUs."""

    workers: int | None = None
    progress: bool = True

    def map(self, fn: Callable[[T], R], items: Sequence[T], desc: str = "") -> Iterator[R]:
        workers = self.workers or os.cpu_count() or 1
        if workers <= 1 or len(items) <= 1:
            yield from SequentialExecutor(self.progress).map(fn, items, desc)
            return
        # "spawn" avoids forking a process that holds torch or Ray threads.
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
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
