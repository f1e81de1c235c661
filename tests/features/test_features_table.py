"""FeatureTable and VectorSchema refuse inconsistent input with the features stage's own error."""

from __future__ import annotations

import numpy as np
import pytest

from longcomp_bench.errors import FeatureStoreError, LongCompError
from longcomp_bench.features.schema import Column, VectorSchema
from longcomp_bench.features.store import FeatureStoreError as StoreFeatureStoreError
from longcomp_bench.features.table import FeatureTable


def _schema(axis: str, dim: int) -> VectorSchema:
    return VectorSchema(axis, tuple(Column("g", f"f{i}", "value", "continuous") for i in range(dim)))


def _table(n: int = 3, ego_dim: int = 2, **override) -> FeatureTable:
    fields = dict(
        scenario_id=np.array([f"s{i}" for i in range(n)]),
        track_id=np.arange(n, dtype=np.int64),
        object_type=np.array(["VEHICLE"] * n),
        ego=np.zeros((n, ego_dim), np.float32),
        social=np.zeros((n, 1), np.float32),
        kalman=np.zeros((n, 3)),
        kalman_mean=np.zeros(n),
        difficulty_class=np.array(["easy"] * n),
        ego_schema=_schema("ego", 2),
        social_schema=_schema("social", 1),
    )
    fields.update(override)
    return FeatureTable(**fields)


def test_a_consistent_table_builds():
    assert len(_table()) == 3


def test_a_column_of_another_length_names_the_column():
    with pytest.raises(FeatureStoreError, match=r"FeatureTable\.kalman_mean has 2 rows, expected 3"):
        _table(kalman_mean=np.zeros(2))


def test_vectors_wider_than_their_schema_name_the_axis():
    with pytest.raises(FeatureStoreError, match=r"ego has shape \(3, 4\), schema has 2 columns"):
        _table(ego_dim=4)


def test_a_schema_with_a_repeated_column_names_it():
    column = Column("g", "f", "value", "continuous")
    with pytest.raises(FeatureStoreError, match=r"ego schema has duplicate columns: \['g\.f\.value'\]"):
        VectorSchema("ego", (column, column))


def test_the_error_is_the_projects_and_keeps_its_old_import_path():
    assert issubclass(FeatureStoreError, LongCompError) and issubclass(FeatureStoreError, ValueError)
    assert StoreFeatureStoreError is FeatureStoreError
