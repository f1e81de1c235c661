"""What every baseline shares: focal-agent extraction from scenarios, frames and the prediction record.

A baseline forecasts ``N`` focal agents, each named by ``(scenario_id, track_id)`` where
``track_id`` is the int64 identity of ``longcomp_bench.io.scenario.track_id_to_int``. Histories are
aligned so that index ``T_HIST - 1`` is the scenario's current step; missing steps (before the
track appears, or a shorter log) are invalid. Predictions are ``K = 6`` trajectories of
``T_FUT = 80`` steps in the dataset's global frame, with probabilities summing to 1.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, cast

import numpy as np

from longcomp_bench.core.constants import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES, STEP_SECONDS
from longcomp_bench.core.geometry import last_valid_index, to_global, to_local
from longcomp_bench.errors import ManifestError, SubmissionError
from longcomp_bench.io.database import require_scenarios
from longcomp_bench.io.scenario import FOCAL_TYPES, OBJECT_TYPES, Scenario
from longcomp_bench.io.source import ScenarioSource
from longcomp_bench.typing import BoolArray, Float32Array, Float64Array, FloatArray, Int64Array, StrArray

if TYPE_CHECKING:
    from longcomp_bench.evaluation.submission import Submission

# The baselines' short names for the kernel's facts (longcomp_bench.core.constants).
T_HIST: Final = HISTORY_STEPS  # 11 history steps, the last one is "now"
T_FUT: Final = FUTURE_STEPS  # 80 future steps (8 s at 10 Hz)
DT: Final = STEP_SECONDS  # 0.1 s between steps
AGENT_TYPES: Final = ("VEHICLE", "PEDESTRIAN", "CYCLIST", "OTHER")  # agent one-hot order; UNSET -> OTHER


def agent_type_index(object_types: StrArray) -> Int64Array:
    """(N,) index into ``AGENT_TYPES`` of ScenarioNet type strings; unknown types map to ``OTHER``."""
    lookup = {name: i for i, name in enumerate(AGENT_TYPES)}
    other = lookup["OTHER"]
    return np.array([lookup.get(str(t), other) for t in object_types], dtype=np.int64)


def focal_type_index(object_types: StrArray) -> Int64Array:
    """(N,) index into ``FOCAL_TYPES`` (vehicle 0, pedestrian 1, cyclist 2); other types count as vehicles.

    Only the three focal types are ever forecast (``docs/features.md``, "Focal agents"); a manifest never holds
    another, so the fallback only matters for hand-built inputs.
    """
    lookup = {name: i for i, name in enumerate(FOCAL_TYPES)}
    return np.array([lookup.get(str(t), 0) for t in object_types], dtype=np.int64)


@dataclass(frozen=True)
class InMemoryScenarios:
    """A ``ScenarioSource`` over scenarios already loaded (tests, small jobs)."""

    scenarios: tuple[Scenario, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_id", {s.scenario_id: s for s in self.scenarios})

    @property
    def scenario_ids(self) -> list[str]:
        """Ids of the scenarios held, in the given order."""
        return [s.scenario_id for s in self.scenarios]

    def get(self, scenario_id: str) -> Scenario:
        """The loaded scenario with id ``scenario_id``; ``ManifestError`` naming it when absent."""
        found = self._by_id.get(scenario_id)  # type: ignore[attr-defined]
        if found is None:
            raise ManifestError(
                f"scenario {scenario_id!r} is not among the {len(self.scenarios)} given scenarios"
            )
        return found


def as_source(
    scenarios: ScenarioSource | Sequence[Scenario] | Iterable[Scenario] | str | os.PathLike[str],
) -> ScenarioSource:
    """A by-id view of a database folder (opened lazily), a ``ScenarioSource`` or loaded scenarios."""
    if isinstance(scenarios, (str, os.PathLike)):
        from longcomp_bench.io.database import read_database

        return read_database(scenarios)
    if hasattr(scenarios, "get") and not isinstance(scenarios, dict):
        return cast(ScenarioSource, scenarios)  # it has get(): a source, whatever its class
    return InMemoryScenarios(tuple(scenarios))


@dataclass(frozen=True, eq=False)
class FocalAgents:
    """History and future of ``N`` focal agents in the dataset's global frame.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        object_type: (N,) ScenarioNet type strings.
        history_xy: (N, T_HIST, 2) positions in metres; index ``T_HIST - 1`` is the current step.
        history_velocity: (N, T_HIST, 2) velocities in m/s.
        history_heading: (N, T_HIST) yaw in radians.
        history_valid: (N, T_HIST) validity of each history step.
        future_xy: (N, T_FUT, 2) ground-truth future positions in metres.
        future_valid: (N, T_FUT) validity of each future step.
    """

    scenario_id: StrArray
    track_id: Int64Array
    object_type: StrArray
    history_xy: Float64Array
    history_velocity: Float64Array
    history_heading: Float64Array
    history_valid: BoolArray
    future_xy: Float64Array
    future_valid: BoolArray

    def __len__(self) -> int:
        return int(self.track_id.shape[0])


def track_rows(scenario: Scenario, track_ids: Int64Array) -> Int64Array:
    """(N,) rows of ``scenario.tracks`` holding the int64 identities ``track_ids``.

    Raises:
        ManifestError: naming the scenario and the first track that is absent.
    """
    ids = scenario.tracks.int_ids()
    track_ids = np.asarray(track_ids, dtype=np.int64)
    if len(ids) == 0:
        if len(track_ids):
            raise ManifestError(
                f"track {int(track_ids[0])} is not in scenario {scenario.scenario_id!r} (no tracks)"
            )
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.clip(np.searchsorted(ids[order], track_ids), 0, len(ids) - 1)
    found = ids[order][pos] == track_ids
    if not np.all(found):
        missing = int(track_ids[~found][0])
        raise ManifestError(f"track {missing} is not in scenario {scenario.scenario_id!r}")
    return order[pos].astype(np.int64)


def time_windows(scenario: Scenario) -> tuple[Int64Array, BoolArray, Int64Array, BoolArray]:
    """Step indices of the aligned history and future windows of ``scenario``.

    Returns:
        history_steps (T_HIST,) and history_inside (T_HIST,): scenario step of each history slot and
        whether it exists; future_steps (T_FUT,) and future_inside (T_FUT,) likewise.
    """
    current = scenario.current_time_index
    history_steps = np.arange(current - T_HIST + 1, current + 1)
    future_steps = np.arange(current + 1, current + 1 + T_FUT)
    history_inside = history_steps >= 0
    future_inside = future_steps < scenario.num_steps
    return (
        np.clip(history_steps, 0, scenario.num_steps - 1),
        history_inside,
        np.clip(future_steps, 0, scenario.num_steps - 1),
        future_inside,
    )


def extract_focal(scenario: Scenario, track_ids: Int64Array) -> FocalAgents:
    """History and future of the given tracks of one scenario, vectorized over the tracks.

    Args:
        scenario: the scenario.
        track_ids: (N,) int64 identities of the focal tracks.

    Returns:
        The tracks' aligned windows in the global frame.
    """
    track_ids = np.asarray(track_ids, dtype=np.int64)
    rows = track_rows(scenario, track_ids)
    tracks = scenario.tracks
    h_steps, h_inside, f_steps, f_inside = time_windows(scenario)
    return FocalAgents(
        scenario_id=np.full(len(rows), scenario.scenario_id, dtype=object).astype(str),
        track_id=track_ids,
        object_type=tracks.object_types[rows].astype(str),
        history_xy=tracks.position[rows][:, h_steps, :2].astype(np.float64),
        history_velocity=tracks.velocity[rows][:, h_steps, :2].astype(np.float64),
        history_heading=tracks.heading[rows][:, h_steps].astype(np.float64),
        history_valid=tracks.valid[rows][:, h_steps] & h_inside[None, :],
        future_xy=tracks.position[rows][:, f_steps, :2].astype(np.float64),
        future_valid=tracks.valid[rows][:, f_steps] & f_inside[None, :],
    )


def group_keys(scenario_ids: StrArray, track_ids: Int64Array) -> list[tuple[str, Int64Array, Int64Array]]:
    """Group agent keys by scenario, scenarios in order of first appearance.

    Returns:
        One ``(scenario_id, positions, track_ids)`` per scenario, where ``positions`` are the rows of
        the keys in the input order.
    """
    scenario_ids = np.asarray(scenario_ids).astype(str)
    track_ids = np.asarray(track_ids, dtype=np.int64)
    unique, first, inverse = np.unique(scenario_ids, return_index=True, return_inverse=True)
    # One stable sort instead of a scan per scenario keeps this O(N log N) on large splits.
    by_scenario = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[by_scenario], np.arange(len(unique) + 1))
    groups = []
    for u in np.argsort(first, kind="stable"):
        positions = by_scenario[bounds[u] : bounds[u + 1]]
        groups.append((str(unique[u]), positions, track_ids[positions]))
    return groups


def iter_focal_agents(
    source: ScenarioSource, scenario_ids: StrArray, track_ids: Int64Array
) -> Iterator[tuple[Int64Array, FocalAgents]]:
    """Stream the focal agents of a split one scenario at a time (bounded memory).

    Yields:
        ``(positions, agents)``: the rows of the keys in the input order, and their windows.
    """
    for scenario_id, positions, tids in group_keys(scenario_ids, track_ids):
        yield positions, extract_focal(get_scenario(source, scenario_id), tids)


def get_scenario(source: ScenarioSource, scenario_id: str) -> Scenario:
    """``source.get(scenario_id)``, with the package's error when the scenario is absent.

    Raises:
        ManifestError: naming the scenario and the source (instead of a bare ``KeyError``).
    """
    try:
        return source.get(scenario_id)
    except KeyError:
        where = getattr(source, "root", None) or type(source).__name__
        raise ManifestError(f"scenario {scenario_id!r} is not in database {where}") from None


@dataclass(frozen=True, eq=False)
class Predictions:
    """Forecasts of ``N`` agents, in the dataset's global frame.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        trajectories: (N, 6, 80, 2) float32 positions in metres.
        probabilities: (N, 6) float32, non-negative, summing to 1 per agent.
    """

    scenario_id: StrArray
    track_id: Int64Array
    trajectories: Float32Array
    probabilities: Float32Array

    def __post_init__(self) -> None:
        n = len(self.scenario_id)
        if self.trajectories.shape != (n, NUM_MODES, T_FUT, 2):
            raise SubmissionError(
                f"trajectories have shape {self.trajectories.shape}, expected ({n}, 6, 80, 2)"
            )
        if self.probabilities.shape != (n, NUM_MODES):
            raise SubmissionError(f"probabilities have shape {self.probabilities.shape}, expected ({n}, 6)")
        if len(self.track_id) != n:
            raise SubmissionError(f"{len(self.track_id)} track ids for {n} scenario ids")

    def __len__(self) -> int:
        return len(self.scenario_id)

    @classmethod
    def concatenate(cls, parts: Sequence[Predictions]) -> Predictions:
        """Join predictions of disjoint agent sets, in the given order."""
        if not parts:
            return cls.empty()
        return cls(
            scenario_id=np.concatenate([p.scenario_id for p in parts]).astype(str),
            track_id=np.concatenate([p.track_id for p in parts]).astype(np.int64),
            trajectories=np.concatenate([p.trajectories for p in parts]).astype(np.float32),
            probabilities=np.concatenate([p.probabilities for p in parts]).astype(np.float32),
        )

    @classmethod
    def empty(cls) -> Predictions:
        """Forecasts of no agent: (0, 6, 80, 2) trajectories and (0, 6) probabilities."""
        return cls(
            scenario_id=np.zeros(0, dtype=str),
            track_id=np.zeros(0, dtype=np.int64),
            trajectories=np.zeros((0, NUM_MODES, T_FUT, 2), dtype=np.float32),
            probabilities=np.zeros((0, NUM_MODES), dtype=np.float32),
        )

    def take(self, rows: np.ndarray) -> Predictions:
        """The forecasts of the agents at ``rows`` (indices or a boolean mask), in that order."""
        return Predictions(
            self.scenario_id[rows], self.track_id[rows], self.trajectories[rows], self.probabilities[rows]
        )

    def to_submission(
        self,
        *,
        dataset: str,
        setting: str,
        split: str,
        method: str,
        manifest_sha256: str,
        extra: dict[str, Any] | None = None,
    ) -> Submission:
        """The evaluator's ``Submission`` holding these forecasts, with its meta fields."""
        from longcomp_bench.evaluation.submission import Submission

        return Submission.from_arrays(
            self.scenario_id,
            self.track_id,
            self.trajectories,
            self.probabilities,
            dataset=dataset,
            setting=setting,
            split=split,
            method=method,
            manifest_sha256=manifest_sha256,
            extra=extra,
        )

    def write(
        self,
        path: str | Path,
        *,
        dataset: str,
        setting: str,
        split: str,
        method: str,
        manifest_sha256: str,
        extra: dict[str, Any] | None = None,
    ) -> Path:
        """Write a submission file (``.npz`` or ``.parquet`` by suffix), replacing one already there."""
        submission = self.to_submission(
            dataset=dataset,
            setting=setting,
            split=split,
            method=method,
            manifest_sha256=manifest_sha256,
            extra=extra,
        )
        return submission.write(Path(path), overwrite=True)


