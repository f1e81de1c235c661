from __future__ import annotations

import operator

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
