"""Column standardization fitted on the fitting set only (``docs/contexts.md``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Final

import numpy as np

from longcomp_bench.contexts.arrays import load_arrays, save_arrays
from longcomp_bench.typing import BoolArray, Float64Array, FloatArray

BLOCK_ROWS: Final = 65_536  # rows converted to float64 at a time


@dataclass(frozen=True, eq=False)
class Standardizer:
    """Per-column ``(x - mean) / std`` on continuous columns; valid bits and one-hots pass through.

    Attributes:
        mean: (D,) float64 column means on the fitting set (0 on unscaled columns).
        std: (D,) float64 column standard deviations, floored (1 on unscaled columns).
        scaled: (D,) True for standardized (continuous) columns.
    """

    mean: Float64Array
    std: Float64Array
    scaled: BoolArray

    @classmethod
    def fit(
        cls, x: FloatArray, scaled: BoolArray, std_floor: float = 1e-6, block_size: int = BLOCK_ROWS
    ) -> Standardizer:
        """Fit on the fitting-set rows ``x``.

        Mean and (population) standard deviation are accumulated in float64 over blocks of
        rows, so memory stays bounded for large float32 inputs.

        Args:
            x: (N, D) feature vectors, N >= 1.
            scaled: (D,) columns to standardize (``VectorSchema.scaled_mask()``).
            std_floor: lower bound on every standard deviation, so constant columns stay finite.
            block_size: rows per block.
        """
        n = x.shape[0]
        total = np.zeros(x.shape[1])
        for start in range(0, n, block_size):
            total += np.asarray(x[start : start + block_size], dtype=np.float64).sum(axis=0)
        mean = total / n
        sq_dev = np.zeros(x.shape[1])
        for start in range(0, n, block_size):
            sq_dev += ((np.asarray(x[start : start + block_size], dtype=np.float64) - mean) ** 2).sum(axis=0)
        std = np.sqrt(sq_dev / n)
        scaled = np.asarray(scaled, dtype=bool)
        return cls(
            mean=np.where(scaled, mean, 0.0),
            std=np.where(scaled, np.maximum(std, std_floor), 1.0),
            scaled=scaled.copy(),
        )

    @property
    def dim(self) -> int:
        """Number of columns standardized."""
        return int(self.mean.shape[0])

    def transform(
        self, x: FloatArray, block_size: int = BLOCK_ROWS, dtype: type[np.floating] = np.float32
    ) -> FloatArray:
        """(N, D) standardized copy of ``x`` in ``dtype``.

        float32 for training, float64 for latents; unscaled columns are returned unchanged.

        The arithmetic is float64 either way.
        """
        out = np.empty(x.shape, dtype=dtype)
        for start in range(0, x.shape[0], block_size):
            block = np.asarray(x[start : start + block_size], dtype=np.float64)
            out[start : start + block_size] = (block - self.mean) / self.std
        return out

    def inverse_transform(self, x: FloatArray) -> Float64Array:
        """(N, D) features in original units from standardized ``x``."""
        return np.asarray(x, dtype=np.float64) * self.std + self.mean

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The statistics as named arrays, for ``save_arrays``."""
        return {"mean": self.mean, "std": self.std, "scaled": self.scaled}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Standardizer:
        """Inverse of ``to_arrays``."""
        return cls(
            mean=arrays["mean"].astype(np.float64),
            std=arrays["std"].astype(np.float64),
            scaled=arrays["scaled"].astype(bool),
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the statistics to ``path`` (an ``.npz``, atomically)."""
        save_arrays(path, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Standardizer:
        """Read statistics written by ``save``."""
        return cls.from_arrays(load_arrays(path))
