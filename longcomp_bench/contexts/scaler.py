"""Column standardization fitted on the fitting set only (algorithms.md section 4)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from longcomp_bench.contexts.arrays import load_arrays, save_arrays
from longcomp_bench.typing import BoolArray, Float32Array, Float64Array, FloatArray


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
    def fit(cls, x: FloatArray, scaled: BoolArray, std_floor: float = 1e-6) -> Standardizer:
        """Fit on the fitting-set rows ``x``.

        Args:
            x: (N, D) feature vectors, N >= 1.
            scaled: (D,) columns to standardize (``VectorSchema.scaled_mask()``).
            std_floor: lower bound on every standard deviation, so constant columns stay finite.
        """
        x64 = np.asarray(x, dtype=np.float64)
        mean = np.where(scaled, x64.mean(axis=0), 0.0)
        std = np.where(scaled, np.maximum(x64.std(axis=0), std_floor), 1.0)
        return cls(mean=mean, std=std, scaled=np.asarray(scaled, dtype=bool).copy())

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    def transform(self, x: FloatArray) -> Float32Array:
        """(N, D) standardized float32 copy of ``x``; unscaled columns are returned unchanged."""
        return ((np.asarray(x, dtype=np.float64) - self.mean) / self.std).astype(np.float32)

    def inverse_transform(self, x: FloatArray) -> Float64Array:
        """(N, D) features in original units from standardized ``x``."""
        return np.asarray(x, dtype=np.float64) * self.std + self.mean

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std, "scaled": self.scaled}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Standardizer:
        return cls(mean=arrays["mean"].astype(np.float64), std=arrays["std"].astype(np.float64),
                   scaled=arrays["scaled"].astype(bool))

    def save(self, path: str | os.PathLike[str]) -> None:
        save_arrays(path, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Standardizer:
        return cls.from_arrays(load_arrays(path))
