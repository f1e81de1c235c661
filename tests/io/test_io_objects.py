"""Fast construction of frozen model objects, and the relaxed garbage collector."""

from __future__ import annotations

import dataclasses
import gc
from typing import ClassVar

import numpy as np
import pytest

from longcomp_bench.io.objects import frozen_factory, relaxed_gc, supports_fast_construction
from longcomp_bench.io.scenario import (
    BoundarySegment,
    Lane,
    LaneNeighbor,
    Polygon,
    Polyline,
    StopSign,
    TrafficLight,
)


def _fields(cls: type, **values: object) -> dict[str, object]:
    """All fields of ``cls``: the given ones, defaults for the rest."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in values:
            out[f.name] = values[f.name]
        elif f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        else:
            out[f.name] = f.default_factory()  # type: ignore[misc]
    return out


@pytest.mark.parametrize(
    "cls, values",
    [
        (
            BoundarySegment,
            {
                "lane_start_index": 0,
                "lane_end_index": 3,
                "boundary_type": "UNKNOWN",
                "boundary_feature_id": "9",
            },
        ),
        (
            LaneNeighbor,
            {
                "feature_id": "4",
                "self_start_index": 0,
                "self_end_index": 1,
                "neighbor_start_index": 2,
                "neighbor_end_index": 5,
                "boundaries": (BoundarySegment(0, 1, "UNKNOWN", "3"),),
            },
        ),
        (Lane, {"id": "1", "lane_type": "LANE_FREEWAY", "polyline": np.zeros((2, 3)), "entry_lanes": ("2",)}),
        (Polyline, {"id": "2", "kind": "ROAD_EDGE_BOUNDARY", "polyline": np.ones((3, 3))}),
        (Polygon, {"id": "3", "kind": "CROSSWALK", "polygon": np.ones((4, 3))}),
        (StopSign, {"id": "4", "position": np.zeros(3), "lanes": ("1",)}),
        (
            TrafficLight,
            {"lane_id": "5", "stop_point": np.zeros(3), "states": np.array(["", "LANE_STATE_GO"])},
        ),
    ],
)
def test_factory_builds_what_the_constructor_builds(cls: type, values: dict[str, object]) -> None:
    fields = _fields(cls, **values)
    fast, slow = frozen_factory(cls)(**fields), cls(**fields)
    assert type(fast) is cls and vars(fast).keys() == vars(slow).keys()
    for name in fields:
        assert getattr(fast, name) is getattr(slow, name)
    if cls.__dataclass_params__.eq and cls in (BoundarySegment, LaneNeighbor):
        assert fast == slow and hash(fast) == hash(slow)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.id = "other"  # type: ignore[attr-defined]


@dataclasses.dataclass(frozen=True, slots=True)
class _Slotted:
    a: int


@dataclasses.dataclass(frozen=True)
class _Checked:
    a: int

    def __post_init__(self) -> None:
        if self.a < 0:
            raise ValueError("negative")


@dataclasses.dataclass
class _Mutable:
    a: int


@dataclasses.dataclass(frozen=True)
class _Derived:
    a: int
    b: int = dataclasses.field(init=False, default=7)


@dataclasses.dataclass(frozen=True)
class _WithClassVar:
    a: int
    registry: ClassVar[dict] = {}


@dataclasses.dataclass(frozen=True)
class _WithInitVar:
    a: int
    scale: dataclasses.InitVar[int] = 1


@pytest.mark.parametrize("cls", [_Slotted, _Checked, _Mutable, _Derived, _WithClassVar, _WithInitVar, dict])
def test_classes_the_shortcut_would_change_get_their_own_constructor(cls: type) -> None:
    assert not supports_fast_construction(cls)
    assert frozen_factory(cls) is cls


def test_relaxed_gc_raises_the_threshold_and_restores_it() -> None:
    before = gc.get_threshold()
    try:
        gc.set_threshold(700, 10, 10)
        with relaxed_gc(50_000):
            assert gc.get_threshold() == (50_000, 10, 10) and gc.isenabled()
            with relaxed_gc(1_000):  # nested: never lowered
                assert gc.get_threshold()[0] == 50_000
            assert gc.get_threshold()[0] == 50_000
        assert gc.get_threshold() == (700, 10, 10)
        gc.set_threshold(0)  # automatic collection off: stays off
        with relaxed_gc():
            assert gc.get_threshold()[0] == 0
        with pytest.raises(RuntimeError), relaxed_gc():
            raise RuntimeError("restored on the way out")
        assert gc.get_threshold()[0] == 0
    finally:
        gc.set_threshold(*before)