def predict_split(
    forecaster: Callable[[FocalAgents], tuple[FloatArray, FloatArray]],
    source: ScenarioSource | Sequence[Scenario] | str | os.PathLike[str],
    scenario_ids: StrArray,
    track_ids: Int64Array,
) -> Predictions:
    """Run a history-only forecaster over a split, one scenario at a time.

    Args:
        forecaster: maps the focal agents of one scenario to ``(trajectories (n, 6, 80, 2),
            probabilities (n, 6))`` in the global frame.
        source: the scenario database (a folder, a ``ScenarioSource`` or loaded scenarios).
        scenario_ids: (N,) scenario id of each agent.
        track_ids: (N,) track identity of each agent.

    Returns:
        Predictions in the order of the given keys.

    Raises:
        ManifestError: (before any forecast) the source lacks scenarios of the keys, named.
    """
    source = as_source(source)
    name = getattr(forecaster, "name", type(forecaster).__name__)
    require_scenarios(source, scenario_ids, needed_by=f"the {len(track_ids)} agents given to {name}")
    n = len(track_ids)
    trajectories = np.zeros((n, NUM_MODES, T_FUT, 2), dtype=np.float32)
    probabilities = np.zeros((n, NUM_MODES), dtype=np.float32)
    for positions, agents in iter_focal_agents(source, scenario_ids, track_ids):
        traj, prob = forecaster(agents)
        trajectories[positions] = traj
        probabilities[positions] = prob
    return Predictions(
        scenario_id=np.asarray(scenario_ids).astype(str),
        track_id=np.asarray(track_ids, dtype=np.int64),
        trajectories=trajectories,
        probabilities=probabilities,
    )


__all__ = [
    "AGENT_TYPES",
    "DT",
    "NUM_MODES",
    "OBJECT_TYPES",
    "T_FUT",
    "T_HIST",
    "FocalAgents",
    "InMemoryScenarios",
    "Predictions",
    "ScenarioSource",
    "agent_type_index",
    "as_source",
    "extract_focal",
    "focal_type_index",
    "get_scenario",
    "group_keys",
    "iter_focal_agents",
    "last_valid_index",
    "predict_split",
    "to_global",
    "to_local",
    "track_rows",
]
