"""Building the many small model objects a decoder, reader or writer creates, fast.

One WOMD scenario becomes thousands of ``BoundarySegment``, ``LaneNeighbor``, ``Lane`` and
``Polyline`` objects. The ``__init__`` that ``dataclass(frozen=True)`` generates assigns every
field through ``object.__setattr__``, which makes it about three times slower than filling the
instance dict directly. ``frozen_factory`` returns a constructor that does the latter, for
classes where that gives the very same object: plain frozen dataclasses without ``__slots__``,
``__post_init__`` or an ``__init__`` of their own. For any other class it returns the class.

``relaxed_gc`` raises the cyclic garbage collector's first threshold for the duration of a
block: a scenario allocates tens of thousands of containers (objects, SD dicts, lists), none of
them in reference cycles, so they are freed by reference counting, while the default threshold
(700 allocations) would run a collection every few hundred of them, about 15% of a conversion.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
from collections.abc import Callable, Iterator
from typing import Any, Final, TypeVar

T = TypeVar("T")

__all__ = ["RELAXED_GC_THRESHOLD", "frozen_factory", "relaxed_gc", "supports_fast_construction"]

# Allocations between two young-generation collections inside ``relaxed_gc``: a few scenarios'
# worth, so cyclic garbage made meanwhile (by anyone) still gets collected regularly.
RELAXED_GC_THRESHOLD: Final = 200_000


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
    return all(f.init for f in fields) and len(fields) == len(cls.__dataclass_fields__)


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


@contextlib.contextmanager
def relaxed_gc(threshold: int = RELAXED_GC_THRESHOLD) -> Iterator[None]:
    """Run the block with the collector's first threshold at least ``threshold``, then restore it.

    The collector stays enabled (and ``gc.collect`` works as usual); it only runs less often.
    """
    old = gc.get_threshold()
    if old[0]:  # 0 means automatic collection is off; leave it off
        gc.set_threshold(max(old[0], threshold), *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)
