"""Submissions from the prediction dumps of MTR's and UniTraj's own evaluation code.

Both codebases collect, during evaluation, one dict per predicted agent with the same keys:

* ``scenario_id``: the scenario id (WOMD's for MTR; the ScenarioNet ``metadata.scenario_id`` for UniTraj);
* ``object_id``: the track id (WOMD's integer ``Track.id`` for MTR; the ScenarioNet track key, a
  string, for UniTraj);
* ``object_type``: the agent type (a ``TYPE_*`` string for MTR, an integer code for UniTraj);
* ``pred_trajs``: (K, T, 2) predicted x, y in metres, **in the global frame**: both
  ``generate_prediction_dicts`` (MTR, ``mtr/datasets/waymo/waymo_dataset.py``) and
  ``compute_official_evaluation`` (UniTraj, ``unitraj/models/base_model/base_model.py``) rotate
  the agent-centric model output by the agent's heading and add its position (UniTraj also adds
  the scenario's ``metadata.map_center``, zero for the databases this package writes);
* ``pred_scores``: (K,) mode scores, not normalised (MTR: softmax over its 64 queries, then the
  6 kept by NMS);
* ``gt_trajs``: (T_total, 10) the agent's whole track in the dataset frame, ``[x, y, z, length,
  width, height, heading, vx, vy, valid]``; ``T_total - T - 1`` is the current step;
* ``track_index_to_predict``: the agent's row in the scenario's track list.

MTR's ``tools/eval_utils/eval_utils.py`` pickles the list (one inner list per scene) to
``result.pkl``; UniTraj keeps the flat list in ``model.pred_dicts`` (the input its
``waymo_eval.py --pred_infos`` reads), which ``pickle.dump`` writes to a file. Either file, or
several (one per GPU), converts as follows:

* trajectories are kept as given when ``frame="global"``; with ``frame="agent"`` (a dump taken
  before that world transform) they are moved into the global frame with the current pose in
  ``gt_trajs``. Unless ``check_frame=False``, the first predicted step must lie within
  ``FRAME_CHECK_M`` of the agent's current position for most agents, and a dump that looks
  agent-centred (or offset, e.g. by a ``map_center``) is refused with the reason;
* a LongComp submission holds 80 future steps after the 11th (current) step: a dump with another
  horizon, or whose ``gt_trajs`` put the current step elsewhere (UniTraj's ``past_len`` /
  ``future_len``), is refused with the settings to use (``past_len: 11``, ``future_len: 80``);
* probabilities are the scores divided by their sum, as both codebases' own evaluation does; a
  dump with more than 6 modes keeps the 6 highest-scoring ones (then renormalised), fewer is refused;
* track ids become the int64 identities of ``longcomp_bench.io.scenario.track_id_to_int``.

The pickles are read with an unpickler that only builds numpy arrays, numpy scalars and plain
Python values, so a dump cannot run code while it is imported.
"""

from __future__ import annotations

import io
import os
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.constants import FUTURE_STEPS, NUM_MODES
from longcomp_bench.evaluation.submission import Submission
from longcomp_bench.io.scenario import WOMD_CURRENT_INDEX, track_id_to_int
from longcomp_bench.typing import Float64Array

IMPORT_FORMATS: Final = {
    "mtr": "MTR's result.pkl (tools/eval_utils/eval_utils.py: generate_prediction_dicts, one list per scene)",
    "unitraj": "UniTraj's pickled model.pred_dicts (base_model.compute_official_evaluation, a flat list)",
}
FRAMES: Final = ("global", "agent")
FRAME_CHECK_M: Final = (
    10.0  # metres: the first predicted step (0.1 s ahead) of a sane forecast lies this close
)
GT_X, GT_Y, GT_HEADING, GT_VALID = (
    0,
    1,
    6,
    9,
)  # columns of gt_trajs (x, y, z, l, w, h, heading, vx, vy, valid)
REQUIRED_KEYS: Final = ("scenario_id", "object_id", "pred_trajs", "pred_scores")
_SHOWN: Final = 5
_NUMPY_GLOBALS: Final = frozenset({"_reconstruct", "ndarray", "dtype", "scalar", "_frombuffer"})
_PLAIN_GLOBALS: Final = frozenset(
    {("collections", "OrderedDict"), ("builtins", "slice"), ("builtins", "complex")}
)


class _DumpUnpickler(pickle.Unpickler):
    """Builds numpy arrays, numpy scalars and plain values only; refuses every other global."""

    def find_class(self, module: str, name: str) -> Any:
        numpy_array = module.split(".")[0] == "numpy" and (
            name in _NUMPY_GLOBALS or (module == "numpy.dtypes" and name.endswith("DType"))
        )
        if numpy_array or (module, name) in _PLAIN_GLOBALS:
            return super().find_class(module, name)
        hint = " (convert tensors with .cpu().numpy() before pickling)" if module.startswith("torch") else ""
        raise pickle.UnpicklingError(
            f"refusing to build {module}.{name}: a prediction dump holds numpy arrays and plain values only{hint}"
        )


