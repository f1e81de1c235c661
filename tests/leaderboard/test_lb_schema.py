"""The entry schema: the validator's keywords, and entries that must be rejected."""

from __future__ import annotations

import copy
import json
import math

import pytest
from lb_testdata import build_splits, evaluate_method, ground_truth

from longcomp_bench.leaderboard import (
    ENTRY_SCHEMA,
    EntryError,
    check_entry_schema,
    entry_schema_errors,
    make_entry,
)
from longcomp_bench.leaderboard.schema import schema_errors


@pytest.fixture(scope="module")
def entry(tmp_path_factory):
    splits_dir = build_splits(tmp_path_factory.mktemp("lb_schema") / "splits")
    gt = ground_truth(splits_dir, "closed_world")
    results = [evaluate_method(gt, splits_dir, "mtr", seed) for seed in range(2)]
    return make_entry(
        results[0],
        other_seeds=results[1:],
        seed_values=[0, 1],
        splits_dir=splits_dir,
        command="longcomp train --model mtr",
        num_parameters=2_500_000,
        validation_score=1.5,
        code_url="https://example.org/code",
    )


def test_schema_is_plain_json_schema():
    text = json.dumps(ENTRY_SCHEMA)
    assert json.loads(text) == ENTRY_SCHEMA
    assert ENTRY_SCHEMA["$schema"].startswith("https://json-schema.org/")
    assert set(ENTRY_SCHEMA["required"]) == set(ENTRY_SCHEMA["properties"]) - {"shadowed_split", "budget"}


def test_validator_keywords():
    schema = {
        "type": "object",
        "properties": {
            "n": {"type": "integer", "minimum": 0, "maximum": 3},
            "x": {"type": ["number", "null"]},
            "s": {"type": "string", "pattern": "^[a-z]+$", "minLength": 2},
            "e": {"enum": ["a", "b"]},
            "l": {"type": "array", "items": {"type": "number"}, "minItems": 1, "maxItems": 2},
        },
        "required": ["n"],
        "additionalProperties": False,
    }
    assert schema_errors({"n": 1, "x": None, "s": "ab", "e": "a", "l": [1, 2.5]}, schema) == []
    assert schema_errors({}, schema) == ["<entry>: missing required field 'n'"]
    # A boolean is neither an integer nor a number; NaN and infinity are not JSON numbers.
    assert schema_errors({"n": True}, schema) == ["n: expected integer, got boolean"]
    assert "non-finite" in schema_errors({"n": 0, "x": math.nan}, schema)[0]
    assert "non-finite" in schema_errors({"n": 0, "x": math.inf}, schema)[0]
    assert schema_errors({"n": 4}, schema) == ["n: 4 is above the maximum 3"]
    assert schema_errors({"n": -1}, schema) == ["n: -1 is below the minimum 0"]
    assert schema_errors({"n": 0, "s": "a"}, schema)[0].startswith("s: must not be shorter")
    assert "does not match" in schema_errors({"n": 0, "s": "A1"}, schema)[0]
    assert "is not one of" in schema_errors({"n": 0, "e": "c"}, schema)[0]
    assert schema_errors({"n": 0, "l": []}, schema) == ["l: needs at least 1 items, has 0"]
    assert schema_errors({"n": 0, "l": [1, 2, 3]}, schema) == ["l: allows at most 2 items, has 3"]
    assert schema_errors({"n": 0, "l": [1, "2"]}, schema) == ["l[1]: expected number, got string"]
    assert schema_errors({"n": 0, "zz": 1}, schema) == ["<entry>: unknown field 'zz'"]
    assert schema_errors({"n": 1.5}, schema) == ["n: expected integer, got number"]


def test_entry_from_real_results_is_valid(entry):
    assert entry_schema_errors(entry) == []
    # The JSON round trip keeps it valid (tuples become lists, no NaN).
    assert entry_schema_errors(json.loads(json.dumps(entry, allow_nan=False))) == []


def _set(entry: dict, path: str, value) -> dict:
    out = copy.deepcopy(entry)
    node = out
    keys = path.split(".")
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if value is _DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return out


_DELETE = object()

VIOLATIONS = [
    ("format", "longcomp-leaderboard-entry/2", "format"),
    ("method", "MTR v2", "method"),
    ("method", "", "method"),
    ("dataset", "a/b", "dataset"),
    ("setting", "half_world", "setting"),
    ("manifest_sha256", "ab" * 31, "manifest_sha256"),
    ("manifest_sha256", "AB" * 32, "manifest_sha256"),
    ("manifest_version", "v1", "manifest_version"),
    ("manifest_version", 1, "manifest_version"),
    ("metrics.test_seen.headline.min_ade", "1.0", "metrics.test_seen.headline.min_ade"),
    ("metrics.test_seen.headline.min_ade", math.nan, "metrics.test_seen.headline.min_ade"),
    ("metrics.test_unseen.n_missing", 3, "metrics.test_unseen.n_missing"),
    ("metrics.test_unseen.n_agents", -1, "metrics.test_unseen.n_agents"),
    ("metrics.test_seen.ci.min_fde", [1.0, 2.0, 3.0], "metrics.test_seen.ci.min_fde"),
    ("metrics.test_seen.by_composition.VEHICLE/0|VEHICLE/0", {"n": 1}, "by_composition"),
    ("metrics.test_unseen", _DELETE, "test_unseen"),
    ("metrics.test_val", {}, "test_val"),
    ("gap.value", "5%", "gap.value"),
    ("seeds.n", 0, "seeds.n"),
    ("seeds.per_seed", [], "seeds.per_seed"),
    ("seeds.per_seed.0.seed", 1.5, "seeds.per_seed[0].seed"),
    ("num_parameters", -5, "num_parameters"),
    ("num_parameters", 2.5e6, "num_parameters"),
    ("num_parameters", True, "num_parameters"),
    ("validation_score", 1.5, "validation_score"),
    ("validation_score.metric", "accuracy", "validation_score.metric"),
    ("code_url", "javascript:alert(1)", "code_url"),
    ("paper_url", "https://exa mple.org", "paper_url"),
    ("external_data", "no", "external_data"),
    ("external_data", 0, "external_data"),
    ("command", "", "command"),
    ("command", _DELETE, "command"),
    ("evaluation.confidence", 1.5, "evaluation.confidence"),
    ("evaluation", _DELETE, "evaluation"),
    ("extra_field", 1, "extra_field"),
]


@pytest.mark.parametrize(("path", "value", "named"), VIOLATIONS)
def test_violations_are_rejected(entry, path, value, named):
    bad = _set(entry, path, value)
    errors = entry_schema_errors(bad)
    assert errors, f"{path} = {value!r} was accepted"
    assert any(named in e for e in errors), errors
    with pytest.raises(EntryError, match="not a valid leaderboard entry"):
        check_entry_schema(bad, "x.json")


def test_not_an_object():
    assert entry_schema_errors([1, 2]) == ["<entry>: expected object, got array"]
    with pytest.raises(EntryError, match="some.json"):
        check_entry_schema("text", "some.json")
