"""One base for the stages' frozen dataclass configs: dict and JSON round trip, fingerprint, strict keys.

A config class derives from ``ConfigBase`` and stays a ``@dataclass(frozen=True)``::

    @dataclass(frozen=True)
    class ContextConfig(ConfigBase):
        latent_dim: int = 16
        ...

    ContextConfig.from_dict({"latent_dim": 8})      # ContextConfig(latent_dim=8, ...)
    ContextConfig.from_dict({"latnet_dim": 8})      # ConfigError: ContextConfig: unknown key 'latnet_dim' ...

``from_dict`` is the inverse of ``to_dict`` (``dataclasses.asdict``) after a JSON round trip:
lists become tuples again where the field holds a tuple (at any depth), and a field whose default
is itself a dataclass config is rebuilt from its dict, with the same checks. A key the class does
not have is a ``ConfigError`` naming the key and the class (never dropped in silence: a stored
config that cannot be read as written must not be read at all); a missing key takes the field's
default. Classes whose stored form has a history (``SplitConfig``: the legacy rules of cards
written before a field existed; ``SynthConfig``: post-v1 fields written only when they differ from
their default) keep their own ``to_dict`` or wrap ``from_dict``.

Standard library only, plus the package's error types.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any, TypeVar

from longcomp_bench.core.hashing import sha256_json
from longcomp_bench.errors import ConfigError

C = TypeVar("C", bound="ConfigBase")
D = TypeVar("D")


def field_default(f: dataclasses.Field[Any]) -> Any:
    """A dataclass field's default value (its factory called), ``dataclasses.MISSING`` when it has none."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _holds_tuple(f: dataclasses.Field[Any]) -> bool:
    """Whether the field is annotated (or defaults) as a tuple, so stored lists are tuples again."""
    annotation = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    return "tuple" in str(annotation).lower() or isinstance(field_default(f), tuple)


def _as_tuples(value: Any) -> Any:
    """Lists, at any depth, as tuples (JSON has no tuples; frozen configs hold them)."""
    if isinstance(value, (list, tuple)):
        return tuple(_as_tuples(v) for v in value)
    return value


def config_kwargs(cls: type, data: Mapping[str, Any], where: str | None = None) -> dict[str, Any]:
    """Constructor arguments of the dataclass ``cls`` from its stored dict ``data``.

    Args:
        cls: a dataclass type.
        data: field name -> stored value (JSON-like: lists for tuples, dicts for nested configs).
        where: how messages name the config (default ``cls.__name__``; nested configs get
            ``Outer.field``).

    Returns:
        field name -> value, for the keys present in ``data``.

    Raises:
        ConfigError: ``data`` is not a mapping, or holds a key that ``cls`` has no field for.
    """
    name = where or cls.__name__
    if not isinstance(data, Mapping):
        raise ConfigError(f"{name}: expected a mapping of field names to values, got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise ConfigError(
            f"{name}: unknown key {unknown[0]!r}"
            f"{f' (and {len(unknown) - 1} more: {unknown[1:]})' if len(unknown) > 1 else ''}; "
            f"expected a subset of {sorted(known)}"
        )
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        f = known[key]
        default = field_default(f)
        if dataclasses.is_dataclass(default) and not isinstance(default, type) and isinstance(value, Mapping):
            kwargs[key] = build_config(type(default), value, f"{name}.{key}")
        elif _holds_tuple(f) and isinstance(value, list):
            kwargs[key] = _as_tuples(value)
        else:
            kwargs[key] = value
    return kwargs


def build_config(cls: type[D], data: Mapping[str, Any], where: str | None = None) -> D:
    """An instance of the dataclass ``cls`` from its stored dict (see ``config_kwargs``).

    A ``ConfigBase`` subclass is built through its own ``from_dict``, so a class that wraps it
    (legacy defaults) is honoured when nested too.
    """
    if issubclass(cls, ConfigBase):
        return cls.from_dict(data, where=where)
    return cls(**config_kwargs(cls, data, where))


class ConfigBase:
    """Serialization shared by the frozen dataclass configs (``to_dict``/``from_dict``/``to_json``/``fingerprint``)."""

    def to_dict(self) -> dict[str, Any]:
        """The config as plain nested values (``dataclasses.asdict``: nested configs as dicts)."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]  # every subclass is a dataclass

    def to_json(self) -> str:
        """``to_dict`` as JSON: sorted keys, one-space indent (the form stored beside artifacts)."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    def fingerprint(self) -> str:
        """Hex sha256 of ``to_dict`` as canonical JSON: equal configs, equal fingerprints."""
        return sha256_json(self.to_dict())

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any], *, where: str | None = None) -> C:
        """The inverse of ``to_dict``; unknown keys raise ``ConfigError``, missing keys take the defaults.

        Args:
            data: the stored dict.
            where: how messages name the config (nested configs: ``Outer.field``).

        Raises:
            ConfigError: a key the class has no field for (named with the class), or a value the
                class' own checks refuse.
        """
        return cls(**config_kwargs(cls, data, where))
