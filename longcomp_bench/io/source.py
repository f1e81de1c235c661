"""The one way the package reaches scenarios by id: the ``ScenarioSource`` protocol and its variants.

``ScenarioDatabase`` (``io.database.read_database``) is all of them; a test or a small job can
pass anything with the same methods (``baselines.common.InMemoryScenarios`` over loaded
scenarios, a ``dict`` where a mapping is accepted).

* ``ScenarioSource``: ``get(scenario_id) -> Scenario``, raising (``KeyError`` or one of the
  project's errors, naming the id) when the source lacks it. What the baselines read.
* ``ScenarioCatalog``: a source that also lists its ``scenario_ids``, so a caller can check
  before any work starts that every scenario it needs is there (what a split checks).
* ``ScenarioFileSource``: a catalog backed by ScenarioNet files, with their ``paths`` and
  ``summary`` entries (what exporting a split as a ScenarioNet database needs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from longcomp_bench.io.scenario import Scenario


@runtime_checkable
class ScenarioSource(Protocol):
    """Anything that returns a scenario by id."""

    def get(self, scenario_id: str) -> Scenario:
        """The scenario with id ``scenario_id``; an error naming it when the source lacks it."""
        ...


@runtime_checkable
class ScenarioCatalog(ScenarioSource, Protocol):
    """A ``ScenarioSource`` that lists the ids it holds."""

    @property
    def scenario_ids(self) -> list[str]:
        """Ids of the scenarios the source holds."""
        ...


@runtime_checkable
class ScenarioFileSource(ScenarioCatalog, Protocol):
    """A ``ScenarioCatalog`` backed by ScenarioNet files."""

    @property
    def paths(self) -> list[Path]:
        """Paths of the scenario files, in ``scenario_ids`` order."""
        ...

    def summary(self, scenario_id: str) -> dict[str, Any]:
        """The summary entry of one scenario (its metadata without the arrays)."""
        ...
