"""The streaming, self-describing evaluator (OGB style): ``update(batch)``, ``merge(other)``, ``compute()``.

The evaluator is bound to a ground truth. It keeps one row of metric values per ground-truth agent,
filled as batches arrive; ``compute`` aggregates those rows in ground-truth order. So the result is
the same whatever the order of the agents, the batch sizes, or how the work was split between
evaluators that are merged at the end.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Final

import numpy as np

from longcomp_bench.errors import ConfigError, HeadlineClassWarning, SubmissionError
from longcomp_bench.evaluation.bootstrap import (
    CONFIDENCE,
    N_REPLICATES,
    bootstrap_balanced,
    percentile_interval,
)
from longcomp_bench.evaluation.constants import (
    FUTURE_STEPS,
    GAP_METRICS,
    METRIC_NAMES,
    MISS_THRESHOLD_M,
    NUM_MODES,
    PROBABILITY_TOLERANCE,
    SEEN_SPLIT,
    UNSEEN_SPLIT,
)
from longcomp_bench.evaluation.groundtruth import GroundTruth
from longcomp_bench.evaluation.keys import describe_agents, repeated_rows
from longcomp_bench.evaluation.metrics import BLOCK_AGENTS, KERNELS, agent_metrics
from longcomp_bench.evaluation.result import (
    Comparison,
    EvalResult,
    SplitResult,
    generalization_gap,
    relative_change,
)
from longcomp_bench.evaluation.stratify import (
    BALANCE_RULES,
    DEFAULT_BALANCE_RULE,
    MIN_CLASS_AGENTS,
    MIN_GROUP_SIZE,
    ClassBalance,
    balanced_means,
    choose_headline_classes,
    class_counts,
    coded_group_stats,
    overall_stats,
    worst_groups,
)
from longcomp_bench.evaluation.submission import DEFAULT_BATCH_AGENTS, Submission, SubmissionMeta
from longcomp_bench.evaluation.validation import TRAJECTORY_DTYPES_MEMORY, check_batch
from longcomp_bench.typing import Float64Array, StrArray

DEFAULT_THREADS: Final = 2  # the two cores the speed target is set for; results never depend on it


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation options; defaults in ``docs/evaluation.md``.

    Attributes:
        miss_threshold_m: a miss is minFDE above this, metres.
        probability_tolerance: allowed |sum of an agent's probabilities - 1|.
        n_bootstrap: bootstrap replicates for the confidence intervals (0 disables them).
        seed: bootstrap seed.
        confidence: coverage of the intervals.
        min_group_size: agents a composition needs to be eligible as the worst group.
        block_agents: agents per block of the numpy metric kernel.
        threads: threads of the metric kernel and the bootstrap (results do not depend on it).
        kernel: metric kernel, ``auto`` (compiled when numba is installed), ``compiled`` or
            ``numpy``; they agree within 1e-9 m (``longcomp_bench.evaluation.metrics``).
        batch_agents: agents per batch when streaming a submission from disk.
        allow_missing: score a submission that lacks some agents of the split (counted as missing)
            instead of rejecting it.
        min_class_agents: scored agents a difficulty class needs in every split compared (both
            test splits, the reference's Seen, or the one split scored alone) to enter the
            balanced headline; the classes below it are still reported with their counts.
        balanced_classes: ``common`` (default): every split's headline averages the same classes,
            those with at least ``min_class_agents`` scored agents in every split compared;
            ``paper``: each split averages its own non-empty classes, as in the paper
            (``docs/evaluation.md`` says why that is not the default).
    """

    miss_threshold_m: float = MISS_THRESHOLD_M
    probability_tolerance: float = PROBABILITY_TOLERANCE
    n_bootstrap: int = N_REPLICATES
    seed: int = 0
    confidence: float = CONFIDENCE
    min_group_size: int = MIN_GROUP_SIZE
    block_agents: int = BLOCK_AGENTS
    threads: int = DEFAULT_THREADS
    kernel: str = "auto"
    batch_agents: int = DEFAULT_BATCH_AGENTS
    allow_missing: bool = False
    min_class_agents: int = MIN_CLASS_AGENTS
    balanced_classes: str = DEFAULT_BALANCE_RULE

    def result_fields(self) -> dict[str, Any]:
        """The options that can change a result (execution options such as ``threads`` cannot)."""
        return {k: v for k, v in asdict(self).items() if k not in _EXECUTION_FIELDS}

    def __post_init__(self) -> None:
        if self.n_bootstrap < 0:
            raise ConfigError(f"n_bootstrap must be >= 0, got {self.n_bootstrap}")
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"confidence must lie in (0, 1), got {self.confidence}")
        for name in ("block_agents", "threads", "batch_agents", "min_group_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.kernel not in KERNELS:
            raise ConfigError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.min_class_agents < 1:
            raise ConfigError(f"min_class_agents must be >= 1, got {self.min_class_agents}")
        if self.balanced_classes not in BALANCE_RULES:
            raise ConfigError(
                f"balanced_classes must be one of {BALANCE_RULES}, got {self.balanced_classes!r}"
            )


# Options that only change how fast a result is computed; left out of results so that their bytes
# do not depend on them, and ignored when evaluators are merged.
_EXECUTION_FIELDS: Final = ("block_agents", "threads", "kernel", "batch_agents")

ReferenceLike = EvalResult | str | os.PathLike[str] | None
REFERENCE_LABEL: Final = f"reference {SEEN_SPLIT}"  # the reference's Seen split among the splits compared


def _as_reference(reference: ReferenceLike) -> EvalResult | None:
    if reference is None or isinstance(reference, EvalResult):
        return reference
    return EvalResult.load(Path(reference))


class Evaluator:
    """Scores predictions against a ground truth, batch by batch.

    Args:
        gt: the ground truth of the split(s) being evaluated.
        config: options.
        method: method name for the result (default: the first submission meta's ``method``).
        reference: a reference method's result (an ``EvalResult`` or its results.json) whose Seen
            values the relative changes and the generalization gap are measured against; by default
            the evaluated method's own Seen values.

    Example::

        evaluator = Evaluator(gt)
        print(evaluator.expected_input_format)
        for batch in batches:
            evaluator.update(batch)
        result = evaluator.compute()
    """

    def __init__(
        self,
        gt: GroundTruth,
        config: EvalConfig = EvalConfig(),
        *,
        method: str = "",
        reference: ReferenceLike = None,
    ) -> None:
        self.gt = gt
        self.config = config
        self.method = method
        self.reference = _as_reference(reference)
        self.reset()

    def reset(self) -> None:
        """Forget every batch seen so far."""
        n = len(self.gt)
        self._values: Float64Array = np.full((n, len(METRIC_NAMES)), np.nan)
        self._submitted = np.zeros(n, dtype=bool)

    @property
    def num_submitted(self) -> int:
        """Agents scored so far."""
        return int(self._submitted.sum())

    # ---------------------------------------------------------------------------- self-description

    @property
    def expected_input_format(self) -> str:
        """What ``update`` and ``eval`` take."""
        splits = ", ".join(self.gt.splits())
        return (
            "==== Expected input format of longcomp_bench Evaluator\n"
            "update(batch) / eval(input_dict) take a Submission or a dict:\n"
            "  {'scenario_id': scenario_id, 'track_id': track_id,\n"
            "   'trajectories': trajectories, 'probabilities': probabilities}\n"
            "- scenario_id: numpy array of str, shape (N,)\n"
            "- track_id: numpy array of int64, shape (N,), the dataset's track id (WOMD Track.id)\n"
            f"- trajectories: numpy array (or CPU tensor) of float32/float64, shape (N, {NUM_MODES}, "
            f"{FUTURE_STEPS}, 2): x/y in metres in the dataset's global frame, "
            f"future steps 1..{FUTURE_STEPS} "
            "after the current step, one row per mode\n"
            f"- probabilities: float array of shape (N, {NUM_MODES}), non-negative, each row summing to 1 "
            f"within {self.config.probability_tolerance:g}\n"
            f"N agents of split(s) {splits} of setting {self.gt.setting or '?'} "
            f"({len(self.gt)} agents in all). "
            "A batch may hold any subset, in any order; over all batches every agent must come exactly once."
        )

    @property
    def expected_output_format(self) -> str:
        """What ``compute`` and ``eval`` return."""
        metrics = ", ".join(METRIC_NAMES)
        return (
            "==== Expected output format of longcomp_bench Evaluator\n"
            "compute() returns an EvalResult; eval(input_dict) returns EvalResult.to_dict():\n"
            "{'method', 'dataset', 'setting', 'manifest_sha256', 'config',\n"
            " 'splits': {split: {\n"
            "    'n_agents', 'n_scored', 'n_excluded' (no valid future), 'n_missing',\n"
            f"    'headline': {{metric: difficulty-balanced mean}} for metric in ({metrics}),\n"
            "    'headline_classes': the difficulty classes the headline averages,\n"
            f"    'ci': {{metric: [low, high]}} ({self.config.n_bootstrap} bootstrap replicates, "
            f"{100 * self.config.confidence:g}% percentile interval),\n"
            "    'overall' / 'by_difficulty' / 'by_object_type' / 'by_composition' (key 'c_e|c_s'):\n"
            "        {'n', 'n_excluded', metric: mean},\n"
            "    'worst_group': {metric: {'group', 'value', 'n'}}}},\n"
            " 'comparison': {'reference', 'reference_seen', 'relative_seen', 'relative_unseen',\n"
            "    'gap' (mean relative change of Unseen over minADE, minFDE, Brier-minFDE), 'gap_ci'},\n"
            " 'class_balance': {'rule', 'min_class_agents', 'counts' {split: {class: n}}, 'classes' {split: [...]},\n"
            "    'common', 'excluded' {class: why it is left out}, 'defined'}}\n"
            f"Headline classes: rule {self.config.balanced_classes!r}"
            + (
                f", at least {self.config.min_class_agents} scored agents in every split compared.\n"
                if self.config.balanced_classes == "common"
                else ", each split's own non-empty classes.\n"
            )
            + "min_ade, min_fde and brier_min_fde are in metres; miss_rate is a fraction (minFDE > "
            f"{self.config.miss_threshold_m:g} m). Undefined values are None."
        )

    # -------------------------------------------------------------------------------------- updates

    @staticmethod
    def _as_batch(batch: Submission | Mapping[str, Any]) -> Submission:
        if isinstance(batch, Submission):
            return batch
        missing = [k for k in ("scenario_id", "track_id", "trajectories", "probabilities") if k not in batch]
        if missing:
            raise SubmissionError(f"batch lacks the keys {', '.join(missing)}")
        return Submission(
            scenario_id=np.asarray(batch["scenario_id"]).astype(str),
            track_id=np.asarray(batch["track_id"]),
            trajectories=np.asarray(batch["trajectories"]),
            probabilities=np.asarray(batch["probabilities"]),
            meta=SubmissionMeta("", "", "", str(batch.get("method", "")), ""),
        )

    def update(self, batch: Submission | Mapping[str, Any], source: str = "batch") -> None:
        """Score a batch of agents; the evaluator's state changes only if the whole batch is valid.

        Args:
            batch: a ``Submission`` or a dict as in ``expected_input_format``.
            source: name quoted in error messages.

        Raises:
            SubmissionError: bad shapes or dtypes, K != 6, bad probabilities, non-finite
                trajectories, agents not in the ground truth, or agents already scored.
        """
        sub = self._as_batch(batch)
        check_batch(
            sub,
            source,
            tolerance=self.config.probability_tolerance,
            trajectory_dtypes=TRAJECTORY_DTYPES_MEMORY,
            check_finite=False,
        )
        sid, tid = sub.scenario_id.astype(str, copy=False), sub.track_id
        rows = self.gt.index.lookup(sid, tid)
        unknown = rows < 0
        if unknown.any():
            raise SubmissionError(
                f"{source}: {int(unknown.sum())} agents are not in the ground truth "
                f"({', '.join(self.gt.splits())}), e.g. {describe_agents(sid[unknown], tid[unknown])}"
            )
        repeated = repeated_rows(rows) | self._submitted[rows]
        if repeated.any():
            raise SubmissionError(
                f"{source}: {int(repeated.sum())} agents were already scored (duplicate keys), "
                f"e.g. {describe_agents(sid[repeated], tid[repeated])}"
            )
        self._score(sub, rows, source)

    def _update_rows(
        self, batch: Submission, rows: np.ndarray, source: str, *, same_arrays: bool = False
    ) -> None:
        """``update`` for a batch that ``check_batch`` accepted and whose ground-truth rows are known.

        ``evaluate`` checks the keys of a whole submission once (``check_keys``), which gives each
        agent's row; its batches then need no lookup. The rows are confirmed by comparing the
        batch's keys with the ground truth's, much cheaper than a lookup, unless ``same_arrays``
        says the batch is a slice of the very arrays that were checked (an in-memory submission).
        A batch whose keys do not match takes the full ``update``.
        """
        gt = self.gt
        if (
            len(rows) != len(batch)
            or self._submitted[rows].any()
            or not (
                same_arrays
                or (
                    np.array_equal(gt.track_id[rows], batch.track_id)
                    and np.array_equal(gt.scenario_id[rows], batch.scenario_id)
                )
            )
        ):
            self.update(batch, source=source)
            return
        self._score(batch, rows, source)

    def _score(self, sub: Submission, rows: np.ndarray, source: str) -> None:
        """Score a valid batch into ground-truth rows ``rows`` (known, distinct, not yet scored)."""
        scores = agent_metrics(
            sub.trajectories,
            sub.probabilities,
            self.gt.future,
            self.gt.future_valid,
            rows=rows,
            miss_threshold_m=self.config.miss_threshold_m,
            block_agents=self.config.block_agents,
            threads=self.config.threads,
            kernel=self.config.kernel,
        )
        if not scores.finite.all():
            bad = ~scores.finite
            raise SubmissionError(
                f"{source}: {int(bad.sum())} agents have non-finite trajectories (NaN or inf), "
                f"e.g. {describe_agents(sub.scenario_id[bad], sub.track_id[bad])}"
            )
        self._values[rows] = scores.values
        self._submitted[rows] = True
        if not self.method and sub.meta.method:
            self.method = sub.meta.method

    def merge(self, other: Evaluator) -> Evaluator:
        """Add the agents scored by ``other`` (same ground truth and config); returns ``self``.

        Raises:
            ConfigError: another ground truth or config.
            SubmissionError: an agent scored by both.
        """
        if other.gt is not self.gt and other.gt.digest != self.gt.digest:
            raise ConfigError("cannot merge evaluators bound to different ground truths")
        if other.config.result_fields() != self.config.result_fields():
            raise ConfigError(
                f"cannot merge evaluators with different configs: {self.config} vs {other.config}"
            )
        both = self._submitted & other._submitted
        if both.any():
            raise SubmissionError(
                f"{int(both.sum())} agents were scored by both evaluators (duplicate keys), "
                f"e.g. {describe_agents(self.gt.scenario_id[both], self.gt.track_id[both])}"
            )
        self._values[other._submitted] = other._values[other._submitted]
        self._submitted |= other._submitted
        if not self.method:
            self.method = other.method
        return self

    # -------------------------------------------------------------------------------------- results

    def _split_result(self, split: str) -> tuple[SplitResult, Float64Array, StrArray]:
        gt, cfg = self.gt, self.config
        split_names, split_codes = gt.codes("split")  # integer codes: cheaper than comparing strings
        code = int(np.searchsorted(split_names, split))
        in_split = split_codes == (code if code < len(split_names) and split_names[code] == split else -1)
        missing = in_split & ~self._submitted
        if missing.any() and not cfg.allow_missing:
            label = f"{gt.setting}/{split}" if gt.setting else split
            raise SubmissionError(
                f"{int(missing.sum())} of the {int(in_split.sum())} agents of split {label} are missing, "
                f"e.g. {describe_agents(gt.scenario_id[missing], gt.track_id[missing])}"
            )
        submitted = in_split & self._submitted
        scored = submitted & gt.has_future
        excluded = submitted & ~gt.has_future
        values = self._values[scored]
        groups = {}
        for family, (names, codes) in (
            ("difficulty_class", gt.codes("difficulty_class")),
            ("object_type", gt.codes("object_type")),
            ("composition", gt.composition_codes()),
        ):
            groups[family] = coded_group_stats(values, codes[scored], names, codes[excluded])
        by_difficulty, by_composition = groups["difficulty_class"], groups["composition"]
        # The headline and its interval wait for the class choice over every split (``compute``).
        result = SplitResult(
            split=split,
            n_agents=int(in_split.sum()),
            n_scored=int(scored.sum()),
            n_excluded=int(excluded.sum()),
            n_missing=int(missing.sum()),
            headline={m: math.nan for m in METRIC_NAMES},
            ci=None,
            overall=overall_stats(values, int(excluded.sum())),
            by_difficulty=by_difficulty,
            by_object_type=groups["object_type"],
            by_composition=by_composition,
            worst_group=worst_groups(by_composition, cfg.min_group_size),
        )
        return result, values, gt.difficulty_class[scored]

    def _balanced(
        self, result: SplitResult, values: Float64Array, difficulty_class: StrArray, classes: tuple[str, ...]
    ) -> tuple[SplitResult, Float64Array | None]:
        """``result`` with its headline over ``classes`` and the bootstrap interval over the same classes."""
        cfg = self.config
        replicates = None
        ci = None
        if cfg.n_bootstrap > 0:
            replicates = bootstrap_balanced(
                values,
                difficulty_class,
                n_replicates=cfg.n_bootstrap,
                seed=cfg.seed,
                stream=result.split,
                threads=cfg.threads,
                classes=classes,
            )
            ci = {
                m: percentile_interval(replicates[:, i], cfg.confidence) for i, m in enumerate(METRIC_NAMES)
            }
        headline = balanced_means(result.by_difficulty, classes)
        return replace(result, headline=headline, ci=ci, headline_classes=classes), replicates

    def _class_balance(self, splits: Mapping[str, SplitResult]) -> ClassBalance:
        """The classes of every split's headline, chosen over all splits compared (and the reference's Seen)."""
        counts = {name: class_counts(r.by_difficulty) for name, r in splits.items()}
        ref = self.reference
        if ref is not None and SEEN_SPLIT in ref.splits:
            counts[REFERENCE_LABEL] = class_counts(ref.splits[SEEN_SPLIT].by_difficulty)
        return choose_headline_classes(counts, self.config.balanced_classes, self.config.min_class_agents)

    def _comparison(
        self,
        splits: dict[str, SplitResult],
        replicates: dict[str, Float64Array | None],
        balance: ClassBalance,
    ) -> Comparison | None:
        ref = self.reference
        if ref is not None:
            if SEEN_SPLIT not in ref.splits:
                raise ConfigError(f"reference result of {ref.method!r} has no {SEEN_SPLIT} split")
            if ref.manifest_sha256 and ref.manifest_sha256 != self.gt.manifest_sha256:
                raise ConfigError(
                    f"reference result of {ref.method!r} was evaluated on manifest "
                    f"{ref.manifest_sha256[:16]}..., "
                    f"not on {self.gt.manifest_sha256[:16]}..."
                )
            # The reference's Seen value over the same classes as this method's values.
            ref_name = ref.method
            ref_seen = balanced_means(ref.splits[SEEN_SPLIT].by_difficulty, balance.classes[REFERENCE_LABEL])
            ref_reps = None
        elif SEEN_SPLIT in splits:
            ref_name, ref_seen = self.method, splits[SEEN_SPLIT].headline
            ref_reps = replicates.get(SEEN_SPLIT)
        else:
            return None
        rel_seen = relative_change(splits[SEEN_SPLIT].headline, ref_seen) if SEEN_SPLIT in splits else None
        rel_unseen = (
            relative_change(splits[UNSEEN_SPLIT].headline, ref_seen) if UNSEEN_SPLIT in splits else None
        )
        gap = generalization_gap(rel_unseen) if rel_unseen is not None else None
        gap_ci = None
        unseen_reps = replicates.get(UNSEEN_SPLIT)
        if gap is not None and unseen_reps is not None and (ref is not None or ref_reps is not None):
            cols = [METRIC_NAMES.index(m) for m in GAP_METRICS]
            denominator = (
                np.array([ref_seen[m] for m in GAP_METRICS])[None, :]
                if ref_reps is None
                else ref_reps[:, cols]
            )
            with np.errstate(invalid="ignore", divide="ignore"):
                gap_reps = np.mean(unseen_reps[:, cols] / denominator - 1.0, axis=1)
            gap_ci = percentile_interval(gap_reps, self.config.confidence)
        if gap is not None and not math.isfinite(gap):
            gap_ci = None
        return Comparison(
            reference=ref_name,
            reference_seen=dict(ref_seen),
            relative_seen=rel_seen,
            relative_unseen=rel_unseen,
            gap=gap,
            gap_ci=gap_ci,
        )

    def compute(self) -> EvalResult:
        """Aggregate everything scored so far into an ``EvalResult``, one entry per ground-truth split.

        Raises:
            SubmissionError: agents of a split are missing (unless ``allow_missing``).
        """
        parts = {split: self._split_result(split) for split in self.gt.splits()}
        balance = self._class_balance({name: part[0] for name, part in parts.items()})
        message = balance.warning()
        if message is not None:
            warnings.warn(message, HeadlineClassWarning, stacklevel=2)
        splits: dict[str, SplitResult] = {}
        replicates: dict[str, Float64Array | None] = {}
        for split, (result, values, difficulty_class) in parts.items():
            splits[split], replicates[split] = self._balanced(
                result, values, difficulty_class, balance.classes[split]
            )
        return EvalResult(
            method=self.method,
            dataset=self.gt.dataset,
            setting=self.gt.setting,
            manifest_sha256=self.gt.manifest_sha256,
            splits=splits,
            comparison=self._comparison(splits, replicates, balance),
            config=self.config.result_fields(),
            class_balance=balance,
        )

    def eval(self, input_dict: Submission | Mapping[str, Any]) -> dict[str, Any]:
        """One-shot evaluation (OGB style) of a complete set of predictions, on a fresh state.

        Returns:
            ``EvalResult.to_dict()``, as described by ``expected_output_format``.
        """
        fresh = Evaluator(self.gt, self.config, method=self.method, reference=self.reference)
        fresh.update(input_dict, source="input_dict")
        return fresh.compute().to_dict()
