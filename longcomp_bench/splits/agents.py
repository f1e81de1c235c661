"""The per-agent inputs of a split: identity, context labels and Kalman difficulty.

A split needs only a few columns of the feature store (``longcomp characterize``) and of the
context labels (``longcomp label``). ``read_agents`` joins them on ``(scenario_id, track_id)``
and checks that both describe the same agents.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from longcomp_bench.errors import ManifestError
from longcomp_bench.typing import Float64Array, Int64Array, StrArray

FEATURE_COLUMNS: Final = (
    "scenario_id",
    "track_id",
    "object_type",
    "kalman_2s",
    "kalman_4s",
    "kalman_6s",
    "kalman_mean",
    "difficulty_class",
)
CONTEXT_COLUMNS: Final = ("scenario_id", "track_id", "object_type", "c_e", "c_s")
CONTEXTS_FILE: Final = "contexts.parquet"
_EXAMPLES: Final = 3  # agents named in an error message


@dataclass(frozen=True, eq=False)
class SplitAgents:
    """``N`` focal agents with everything the holdout and the manifest need.

    Attributes:
        scenario_id: (N,) scenario ids.
        track_id: (N,) int64 track identities.
        object_type: (N,) ``VEHICLE`` / ``PEDESTRIAN`` / ``CYCLIST``.
        c_e: (N,) ego context labels such as ``"VEHICLE/7"``.
        c_s: (N,) social context labels.
        kalman: (N, 3) float64 Kalman difficulty in metres at 2, 4 and 6 s; -1 where undefined.
        kalman_mean: (N,) float64 mean of the valid horizons in metres; -1 when none is valid.
        difficulty_class: (N,) ``easy`` / ``medium`` / ``hard`` / ``none``.
    """

    scenario_id: StrArray
    track_id: Int64Array
    object_type: StrArray
    c_e: StrArray
    c_s: StrArray
    kalman: Float64Array
    kalman_mean: Float64Array
    difficulty_class: StrArray

    def __post_init__(self) -> None:
        n = len(self.scenario_id)
        for name in ("track_id", "object_type", "c_e", "c_s", "kalman", "kalman_mean", "difficulty_class"):
            if len(getattr(self, name)) != n:
                raise ManifestError(f"SplitAgents.{name} has {len(getattr(self, name))} rows, expected {n}")
        if self.kalman.shape != (n, 3):
            raise ManifestError(f"SplitAgents.kalman has shape {self.kalman.shape}, expected ({n}, 3)")
        for name in ("scenario_id", "c_e", "c_s", "object_type"):
            empty = np.flatnonzero(np.char.str_len(getattr(self, name).astype(str)) == 0)
            if empty.size:
                raise ManifestError(f"{empty.size} agents have an empty {name}, e.g. {self._describe(empty)}")

    def __len__(self) -> int:
        return len(self.scenario_id)

    @classmethod
    def from_arrays(
        cls,
        scenario_id: object,
        track_id: object,
        object_type: object,
        c_e: object,
        c_s: object,
        kalman: object,
        kalman_mean: object | None = None,
        difficulty_class: object | None = None,
    ) -> SplitAgents:
        """Build from array-likes, normalising dtypes; derives the mean and class when omitted.

        The derived values follow ``docs/features.md``, "Kalman difficulty": the mean of the valid (>= 0)
        horizons, -1 when none is valid; the class from the 6 s value (easy < 30 m <= medium
        < 60 m <= hard; ``none`` when undefined).
        """
        kalman_arr = np.asarray(kalman, dtype=np.float64).reshape(-1, 3)
        if kalman_mean is None:
            valid = kalman_arr >= 0
            count = valid.sum(axis=1)
            total = np.where(valid, kalman_arr, 0.0).sum(axis=1)
            kalman_mean = np.where(count > 0, total / np.maximum(count, 1), -1.0)
        if difficulty_class is None:
            six = kalman_arr[:, 2]
            difficulty_class = np.where(
                six < 0, "none", np.where(six < 30.0, "easy", np.where(six < 60.0, "medium", "hard"))
            )
        return cls(
            scenario_id=np.asarray(scenario_id).astype(str),
            track_id=np.asarray(track_id, dtype=np.int64),
            object_type=np.asarray(object_type).astype(str),
            c_e=np.asarray(c_e).astype(str),
            c_s=np.asarray(c_s).astype(str),
            kalman=kalman_arr,
            kalman_mean=np.asarray(kalman_mean, dtype=np.float64),
            difficulty_class=np.asarray(difficulty_class).astype(str),
        )

    def canonical_order(self) -> Int64Array:
        """(N,) row order sorting the agents by ``(scenario_id, track_id)``."""
        return np.lexsort((self.track_id, self.scenario_id)).astype(np.int64)

    def take(self, rows: np.ndarray) -> SplitAgents:
        """A new table with the given rows (indices or a boolean mask)."""
        return SplitAgents(
            scenario_id=self.scenario_id[rows],
            track_id=self.track_id[rows],
            object_type=self.object_type[rows],
            c_e=self.c_e[rows],
            c_s=self.c_s[rows],
            kalman=self.kalman[rows],
            kalman_mean=self.kalman_mean[rows],
            difficulty_class=self.difficulty_class[rows],
        )

    def _describe(self, rows: np.ndarray) -> str:
        return ", ".join(f"({self.scenario_id[i]}, {self.track_id[i]})" for i in rows[:_EXAMPLES])


def duplicate_keys(scenario_id: StrArray, track_id: Int64Array) -> Int64Array:
    """Rows whose ``(scenario_id, track_id)`` already occurred, in canonical key order."""
    order = np.lexsort((track_id, scenario_id))
    same = (scenario_id[order][1:] == scenario_id[order][:-1]) & (track_id[order][1:] == track_id[order][:-1])
    return order[1:][same].astype(np.int64)


def _feature_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise ManifestError(f"feature store {path} does not exist")
    # Imported here: load_split never needs the features stage. Only the columns needed here are
    # read (not the vectors), so read_features is not used, but its completeness check applies.
    from longcomp_bench.features.store import PART_GLOB
    from longcomp_bench.features.store import _check_complete as check_complete

    check_complete(path)
    files = sorted(path.glob(PART_GLOB))
    if not files:
        raise ManifestError(f"feature store {path} holds no {PART_GLOB} files")
    return files


def _read_columns(files: list[Path], columns: tuple[str, ...], what: str) -> pa.Table:
    tables = []
    for file in files:
        schema = pq.read_schema(file)
        missing = [c for c in columns if c not in schema.names]
        if missing:
            raise ManifestError(f"{what} file {file} lacks the columns {missing}")
        tables.append(pq.read_table(file, columns=list(columns)))
    return pa.concat_tables(tables, promote_options="permissive") if len(tables) > 1 else tables[0]


def _column(table: pa.Table, name: str) -> np.ndarray:
    return table.column(name).to_numpy(zero_copy_only=False)


def read_agents(features_path: str | os.PathLike[str], contexts_path: str | os.PathLike[str]) -> SplitAgents:
    """Join the feature store's Kalman columns with the context labels.

    Args:
        features_path: a feature store folder (``part-*.parquet`` files) or a single parquet file
            with the feature-store columns.
        contexts_path: ``contexts.parquet`` or the folder holding it.

    Returns:
        The agents in canonical ``(scenario_id, track_id)`` order.

    Raises:
        ManifestError: a column is missing, a key is duplicated, the two tables do not hold the
            same agents, or their object types disagree; the message names example agents.
    """
    features_path = Path(features_path)
    contexts_path = Path(contexts_path)
    if contexts_path.is_dir():
        contexts_path = contexts_path / CONTEXTS_FILE
    if not contexts_path.is_file():
        raise ManifestError(f"context labels {contexts_path} do not exist")
    feats = _read_columns(_feature_files(features_path), FEATURE_COLUMNS, "feature")
    ctx = _read_columns([contexts_path], CONTEXT_COLUMNS, "contexts")

    f_sid = _column(feats, "scenario_id").astype(str)
    f_tid = _column(feats, "track_id").astype(np.int64)
    c_sid = _column(ctx, "scenario_id").astype(str)
    c_tid = _column(ctx, "track_id").astype(np.int64)
    for sid, tid, where in ((f_sid, f_tid, features_path), (c_sid, c_tid, contexts_path)):
        dup = duplicate_keys(sid, tid)
        if dup.size:
            examples = ", ".join(f"({sid[i]}, {tid[i]})" for i in dup[:_EXAMPLES])
            raise ManifestError(f"{where} lists {dup.size} agents more than once, e.g. {examples}")

    f_order = np.lexsort((f_tid, f_sid))
    c_order = np.lexsort((c_tid, c_sid))
    if len(f_order) != len(c_order) or not (
        np.array_equal(f_sid[f_order], c_sid[c_order]) and np.array_equal(f_tid[f_order], c_tid[c_order])
    ):
        f_keys = set(zip(f_sid.tolist(), f_tid.tolist()))
        c_keys = set(zip(c_sid.tolist(), c_tid.tolist()))
        only_f = sorted(f_keys - c_keys)
        only_c = sorted(c_keys - f_keys)
        raise ManifestError(
            f"features {features_path} and contexts {contexts_path} describe different agents: "
            f"{len(only_f)} only in the features (e.g. {only_f[:_EXAMPLES]}), "
            f"{len(only_c)} only in the contexts (e.g. {only_c[:_EXAMPLES]})"
        )
    f_type = _column(feats, "object_type").astype(str)[f_order]
    c_type = _column(ctx, "object_type").astype(str)[c_order]
    differ = np.flatnonzero(f_type != c_type)
    if differ.size:
        i = f_order[differ[0]]
        raise ManifestError(
            f"{differ.size} agents have different object types in {features_path} and {contexts_path}, "
            f"e.g. ({f_sid[i]}, {f_tid[i]}): {f_type[differ[0]]} vs {c_type[differ[0]]}"
        )
    kalman = np.stack(
        [_column(feats, c).astype(np.float64) for c in ("kalman_2s", "kalman_4s", "kalman_6s")], 1
    )
    return SplitAgents(
        scenario_id=f_sid[f_order],
        track_id=f_tid[f_order],
        object_type=f_type,
        c_e=_column(ctx, "c_e").astype(str)[c_order],
        c_s=_column(ctx, "c_s").astype(str)[c_order],
        kalman=kalman[f_order],
        kalman_mean=_column(feats, "kalman_mean").astype(np.float64)[f_order],
        difficulty_class=_column(feats, "difficulty_class").astype(str)[f_order],
    )
