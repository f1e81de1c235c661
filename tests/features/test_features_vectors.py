"""The vector layout: schema structure, zero-fill, and the documented schema."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from longcomp_bench.features import GEOMETRY_TYPES, ego_schema, social_schema
from longcomp_bench.features.vectors import (
    DEVICE_CLOSEST,
    EGO_GROUPS,
    KINEMATICS,
    LANE,
    SOCIAL_GROUPS,
    SPEED_LIMIT,
    assemble_group,
    assemble_groups,
    group_columns,
    schema_markdown,
)

DOCS = Path(__file__).resolve().parents[2] / "docs" / "features.md"


@pytest.mark.parametrize("schema", [ego_schema(), social_schema()], ids=["ego", "social"])
def test_schema_structure(schema):
    assert len(set(schema.names)) == schema.dim
    start = 0
    for group in schema.groups:
        cols = schema.group_slice(group)
        assert cols.start == start
        block = schema.columns[cols]
        assert all(c.group == group for c in block)
        assert block[-1].feature == "valid" and block[-1].kind == "valid"
        assert sum(c.kind == "valid" for c in block) == 1
        start = cols.stop
    assert start == schema.dim
    for c in schema.columns:
        assert c.kind in ("continuous", "onehot", "valid")
        if c.kind == "onehot":
            assert c.statistic.startswith("=")
        if c.statistic in ("mean", "std", "min", "max", "slope"):
            assert c.kind == "continuous"
    mask = schema.scaled_mask()
    assert mask.dtype == bool and mask.sum() == sum(c.kind == "continuous" for c in schema.columns)


def test_group_order_and_sizes():
    assert ego_schema().groups == tuple(g.name for g in EGO_GROUPS)
    assert social_schema().groups == ("global", *GEOMETRY_TYPES)
    assert ego_schema().dim == sum(len(group_columns(g)) for g in EGO_GROUPS)
    assert social_schema().dim == sum(len(group_columns(g)) for g in SOCIAL_GROUPS)
    assert ego_schema().columns[ego_schema().names.index("kinematics.speed.slope")].unit == "m/s^2"


def test_assemble_zero_fills_absent_rows():
    n, t = 4, 11
    rng = np.random.default_rng(0)
    data = {}
    for f in KINEMATICS.features:
        data[f.name] = (
            (rng.normal(size=(n, t)), np.ones((n, t), bool)) if f.kind == "series" else rng.normal(size=n)
        )
    present = np.array([True, False, True, False])
    block = assemble_group(KINEMATICS, data, present, 0.1)
    assert block.shape == (n, len(group_columns(KINEMATICS)))
    assert (block[~present] == 0).all()
    assert (block[present, -1] == 1).all() and (block[present, :-1] != 0).any(axis=1).all()
    with pytest.raises(KeyError, match="speed"):
        assemble_group(KINEMATICS, {k: v for k, v in data.items() if k != "speed"}, present, 0.1)


def _random_group_data(group, shape, rng):
    """Random data of every feature of ``group`` for leading shape ``shape``, series of 11 steps."""
    data = {}
    for f in group.features:
        if f.kind == "series":
            values = rng.normal(size=shape + (11,))
            values[rng.random(values.shape) < 0.2] = np.nan  # invalid steps may hold anything
            data[f.name] = (values, rng.random(shape + (11,)) > 0.3)
        elif f.kind == "onehot":
            data[f.name] = rng.integers(-1, len(f.categories), size=shape)
        else:
            data[f.name] = rng.normal(size=shape)
    return data


def test_assembling_groups_together_gives_each_its_own_bits():
    """The ego vectors summarise all series in one call; every block must equal its lone assembly."""
    rng = np.random.default_rng(5)
    groups = [
        (KINEMATICS, (7,)),
        (LANE, (7,)),
        (SPEED_LIMIT, (7,)),
        (DEVICE_CLOSEST[1], (7, 2)),
        (KINEMATICS, (0,)),
    ]
    items = [(g, _random_group_data(g, shape, rng), rng.random(shape) > 0.3) for g, shape in groups]
    together = assemble_groups(items, 0.1)
    for (group, data, valid), block in zip(items, together):
        np.testing.assert_array_equal(block, assemble_group(group, data, valid, 0.1))
        assert block.shape == valid.shape + (len(group_columns(group)),)


def test_docs_list_every_column():
    text = DOCS.read_text(encoding="utf-8")
    for schema in (ego_schema(), social_schema()):
        assert schema_markdown(schema) in text, (
            f"docs/features.md is out of date for the {schema.axis} schema"
        )
    assert f"{ego_schema().dim} ego" in text and f"{social_schema().dim} social" in text
