"""The leaderboard entry schema, as code, and a small JSON-Schema validator (no dependency).

``ENTRY_SCHEMA`` is a plain JSON Schema (draft 2020-12) that uses only the keywords checked by
``schema_errors``: ``type``, ``properties``, ``required``, ``additionalProperties``, ``items``,
``minItems``, ``maxItems``, ``enum``, ``pattern``, ``minLength``, ``minimum`` and ``maximum``. So
any JSON-Schema tool reads it too (``longcomp leaderboard schema`` prints it), and this module
checks an entry without one. Patterns are matched with JSON Schema's (ECMA-262) semantics, where
``$`` matches only at the very end of the string: ``"mtr\n"`` is not a valid method name.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, Final

from longcomp_bench.errors import LongCompError
from longcomp_bench.evaluation.constants import METRIC_NAMES, SEEN_SPLIT, SETTING_NAMES, UNSEEN_SPLIT
from longcomp_bench.evaluation.stratify import DIFFICULTY_CLASSES

ENTRY_FORMAT: Final = "longcomp-leaderboard-entry/1"
ENTRY_SPLITS: Final = (SEEN_SPLIT, UNSEEN_SPLIT)
VALIDATION_METRICS: Final = METRIC_NAMES
METHOD_PATTERN: Final = r"^[a-z0-9][a-z0-9_.-]*$"  # also the entry's file name
DATASET_PATTERN: Final = r"^[A-Za-z0-9][A-Za-z0-9._-]*$"  # as the split registry spells datasets
SHA256_PATTERN: Final = r"^[0-9a-f]{64}$"
VERSION_PATTERN: Final = r"^[1-9][0-9]*$"  # split versions are positive integers, written as strings
URL_PATTERN: Final = r"^https?://[^\s<>\"']+$"  # http(s) only: the page turns links into anchors
# An entry scored on a split that shadows a shipped one records it (and ``leaderboard validate`` refuses it).
SHADOW_FIELDS: Final = ("dataset", "setting", "version", "manifest_sha256", "shipped_sha256")
_MAX_SHOWN_ERRORS: Final = 20


class EntryError(LongCompError, ValueError):
    """A leaderboard entry is malformed, inconsistent, or does not match its split."""


# ------------------------------------------------------------------------------------------------
# Building blocks
# ------------------------------------------------------------------------------------------------

NUMBER_OR_NULL: Final = {"type": ["number", "null"]}
COUNT: Final = {"type": "integer", "minimum": 0}
INTERVAL: Final = {
    "type": "array",
    "items": {"type": ["number", "null"]},
    "minItems": 2,
    "maxItems": 2,
}


def json_schema_regex(pattern: str) -> re.Pattern[str]:
    """``pattern`` compiled with JSON Schema's semantics of a final ``$``: the end of the string.

    (Python's ``$`` also matches before a final newline, which would let ``"mtr\n"`` through.)
    """
    if pattern.endswith("$") and not pattern.endswith("\\$"):
        pattern = pattern[:-1] + r"\Z"
    return re.compile(pattern)


def is_valid_method_name(name: str) -> bool:
    """Whether ``name`` is a valid entry name (``METHOD_PATTERN``; no control character, no newline)."""
    return bool(json_schema_regex(METHOD_PATTERN).search(name))


def _closed_object(properties: Mapping[str, Any], required: Sequence[str] | None = None) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": dict(properties),
        "required": list(properties if required is None else required),
        "additionalProperties": False,
    }


def _map_of(value_schema: Mapping[str, Any]) -> dict[str, Any]:
    return {"type": "object", "additionalProperties": dict(value_schema)}


HEADLINE: Final = _closed_object({m: NUMBER_OR_NULL for m in METRIC_NAMES})
GROUP: Final = _closed_object({"n": COUNT, "n_excluded": COUNT, **{m: NUMBER_OR_NULL for m in METRIC_NAMES}})
_SPLIT_METRICS_PROPERTIES: Final = {
    "n_agents": COUNT,
    "n_scored": COUNT,
    "n_excluded": COUNT,
    # An entry is scored on the whole split: partial scoring (allow_missing) is not a ranking.
    "n_missing": {"type": "integer", "enum": [0]},
    "headline": HEADLINE,
    "headline_std": {**HEADLINE, "type": ["object", "null"]},
    "ci": {
        "type": ["object", "null"],
        "properties": {m: INTERVAL for m in METRIC_NAMES},
        "required": list(METRIC_NAMES),
        "additionalProperties": False,
    },
    "overall": GROUP,
    "by_difficulty": _map_of(GROUP),
    "by_object_type": _map_of(GROUP),
    "by_composition": _map_of(GROUP),
}
SPLIT_METRICS: Final = _closed_object(
    {
        **_SPLIT_METRICS_PROPERTIES,
        # Optional: the difficulty classes the headline averages. Entries made before it was
        # recorded averaged each split's non-empty classes (the paper's rule).
        "headline_classes": {"type": "array", "items": {"type": "string", "enum": list(DIFFICULTY_CLASSES)}},
    },
    required=list(_SPLIT_METRICS_PROPERTIES),
)
PER_SEED: Final = _closed_object(
    {
        "seed": {"type": ["integer", "null"]},
        SEEN_SPLIT: HEADLINE,
        UNSEEN_SPLIT: HEADLINE,
        "gap": NUMBER_OR_NULL,
        "gap_ci": {**INTERVAL, "type": ["array", "null"]},
    }
)
URL_OR_NULL: Final = {"type": ["string", "null"], "pattern": URL_PATTERN}
SHADOWED_SPLIT: Final = _closed_object(
    {
        "dataset": {"type": "string", "pattern": DATASET_PATTERN},
        "setting": {"type": "string", "enum": list(SETTING_NAMES)},
        "version": {"type": "string", "pattern": VERSION_PATTERN},
        "manifest_sha256": {"type": "string", "pattern": SHA256_PATTERN},
        "shipped_sha256": {"type": "string", "pattern": SHA256_PATTERN},
    }
)
# The budget of a reference entry (docs/baselines.md): at least this many epochs of the train split
# per preset. An entry whose budget trained fewer is marked as below it on the pages.
REFERENCE_EPOCHS: Final = {"cpu": 10, "paper": 30}
# Optional: what a trained method's runs were given (``longcomp train-references`` writes it).
BUDGET: Final = _closed_object(
    {
        "preset": {"type": "string", "minLength": 1},
        "epochs": {"type": "integer", "minimum": 1},
        "max_steps": {"type": ["integer", "null"], "minimum": 1},
        "epochs_trained": COUNT,
        "steps": COUNT,
        "batch_size": {"type": "integer", "minimum": 1},
        "n_seeds": {"type": "integer", "minimum": 1},
        "device": {"type": "string", "minLength": 1},
    }
)
_ENTRY_PROPERTIES: Final = {
    "format": {"type": "string", "enum": [ENTRY_FORMAT]},
    "method": {"type": "string", "pattern": METHOD_PATTERN},
    "display_name": {"type": "string", "minLength": 1},
    "dataset": {"type": "string", "pattern": DATASET_PATTERN},
    "setting": {"type": "string", "enum": list(SETTING_NAMES)},
    "package_version": {"type": "string", "minLength": 1},
    "manifest_version": {"type": "string", "pattern": VERSION_PATTERN},
    "manifest_sha256": {"type": "string", "pattern": SHA256_PATTERN},
    "metrics": _closed_object({s: SPLIT_METRICS for s in ENTRY_SPLITS}),
    "gap": _closed_object(
        {
            "value": NUMBER_OR_NULL,
            "ci": {**INTERVAL, "type": ["array", "null"]},
            "std": NUMBER_OR_NULL,
            "relative_unseen": HEADLINE,
        }
    ),
    "seeds": _closed_object(
        {
            "n": {"type": "integer", "minimum": 1},
            "per_seed": {"type": "array", "items": PER_SEED, "minItems": 1},
        }
    ),
    "evaluation": {
        "type": "object",
        "properties": {
            "n_bootstrap": COUNT,
            "confidence": {"type": "number", "minimum": 0.0, "maximum": 1.0},
            "seed": {"type": "integer"},
        },
        "required": ["n_bootstrap", "confidence"],
        "additionalProperties": True,
    },
    "num_parameters": {"type": ["integer", "null"], "minimum": 0},
    "validation_score": {
        "type": ["object", "null"],
        "properties": {
            "metric": {"type": "string", "enum": list(VALIDATION_METRICS)},
            "split": {"type": "string", "minLength": 1},
            "value": {"type": "number"},
        },
        "required": ["metric", "split", "value"],
        "additionalProperties": False,
    },
    "code_url": URL_OR_NULL,
    "paper_url": URL_OR_NULL,
    "external_data": {"type": "boolean"},
    "command": {"type": "string", "minLength": 1},
    "notes": {"type": ["string", "null"]},
}

ENTRY_SCHEMA: Final = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "longcomp_bench leaderboard entry",
    # Optional: only an entry scored on a split that shadows a shipped one has ``shadowed_split``;
    # ``budget`` only an entry of trained runs that recorded it.
    **_closed_object(
        {**_ENTRY_PROPERTIES, "shadowed_split": SHADOWED_SPLIT, "budget": BUDGET},
        required=list(_ENTRY_PROPERTIES),
    ),
}

# ------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------


def _type_of(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "object"
    if isinstance(value, (list, tuple)):
        return "array"
    return type(value).__name__


def _matches_type(value: Any, expected: str) -> bool:
    actual = _type_of(value)
    if expected == "number":
        # JSON numbers are finite; an integer is a number, a boolean is not.
        return actual == "integer" or (actual == "number" and math.isfinite(value))
    return actual == expected


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def schema_errors(value: Any, schema: Mapping[str, Any], path: str = "") -> list[str]:
    """Every violation of ``schema`` by ``value``, as ``"<path>: <what is wrong>"`` messages.

    Args:
        value: parsed JSON (dicts, lists, str, int, float, bool, None).
        schema: a JSON Schema restricted to the keywords listed in the module docstring.
        path: where ``value`` sits in the document (dotted keys, ``[i]`` for list items).

    Returns:
        The messages, in document order; empty when ``value`` conforms.
    """
    where = path or "<entry>"
    expected = schema.get("type")
    if expected is not None:
        allowed = [expected] if isinstance(expected, str) else list(expected)
        if not any(_matches_type(value, t) for t in allowed):
            shown = _type_of(value)
            if shown == "number" and not math.isfinite(value):
                shown = f"non-finite number {value!r}"
            return [f"{where}: expected {' or '.join(allowed)}, got {shown}"]
    if value is None:
        return []
    errors: list[str] = []
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} is not one of {schema['enum']}")
    if isinstance(value, str):
        if "minLength" in schema and len(value) < schema["minLength"]:
            errors.append(f"{where}: must not be shorter than {schema['minLength']} characters")
        if "pattern" in schema and not json_schema_regex(schema["pattern"]).search(value):
            errors.append(f"{where}: {value!r} does not match {schema['pattern']}")
    if _type_of(value) in ("integer", "number"):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value!r} is below the minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{where}: {value!r} is above the maximum {schema['maximum']}")
    if isinstance(value, Mapping):
        properties = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{where}: missing required field {key!r}")
        extra = schema.get("additionalProperties", True)
        for key, item in value.items():
            if not isinstance(key, str):
                errors.append(f"{where}: key {key!r} is not a string")
            elif key in properties:
                errors.extend(schema_errors(item, properties[key], _join(path, key)))
            elif extra is False:
                errors.append(f"{where}: unknown field {key!r}")
            elif isinstance(extra, Mapping):
                errors.extend(schema_errors(item, extra, _join(path, key)))
    if isinstance(value, (list, tuple)):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{where}: needs at least {schema['minItems']} items, has {len(value)}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{where}: allows at most {schema['maxItems']} items, has {len(value)}")
        if "items" in schema:
            for i, item in enumerate(value):
                errors.extend(schema_errors(item, schema["items"], _join(path, i)))
    return errors


def entry_schema_errors(entry: Any) -> list[str]:
    """``schema_errors(entry, ENTRY_SCHEMA)``: every way ``entry`` violates the entry schema."""
    return schema_errors(entry, ENTRY_SCHEMA)


def check_entry_schema(entry: Any, source: str = "<entry>") -> None:
    """Raise ``EntryError`` naming ``source`` and the first violations when ``entry`` is not valid."""
    errors = entry_schema_errors(entry)
    if errors:
        shown = "; ".join(errors[:_MAX_SHOWN_ERRORS])
        more = f" (and {len(errors) - _MAX_SHOWN_ERRORS} more)" if len(errors) > _MAX_SHOWN_ERRORS else ""
        raise EntryError(f"{source}: not a valid leaderboard entry: {shown}{more}")
