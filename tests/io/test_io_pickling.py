"""Deterministic pickling: the canonical SD dict, the fast array reducer, and the writer's bytes."""

from __future__ import annotations

import pickle
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from io_test_scenarios import full_scenario

from longcomp_bench.errors import ScenarioFormatError
from longcomp_bench.io import MAPPING_FILE, SUMMARY_FILE, Lane, MapFeatures, read_database, write_database
from longcomp_bench.io.database import _reduce_array, dumps_sd, pickle_canonical, summary_entry
from longcomp_bench.io.scenarionet import plain_copy, scenario_to_sd, sd_filename, sd_to_scenario


class _SubArray(np.ndarray):
    """An ndarray subclass: pickled by numpy's own reducer."""


def _arrays() -> list[np.ndarray]:
    square = np.arange(12.0).reshape(4, 3)
    return [
        np.arange(5.0),
        np.zeros((0, 3)),
        np.zeros(0),
        np.array(3.5),
        np.ones((1, 3)),
        square,
        np.asfortranarray(square),
        square[:, 1],
        square[::2],
        square.astype(np.float32),
        square > 4,
        np.arange(6, dtype=">f8"),
        np.zeros(3, dtype=[("a", "<i4"), ("b", "<f8")]),
        np.arange(4, dtype=np.int64),
        np.arange(3.0).view(_SubArray),
        np.array([None, 1], dtype=object),
        pickle.loads(pickle.dumps(square)),  # a dtype instance of its own, as unpickled arrays have
    ]


def test_fast_reducer_gives_numpys_reduction() -> None:
    for array in _arrays():
        assert pickle.dumps(_reduce_array(array), protocol=4) == pickle.dumps(
            array.__reduce_ex__(4), protocol=4
        )


def test_pickle_canonical_is_plain_pickle_byte_for_byte() -> None:
    arrays = _arrays()
    shared = np.arange(3.0)
    for obj in (
        arrays,
        {"a": arrays, "again": arrays[:3]},
        [shared, shared, {"x": shared}],
        {"s": "x" * 300},
    ):
        assert pickle_canonical(obj) == pickle.dumps(obj, protocol=4)


def _shared_objects_scenario():
    """A scenario whose parts share objects the way generated or unpickled ones do."""
    base = full_scenario(num_steps=12, scenario_id="shared01")
    line = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    same_id = "".join(["2", "10"])  # equal to a literal elsewhere, but another str object
    lanes = (
        *base.map.lanes,
        Lane(id="210", lane_type="LANE_SURFACE_STREET", polyline=line),
        Lane(id="211", lane_type="LANE_SURFACE_STREET", polyline=line, entry_lanes=(same_id,)),
    )
    extra = dict(base.extra_metadata)
    extra["numpy_values"] = {
        "text": np.str_("abc"),
        "number": np.float64(2.5),
        "flag": np.bool_(True),
        "pair": (np.int64(3), "abc"),
        "labels": {"b", "a"},
        "other_dtype": _arrays()[-1],
    }
    return replace(base, map=replace(base.map, lanes=lanes), extra_metadata=extra)


def _canonical_cases() -> list:
    full = full_scenario()
    unpickled = sd_to_scenario(pickle.loads(dumps_sd(scenario_to_sd(full))), source="unpickled")
    return [full, unpickled, _shared_objects_scenario(), replace(full, map=MapFeatures(), traffic_lights=())]


@pytest.mark.parametrize("case", range(4))
@pytest.mark.parametrize("float_dtype", [np.float64, np.float32])
def test_scenario_to_sd_is_canonical(case: int, float_dtype: type) -> None:
    """Plain pickling of the SD dict gives the rebuilt, sharing-independent bytes of ``dumps_sd``."""
    scenario = _canonical_cases()[case]
    sd = scenario_to_sd(scenario, float_dtype=float_dtype)
    assert pickle.dumps(sd, protocol=4) == dumps_sd(sd)
    # The writer's summary (entries copied from canonical metadata, interned names) is canonical too.
    summary = {sys.intern(sd_filename(scenario)): summary_entry(sd["metadata"])}
    assert pickle_canonical(summary) == dumps_sd(summary)


def test_canonical_sd_holds_no_numpy_scalars_or_str_subclasses() -> None:
    sd = scenario_to_sd(_shared_objects_scenario())
    values = sd["metadata"]["numpy_values"]
    assert values == {
        "text": "abc",
        "number": 2.5,
        "flag": True,
        "pair": [3, "abc"],
        "labels": ["a", "b"],
        "other_dtype": values["other_dtype"],
    }
    assert [type(v) for v in (values["text"], values["number"], values["flag"])] == [str, float, bool]
    copied = plain_copy({"k": np.str_("v"), "t": ("a", np.int32(1))})
    assert copied == {"k": "v", "t": ["a", 1]} and type(copied["k"]) is str


def test_extra_with_a_non_str_key_is_rejected_by_name() -> None:
    base = full_scenario()
    bad = replace(base, extra_metadata={**base.extra_metadata, 5: "x"})
    with pytest.raises(ScenarioFormatError, match=r"field metadata: dict keys must be str, got 5"):
        scenario_to_sd(bad)


def test_written_files_equal_the_rebuilt_pickles(tmp_path: Path) -> None:
    """The writer pickles canonical dicts directly; its bytes are those of the generic path."""
    items = [_shared_objects_scenario(), full_scenario(scenario_id="plain002")]
    folder = write_database(items, tmp_path / "db", progress=False)
    summary = {}
    for scenario in items:
        name = sd_filename(scenario)
        sd = scenario_to_sd(scenario)
        assert (folder / name).read_bytes() == dumps_sd(sd)
        summary[name] = summary_entry(sd["metadata"])
    assert (folder / SUMMARY_FILE).read_bytes() == dumps_sd(summary)
    assert (folder / MAPPING_FILE).read_bytes() == dumps_sd(dict.fromkeys(summary, ""))
    # Rewriting what was read back (every string and dtype now shared as unpickling shares them)
    # gives the same bytes again.
    again = write_database(list(read_database(folder)), tmp_path / "again", progress=False)
    for name in summary:
        assert (again / name).read_bytes() == (folder / name).read_bytes()


def test_index_strings_are_spelled_by_str_whatever_was_converted_before() -> None:
    from longcomp_bench.io import BoundarySegment

    base = full_scenario()
    lane = base.map.lanes[0]

    def with_boundary(start: object) -> dict:
        segment = BoundarySegment(start, 3, "UNKNOWN", "300")  # type: ignore[arg-type]
        lanes = (replace(lane, left_boundaries=(segment,)), *base.map.lanes[1:])
        sd = scenario_to_sd(replace(base, map=replace(base.map, lanes=lanes)))
        return sd["map_features"][lane.id]["left_boundaries"][0]

    assert [with_boundary(v)["lane_start_index"] for v in (True, 1.0, np.int64(1), 1, True)] == [
        "True",
        "1.0",
        "1",
        "1",
        "True",
    ]
