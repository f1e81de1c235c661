"""Fast construction of the many small frozen model objects a decoder or reader builds.

One WOMD scenario becomes thousands of ``BoundarySegment``, ``LaneNeighbor``, ``Lane`` and
``Polyline`` objects. The ``__init__`` that ``dataclass(frozen=True)`` generates assigns every
field through ``object.__setattr__``, which makes it about three times slower than filling the
instance dict directly. ``frozen_factory`` returns a constructor that does the latter, for
classes where that gives the very same object: plain frozen dataclasses without ``__slots__``,
``__post_init__`` or an ``__init__`` of their own. For any other class it returns the class.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["frozen_factory", "supports_fast_construction"]


def supports_fast_construction(cls: type) -> bool:
    """Whether filling ``__dict__`` builds the same instance as ``cls(**fields)``."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        return False
    params = cls.__dataclass_params__  # type: ignore[attr-defined]
    if not params.frozen or not params.init:
        return False
    for klass in cls.__mro__[:-1]:  # every class but object
        if "__slots__" in vars(klass) or "__post_init__" in vars(klass):
            return False
        if "__init__" in vars(klass) and klass is not cls:
            return False  # an inherited hand-written initializer
    # The generated initializer must only assign the given fields: no init=False field, and no
    # InitVar or ClassVar pseudo-field (those are in __dataclass_fields__ but not in fields()).
    fields = dataclasses.fields(cls)
    return all(f.init for f in fields) and len(fields) == len(cls.__dataclass_fields__)  # type: ignore[attr-defined]

def frozen_factory(cls: type[T]) -> Callable[..., T]:
    """A constructor ``make(**fields)`` equal to ``cls(**fields)``; every field must be given.

    Defaults are not applied, so callers pass all fields (tests check that the objects built
    equal those of the normal constructor, field set included).
    """
    if not supports_fast_construction(cls):
        return cls
    new = object.__new__

    def make(**fields: Any) -> T:
        obj = new(cls)
        obj.__dict__.update(fields)
        return obj

    make.__doc__ = f"Build a {cls.__name__} from all of its fields (see ``frozen_factory``)."
    return make
