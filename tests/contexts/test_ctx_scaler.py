"""Standardizer: continuous columns standardized on the fitting rows, others untouched."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from longcomp_bench.contexts.scaler import Standardizer


def test_continuous_columns_get_zero_mean_unit_std_and_others_pass_through() -> None:
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(5.0, 3.0, 200), rng.integers(0, 2, 200), rng.normal(-1.0, 0.01, 200)])
    scaled = np.array([True, False, True])
    out = Standardizer.fit(x, scaled).transform(x)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[:, [0, 2]].mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(out[:, [0, 2]].std(axis=0), 1.0, atol=1e-4)
    np.testing.assert_array_equal(out[:, 1], x[:, 1])


def test_constant_column_uses_the_std_floor() -> None:
    x = np.column_stack([np.full(10, 7.0), np.arange(10.0)])
    scaler = Standardizer.fit(x, np.array([True, True]), std_floor=1e-6)
    assert scaler.std[0] == 1e-6
    out = scaler.transform(x + np.array([1e-6, 0.0]))
    np.testing.assert_allclose(out[:, 0], 1.0, rtol=1e-3)
    assert np.isfinite(out).all()


def test_fit_uses_only_the_rows_given() -> None:
    rng = np.random.default_rng(1)
    fit_rows = rng.normal(size=(50, 3))
    scaler = Standardizer.fit(fit_rows, np.ones(3, bool))
    np.testing.assert_allclose(scaler.mean, fit_rows.mean(axis=0))
    np.testing.assert_allclose(scaler.std, fit_rows.std(axis=0))
    other = rng.normal(10.0, 1.0, size=(5, 3))
    np.testing.assert_allclose(
        scaler.transform(other), (other - fit_rows.mean(0)) / fit_rows.std(0), rtol=1e-5
    )


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, (12, 4), elements=st.floats(-1e3, 1e3)), arrays(np.bool_, 4))
def test_inverse_transform_round_trips(x: np.ndarray, scaled: np.ndarray) -> None:
    scaler = Standardizer.fit(x, scaled)
    back = scaler.inverse_transform(scaler.transform(x))
    np.testing.assert_allclose(back, x, rtol=1e-5, atol=1e-3 + 1e-6 * np.abs(x).max())


def test_save_load_round_trip_is_byte_stable(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    scaler = Standardizer.fit(rng.normal(size=(30, 5)), np.array([1, 0, 1, 1, 0], bool))
    scaler.save(tmp_path / "a.npz")
    scaler.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    again = Standardizer.load(tmp_path / "a.npz")
    for name in ("mean", "std", "scaled"):
        np.testing.assert_array_equal(getattr(again, name), getattr(scaler, name))


def test_blockwise_fit_and_transform_match_whole_arrays() -> None:
    x = np.random.default_rng(3).normal(4.0, 2.0, size=(101, 6)).astype(np.float32)
    scaled = np.array([1, 1, 0, 1, 1, 1], bool)
    whole = Standardizer.fit(x, scaled)
    blocks = Standardizer.fit(x, scaled, block_size=7)
    np.testing.assert_allclose(blocks.mean, whole.mean, rtol=1e-12)
    np.testing.assert_allclose(blocks.std, whole.std, rtol=1e-12)
    np.testing.assert_array_equal(whole.transform(x, block_size=10), whole.transform(x))
    np.testing.assert_allclose(whole.std[scaled], x[:, scaled].astype(np.float64).std(axis=0), rtol=1e-10)
