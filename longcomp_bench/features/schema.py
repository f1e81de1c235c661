"""The schema of the fixed-length ego and social vectors: one entry per column."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Final, Literal

import numpy as np

from longcomp_bench.errors import FeatureStoreError
from longcomp_bench.typing import BoolArray

ColumnKind = Literal["continuous", "onehot", "valid"]
COLUMN_KINDS: Final = ("continuous", "onehot", "valid")


@dataclass(frozen=True)
class Column:
    """One column of a feature vector.

    Attributes:
        group: feature group (``kinematics``, ``stop_sign_closest``, ``leading``, ...).
        feature: quantity within the group (``speed``, ``distance``, ``lane_type``, ...).
        statistic: how a time series is summarised (``mean``, ``std``, ``min``, ``max``,
            ``slope``), the category of a one-hot (``=FREEWAY``), or ``value`` for a scalar.
        kind: ``continuous`` (standardised before clustering), ``onehot`` or ``valid``
            (both left unscaled).
        unit: physical unit of the column, "" when dimensionless.
    """

    group: str
    feature: str
    statistic: str
    kind: ColumnKind
    unit: str = ""

    @property
    def name(self) -> str:
        """``group.feature.statistic``, the column's name in feature files."""
        return f"{self.group}.{self.feature}.{self.statistic}"


@dataclass(frozen=True)
class VectorSchema:
    """Ordered columns of one axis' vector (``ego`` or ``social``)."""

    axis: Literal["ego", "social"]
    columns: tuple[Column, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.columns]
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise FeatureStoreError(f"{self.axis} schema has duplicate columns: {dupes[:5]}")
        bad = [c.name for c in self.columns if c.kind not in COLUMN_KINDS]
        if bad:
            raise FeatureStoreError(f"{self.axis} schema has columns of unknown kind: {bad[:5]}")

    @property
    def dim(self) -> int:
        """Number of columns."""
        return len(self.columns)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the columns, in vector order."""
        return tuple(c.name for c in self.columns)

    @property
    def groups(self) -> tuple[str, ...]:
        """Group names in column order, each once."""
        return tuple(dict.fromkeys(c.group for c in self.columns))

    def scaled_mask(self) -> BoolArray:
        """(D,) True for columns that are standardised (continuous), False for valid bits and one-hots."""
        return np.array([c.kind == "continuous" for c in self.columns], dtype=bool)

    def group_slice(self, group: str) -> slice:
        """Columns of ``group``; groups are contiguous."""
        idx = [i for i, c in enumerate(self.columns) if c.group == group]
        if not idx:
            raise KeyError(f"no group {group!r} in the {self.axis} schema")
        return slice(idx[0], idx[-1] + 1)

    def to_dict(self) -> dict:
        """The schema as JSON-ready values."""
        return {"axis": self.axis, "columns": [asdict(c) for c in self.columns]}

    def to_json(self) -> str:
        """``to_dict`` as JSON (one-space indent), as stored beside the features."""
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, data: dict) -> VectorSchema:
        """Inverse of ``to_dict``."""
        return cls(axis=data["axis"], columns=tuple(Column(**c) for c in data["columns"]))

    def describe(self) -> str:
        """A human-readable table of the columns, as printed by ``longcomp characterize --schema``."""
        lines = [f"{self.axis} vector: {self.dim} columns", f"{'#':>5}  {'kind':<10} {'unit':<8} name"]
        for i, c in enumerate(self.columns):
            lines.append(f"{i:>5}  {c.kind:<10} {c.unit:<8} {c.name}")
        return "\n".join(lines)