def read_dump(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The per-agent dicts of one dump file, flattened (MTR nests them per scene).

    Raises:
        SubmissionError: the file is unreadable, not a list of dicts, or holds something else.
    """
    source = Path(path)
    try:
        data = _DumpUnpickler(io.BytesIO(source.read_bytes())).load()
    except OSError as exc:
        raise SubmissionError(f"{source}: cannot read prediction dump: {exc}") from exc
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError) as exc:
        raise SubmissionError(f"{source}: not a prediction dump pickle: {exc}") from exc
    if not isinstance(data, (list, tuple)):
        raise SubmissionError(
            f"{source}: a prediction dump is a list of per-agent dicts, got {type(data).__name__}"
        )
    flat: list[dict[str, Any]] = []
    for entry in data:  # one level of nesting: MTR's per-scene lists
        items = entry if isinstance(entry, (list, tuple)) else [entry]
        for item in items:
            if not isinstance(item, dict):
                raise SubmissionError(f"{source}: expected per-agent dicts, found a {type(item).__name__}")
            flat.append(item)
    for item in flat[:1]:
        missing = [k for k in REQUIRED_KEYS if k not in item]
        if missing:
            raise SubmissionError(
                f"{source}: prediction dicts lack {', '.join(missing)} (have {sorted(item)})"
            )
    return flat


def _as_text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        return _as_text(value.item())
    return str(value)


def _stack(records: list[dict[str, Any]], key: str, source: str) -> np.ndarray:
    try:
        return np.stack([np.asarray(r[key], dtype=np.float64) for r in records])
    except (KeyError, ValueError) as exc:
        raise SubmissionError(
            f"{source}: {key} of the agents cannot be stacked into one array ({exc}); every "
            f"agent needs the same number of modes and steps"
        ) from exc


def _describe(scenario_id: np.ndarray, object_id: np.ndarray, mask: np.ndarray | np.bool_) -> str:
    rows = np.flatnonzero(mask)[:_SHOWN]
    return ", ".join(f"({scenario_id[r]}, {object_id[r]})" for r in rows)


def _pose(gt: Float64Array, current: int) -> tuple[Float64Array, Float64Array, np.ndarray]:
    """(N, 2) current positions, (N,) headings and (N,) validity from ``gt_trajs`` (N, T_total, 10)."""
    now = gt[:, current]
    return now[:, [GT_X, GT_Y]], now[:, GT_HEADING], now[:, GT_VALID] > 0


def _agent_to_global(points: Float64Array, origin: Float64Array, heading: Float64Array) -> Float64Array:
    """(N, K, T, 2) agent-frame points -> global frame: rotate by each heading, then add each origin."""
    c = np.cos(heading)[:, None, None]
    s = np.sin(heading)[:, None, None]
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1) + origin[:, None, None, :]


def _check_frame(
    trajectories: Float64Array, position: Float64Array, known: np.ndarray, frame: str, source: str
) -> None:
    """Refuse a dump whose forecasts do not start at the agents' current positions."""
    if not known.any():
        return
    first = trajectories[known, :, 0, :]  # (n, K, 2), 0.1 s ahead
    start = np.linalg.norm(first - position[known, None, :], axis=-1).min(axis=1)
    typical = float(np.median(start))
    if typical <= FRAME_CHECK_M:
        return
    centred = float(np.median(np.linalg.norm(first, axis=-1).min(axis=1)))
    if frame == "global" and centred <= FRAME_CHECK_M:
        raise SubmissionError(
            f"{source}: the forecasts start a median {typical:.1f} m from the agents' current positions but "
            f"{centred:.1f} m from the origin: they are in each agent's frame, not the global one; import them "
            f"with frame='agent' (--frame agent)"
        )
    raise SubmissionError(
        f"{source}: the forecasts start a median {typical:.1f} m from the agents' current positions (expected "
        f"within {FRAME_CHECK_M:.0f} m) in the {frame} frame; the dump is offset (UniTraj adds the scenario's "
        f"map_center) or not of this database; check_frame=False (--no-frame-check) imports it anyway"
    )


def import_predictions(
    files: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    fmt: str,
    *,
    dataset: str,
    setting: str,
    split: str,
    method: str,
    manifest_sha256: str,
    frame: str = "global",
    check_frame: bool = True,
) -> Submission:
    """Convert MTR or UniTraj prediction dump(s) into a ``Submission`` (see the module docstring).

    Args:
        files: one dump or several (their agents are concatenated).
        fmt: ``mtr`` or ``unitraj``.
        dataset: the submission's meta: the dataset of the split it predicts.
        setting: the submission's meta: the setting of that split.
        split: the submission's meta: the split predicted.
        method: the submission's meta: the method's name.
        manifest_sha256: the submission's meta: the sha256 of the split's manifest.
        frame: ``global`` (what both codebases dump) or ``agent`` (forecasts in each agent's frame).
        check_frame: refuse forecasts that do not start near the agents' current positions.

    Returns:
        The submission, (N, 6, 80, 2) float32 in the global frame, probabilities summing to 1.

    Raises:
        SubmissionError: a malformed dump, a horizon or current step other than LongComp's, fewer
            than 6 modes, scores that cannot be normalised, or forecasts in another frame; named.
        ConfigError: an unknown format or frame.
    """
    if fmt not in IMPORT_FORMATS:
        raise ConfigError(
            f"unknown prediction dump format {fmt!r}; expected one of {', '.join(IMPORT_FORMATS)}"
        )
    if frame not in FRAMES:
        raise ConfigError(f"unknown frame {frame!r}; expected one of {', '.join(FRAMES)}")
    paths = [files] if isinstance(files, (str, os.PathLike)) else list(files)
    if not paths:
        raise ConfigError("import_predictions needs at least one dump file")
    source = ", ".join(str(p) for p in paths)
    # The dumps are lists of Python dicts, one per agent: reading them is a loop over agents by nature.
    records = [record for path in paths for record in read_dump(path)]
    if not records:
        raise SubmissionError(f"{source}: the dump holds no predictions")
    scenario_id = np.array([_as_text(r["scenario_id"]) for r in records])
    object_id = np.array([_as_text(r["object_id"]) for r in records])
    trajectories = _stack(records, "pred_trajs", source)
    scores = _stack(records, "pred_scores", source)
    if trajectories.ndim != 4 or trajectories.shape[3] < 2 or scores.shape != trajectories.shape[:2]:
        raise SubmissionError(
            f"{source}: pred_trajs have shape {trajectories.shape} and pred_scores "
            f"{scores.shape}; expected (N, K, T, 2) and (N, K)"
        )
    trajectories = trajectories[..., :2]  # x, y (a dump of the raw decoder output carries more channels)
    n, modes, steps = trajectories.shape[:3]
    if steps != FUTURE_STEPS:
        setting_hint = " (UniTraj: set future_len: 80 in its config)" if fmt == "unitraj" else ""
        raise SubmissionError(
            f"{source}: the forecasts have {steps} future steps; a LongComp submission holds "
            f"{FUTURE_STEPS} (8 s at 10 Hz){setting_hint}"
        )
    if modes < NUM_MODES:
        raise SubmissionError(
            f"{source}: the dump has {modes} modes per agent; a LongComp submission needs {NUM_MODES}"
        )
    bad = ~np.isfinite(scores).all(axis=1) | (scores < 0).any(axis=1) | ~(scores.sum(axis=1) > 0)
    if bad.any():
        raise SubmissionError(
            f"{source}: {int(bad.sum())} agents have scores that are negative, non-finite or "
            f"all zero, e.g. {_describe(scenario_id, object_id, bad)}"
        )
    keep = np.argsort(-scores, axis=1, kind="stable")[
        :, :NUM_MODES
    ]  # MTR's evaluation ranks modes the same way
    rows = np.arange(n)[:, None]
    trajectories, scores = trajectories[rows, keep], scores[rows, keep]
    probabilities = scores / scores.sum(axis=1, keepdims=True)
    gt = _stack(records, "gt_trajs", source) if all("gt_trajs" in r for r in records) else None
    if gt is not None:
        current = gt.shape[1] - steps - 1
        if current != WOMD_CURRENT_INDEX or gt.shape[2] <= GT_VALID:
            hint = " (UniTraj: past_len: 11, future_len: 80)" if fmt == "unitraj" else ""
            raise SubmissionError(
                f"{source}: gt_trajs have shape {gt.shape[1:]} with {steps} predicted steps, so the current step is "
                f"{current}; LongComp predicts steps {WOMD_CURRENT_INDEX + 1}..{WOMD_CURRENT_INDEX + FUTURE_STEPS} "
                f"after {WOMD_CURRENT_INDEX + 1} history steps{hint}"
            )
        position, heading, known = _pose(gt, current)
        if frame == "agent":
            if not known.all():
                raise SubmissionError(
                    f"{source}: {int((~known).sum())} agents have no valid current state in "
                    f"gt_trajs, so agent-frame forecasts cannot be placed, e.g. "
                    f"{_describe(scenario_id, object_id, ~known)}"
                )
            trajectories = _agent_to_global(trajectories, position, heading)
        if check_frame:
            _check_frame(trajectories, position, known, frame, source)
    elif frame == "agent":
        raise SubmissionError(
            f"{source}: frame='agent' needs gt_trajs (the current pose) in every prediction dict"
        )
    if not np.isfinite(trajectories).all():
        bad = ~np.isfinite(trajectories).all(axis=(1, 2, 3))
        raise SubmissionError(
            f"{source}: {int(bad.sum())} agents have non-finite trajectories, e.g. "
            f"{_describe(scenario_id, object_id, bad)}"
        )
    track_id = np.array([track_id_to_int(t) for t in object_id], dtype=np.int64)
    return Submission.from_arrays(
        scenario_id,
        track_id,
        trajectories,
        probabilities,
        dataset=dataset,
        setting=setting,
        split=split,
        method=method,
        manifest_sha256=manifest_sha256,
        extra={"imported_from": fmt, "frame": frame, "source_files": [Path(p).name for p in paths]},
    )
