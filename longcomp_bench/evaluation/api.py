"""The public entry points: ``evaluate`` (score a submission) and ``validate_submission`` (check only).

Ground truth comes from a ground-truth cache (``gt=``), or is extracted from a scenario database
(``db=``) for the agents of a manifest: a pyarrow table given as ``manifest=``, or the frozen split
loaded with ``longcomp_bench.splits.load_split(setting, split)``. A submission is rejected as a
whole when anything is wrong with it; it is never partially scored unless ``allow_missing`` says so.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from longcomp_bench.core.constants import DEFAULT_DATASET
from longcomp_bench.core.hashing import sha256_file
from longcomp_bench.errors import ConfigError, ManifestError, SubmissionError
from longcomp_bench.evaluation.constants import SEEN_SPLIT, SPLIT_NAMES, UNSEEN_SPLIT
from longcomp_bench.evaluation.evaluator import EvalConfig, Evaluator, ReferenceLike
from longcomp_bench.evaluation.groundtruth import (
    GroundTruth,
    build_gt_cache,
    concat_gt,
    manifest_column_arrays,
)
from longcomp_bench.evaluation.keys import AgentIndex, describe_agents, duplicate_mask
from longcomp_bench.evaluation.result import EvalResult
from longcomp_bench.evaluation.submission import (
    DEFAULT_BATCH_AGENTS,
    SubmissionLike,
    SubmissionMeta,
    SubmissionReader,
    open_submission,
)
from longcomp_bench.evaluation.validation import (
    TRAJECTORY_DTYPES_FILE,
    TRAJECTORY_DTYPES_MEMORY,
    check_batch,
    check_keys,
    check_meta,
    rows_in_reference_order,
)
from longcomp_bench.progress import progress_bar

if TYPE_CHECKING:
    import pyarrow as pa

    from longcomp_bench.parallel import Executor

PredictionsLike = SubmissionLike | Mapping[str, SubmissionLike] | Sequence[SubmissionLike]
GroundTruthLike = GroundTruth | str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


# How a manifest parquet file is identified: the hex sha256 of its bytes.
file_sha256 = sha256_file


def _split_order(split: str) -> tuple[int, str]:
    return (SPLIT_NAMES.index(split) if split in SPLIT_NAMES else len(SPLIT_NAMES), split)


def open_predictions(predictions: PredictionsLike) -> dict[str, SubmissionReader]:
    """Open one or several submissions and group them by the split named in their meta.

    Args:
        predictions: a submission (file, folder or ``Submission``), a sequence of them (shards of one
            split, or one submission per split), or a mapping split -> submission.

    Returns:
        split -> reader; files of the same split are read as shards of one submission.
    """
    items: list[tuple[str | None, Any]]
    if isinstance(predictions, Mapping):
        items = list(predictions.items())
    elif isinstance(predictions, (list, tuple)):
        items = [(None, p) for p in predictions]
    else:
        items = [(None, predictions)]
    grouped: dict[str, list[SubmissionReader]] = {}
    for key, item in items:
        reader = open_submission(item)
        if key is not None and key != reader.meta.split:
            raise SubmissionError(
                f"{reader.source}: given for split {key!r}, but its meta names {reader.meta.split!r}"
            )
        grouped.setdefault(reader.meta.split, []).append(reader)
    out: dict[str, SubmissionReader] = {}
    for split in sorted(grouped, key=_split_order):
        readers = grouped[split]
        if len(readers) == 1:
            out[split] = readers[0]
        else:
            out[split] = SubmissionReader(
                [s for r in readers for s in r.shards], " + ".join(r.source for r in readers)
            )
    return out


def _load_split(
    setting: str,
    split: str,
    dataset: str,
    version: str | None,
    splits_dir: Any,
    allow_shadowing: bool = False,
) -> Any:
    # Imported on use: scoring against a ground-truth cache or a given manifest needs nothing from splits.
    from longcomp_bench.splits import load_split

    return load_split(
        setting,
        split,
        dataset=dataset,
        version=version,
        splits_dir=splits_dir,
        allow_shadowing=allow_shadowing,
    )


def _with_shadow(truth: GroundTruth, record: dict[str, str] | None) -> GroundTruth:
    """``truth`` recording that its split shadows a shipped one (kept in a saved cache's meta)."""
    if record is None or truth.extra.get("shadowed_split") == record:
        return truth
    return replace(truth, extra={**truth.extra, "shadowed_split": dict(record)})


def _check_truth_claim(truth: GroundTruth, source: str, allow_shadowing: bool) -> dict[str, str] | None:
    """The shadowing record of a ground truth whose (dataset, setting, version) names a shipped split."""
    from longcomp_bench.splits.registry import check_shadowing, shadow_record

    recorded = truth.extra.get("shadowed_split")
    if isinstance(recorded, dict):
        check_shadowing(recorded, allow_shadowing=allow_shadowing, declared=True)  # built with consent: warn
        return recorded
    record = shadow_record(truth.dataset, truth.setting, truth.version, truth.manifest_sha256, source)
    check_shadowing(record, allow_shadowing=allow_shadowing)
    return record


def _read_manifest(manifest: Any, manifest_sha256: str | None) -> tuple[pa.Table, str]:
    if isinstance(manifest, (str, os.PathLike)):
        import pyarrow.parquet as pq

        return pq.read_table(manifest), manifest_sha256 or file_sha256(manifest)
    if manifest_sha256 is None:
        raise ConfigError(
            "a manifest table needs its manifest_sha256 (the hash of the setting's manifest file)"
        )
    return manifest, manifest_sha256


def _filter_splits(table: pa.Table, splits: Sequence[str]) -> pa.Table:
    import pyarrow as pa
    import pyarrow.compute as pc

    if "split" not in table.column_names:
        raise ManifestError(f"manifest lacks the split column (has {table.column_names})")
    return table.filter(pc.is_in(table.column("split"), value_set=pa.array(list(splits), type=pa.string())))


def resolve_ground_truth(
    splits: Sequence[str],
    *,
    setting: str | None = None,
    db: Any = None,
    gt: GroundTruthLike | None = None,
    manifest: Any = None,
    manifest_sha256: str | None = None,
    dataset: str = DEFAULT_DATASET,
    version: str | None = None,
    splits_dir: Any = None,
    executor: Executor | None = None,
    work_dir: str | os.PathLike[str] | None = None,
    progress: bool = False,
    allow_shadowing: bool = False,
) -> GroundTruth:
    """The ground truth of ``splits``, from a cache or extracted from a database.

    Args:
        splits: the splits needed.
        setting: the setting; with ``gt`` it makes the cache be checked against the frozen split's hash.
        db: scenario database (path, ScenarioDatabase, mapping or scenarios); used when ``gt`` is None.
        gt: a ``GroundTruth`` or cache file(s).
        manifest: manifest table or parquet file, instead of the frozen split of ``setting``; given
            with ``gt``, the cache must have been built from it (its sha256 is checked).
        manifest_sha256: the manifest's hash (computed from the file when ``manifest`` is a path).
        dataset: passed to ``load_split``.
        version: passed to ``load_split``.
        splits_dir: passed to ``load_split``.
        executor: runs the extraction from a database folder in parallel.
        work_dir: folder of finished extraction shards, so an interrupted extraction resumes.
        progress: progress bar while extracting from a database.
        allow_shadowing: accept a split (or a cache) that claims a shipped frozen (dataset,
            setting, version) with another manifest; the ground truth then records it in
            ``extra["shadowed_split"]``, and results made with it say so.

    Raises:
        ConfigError: neither ``gt`` nor ``db``, or not enough to find the manifest.
        ManifestError: a cache built from another manifest, splits absent from it, or a split
            that shadows a shipped one without consent.
    """
    if gt is not None:
        if isinstance(gt, GroundTruth):
            truth, source = gt, "ground truth"
        elif isinstance(gt, (str, os.PathLike)):
            truth, source = GroundTruth.load(gt), f"ground-truth cache {gt}"
        else:
            truth = concat_gt([GroundTruth.load(p) for p in gt])
            source = f"ground-truth caches {', '.join(map(str, gt))}"
        shadow = _check_truth_claim(truth, source, allow_shadowing)
        expected = manifest_sha256
        if manifest is not None:
            # Both given: the cache must be the one of that manifest (never silently ignore it).
            _, expected = _read_manifest(manifest, manifest_sha256)
            truth.check_manifest(expected, source=source)
        if expected is None and setting is not None:
            frozen = _load_split(setting, splits[0], dataset, version, splits_dir, allow_shadowing)
            expected, shadow = frozen.sha256, shadow or frozen.shadowed
        if expected is not None:
            truth.check_manifest(expected)
        truth = _with_shadow(truth, shadow)
        if setting is not None and truth.setting and truth.setting != setting:
            raise ManifestError(f"ground truth is of setting {truth.setting!r}, not {setting!r}")
    elif db is not None:
        if manifest is not None:
            table, sha = _read_manifest(manifest, manifest_sha256)
            truth = build_gt_cache(
                _filter_splits(table, splits),
                sha,
                db,
                setting=setting or "",
                dataset=dataset,
                version=version or "",
                executor=executor,
                work_dir=work_dir,
                progress=progress,
            )
            where = (
                f"manifest {manifest}" if isinstance(manifest, (str, os.PathLike)) else "the manifest table"
            )
            truth = _with_shadow(truth, _check_truth_claim(truth, where, allow_shadowing))
        elif setting is not None:
            import pyarrow as pa

            frozen = [
                _load_split(setting, split, dataset, version, splits_dir, allow_shadowing) for split in splits
            ]
            for other in frozen[1:]:
                if other.sha256 != frozen[0].sha256:
                    raise ManifestError(
                        f"splits {', '.join(splits)} of {setting} come from different manifests"
                    )
            # One pass over the database for all splits: a scenario often holds agents of several.
            truth = build_gt_cache(
                pa.concat_tables([f.manifest for f in frozen]),
                frozen[0].sha256,
                db,
                setting=setting,
                dataset=frozen[0].dataset,
                version=str(frozen[0].version or ""),
                executor=executor,
                work_dir=work_dir,
                progress=progress,
            )
            truth = _with_shadow(truth, frozen[0].shadowed)
        else:
            raise ConfigError("extracting ground truth from a database needs a setting (or a manifest)")
    else:
        raise ConfigError("evaluation needs ground truth: pass db= (a scenario database) or gt= (a cache)")
    present = set(truth.splits())
    absent = [s for s in splits if s not in present]
    if absent:
        raise ManifestError(
            f"ground truth has no agents of split(s) {', '.join(absent)} (has {', '.join(truth.splits())})"
        )
    if present <= set(splits):
        return truth
    return truth.take(np.isin(truth.split, list(splits)))


def _target_splits(
    split: str | None, setting: str | None, readers: Mapping[str, SubmissionReader]
) -> list[str]:
    if split is not None:
        return [split]
    if setting is not None:
        return [SEEN_SPLIT, UNSEEN_SPLIT]
    return list(readers)


def _split_label(truth: GroundTruth, split: str) -> str:
    return f"{truth.setting}/{split}" if truth.setting else split


def _check_submission_keys(
    reader: SubmissionReader, truth: GroundTruth, split: str, allow_missing: bool
) -> np.ndarray:
    """Check a submission's keys against its split; returns the ground-truth row of each agent."""
    sid, tid = reader.keys()
    if tid.dtype != np.int64:
        raise SubmissionError(f"{reader.source}: track_id has dtype {tid.dtype}, expected int64")
    in_order = rows_in_reference_order(sid, tid, truth.scenario_id, truth.track_id, truth.split == split)
    if in_order is not None:  # the split's agents in ground-truth order: no key index needed
        return in_order
    return check_keys(
        sid,
        tid,
        truth.index,
        truth.scenario_id,
        truth.track_id,
        reader.source,
        _split_label(truth, split),
        allow_missing=allow_missing,
        eligible=truth.split == split,
    )


def evaluate(
    predictions: PredictionsLike,
    setting: str | None = None,
    split: str | None = None,
    db: Any = None,
    gt: GroundTruthLike | None = None,
    *,
    manifest: Any = None,
    manifest_sha256: str | None = None,
    dataset: str = DEFAULT_DATASET,
    version: str | None = None,
    splits_dir: Any = None,
    reference: ReferenceLike = None,
    method: str | None = None,
    config: EvalConfig = EvalConfig(),
    progress: bool = False,
    allow_shadowing: bool = False,
) -> EvalResult:
    """Score predictions: difficulty-stratified metrics per split, and Seen vs Unseen on a setting.

    Args:
        predictions: a submission (``.npz``/``.parquet`` file, folder of part files, ``Submission``),
            several (one per split, or shards), or a mapping split -> submission.
        setting: ``closed_world`` or ``open_world``. With ``split=None`` both test splits are scored
            side by side.
        split: the one split to score; default both test splits of ``setting`` (or, without a
            setting, the splits the submissions name).
        db: scenario database to extract the ground truth from.
        gt: ground-truth cache(s) (``longcomp gt-cache``), instead of ``db``.
        manifest: a manifest table or parquet file to use instead of the frozen split (with ``db``).
        manifest_sha256: the manifest's hash; checked against the cache and the submission meta.
        dataset: the dataset of the frozen split to load (``longcomp_bench.splits.load_split``).
        version: its version (the latest when None).
        splits_dir: the folder to load it from (default: the search path of ``load_split``).
        reference: a reference method's result (or results.json) for the relative changes and the
            gap; default the evaluated method's own Seen values.
        method: name shown in results (default: the submission's meta).
        config: evaluation options (bootstrap replicates, seed, thresholds, streaming batch size,
            and which difficulty classes the balanced headline averages: by default those with at
            least ``min_class_agents`` scored agents in every split scored here and in the
            reference's Seen split, the same for all; one split scored alone uses its own).
        progress: progress bars on stderr.
        allow_shadowing: score on a split that claims a shipped frozen (dataset, setting,
            version) with another manifest; it warns, and the result records it
            (``EvalResult.shadowed_split``). Refused (``ManifestError``) otherwise.

    Returns:
        The result, with ``.to_dict()``, ``.to_json()`` and ``.table()``; ``.class_balance`` says
        which classes the headlines average and why any was left out (also warned on stderr as a
        ``HeadlineClassWarning``).

    Raises:
        SubmissionError: anything wrong with the submission (named agents, counts).
        ManifestError: a ground truth built from another manifest.
        ConfigError: no ground truth, or inconsistent options.
    """
    readers = open_predictions(predictions)
    targets = _target_splits(split, setting, readers)
    unexpected = [s for s in readers if s not in targets]
    if unexpected:
        raise SubmissionError(
            f"{readers[unexpected[0]].source}: predictions for split {unexpected[0]!r}, but "
            f"{', '.join(targets)} is evaluated"
        )
    absent = [s for s in targets if s not in readers]
    if absent:
        given = ", ".join(f"{s} ({r.source})" for s, r in readers.items()) or "none"
        raise SubmissionError(
            f"no predictions for split(s) {', '.join(absent)}; the submissions cover {given}"
        )
    truth = resolve_ground_truth(
        targets,
        setting=setting,
        db=db,
        gt=gt,
        manifest=manifest,
        manifest_sha256=manifest_sha256,
        dataset=dataset,
        version=version,
        splits_dir=splits_dir,
        progress=progress,
        allow_shadowing=allow_shadowing,
    )
    # Everything that can be checked without reading the predictions is checked first.
    rows: dict[str, np.ndarray] = {}
    for name in targets:
        reader = readers[name]
        check_meta(
            reader.meta,
            reader.source,
            dataset=truth.dataset or None,
            setting=truth.setting or setting,
            split=name,
            manifest_sha256=truth.manifest_sha256,
        )
        rows[name] = _check_submission_keys(reader, truth, name, config.allow_missing)
    evaluator = Evaluator(truth, config, method=method or "", reference=reference)
    total = sum(readers[name].num_agents for name in targets)
    with progress_bar(enabled=progress, total=total, desc="evaluate", unit="agent", leave=False) as bar:
        for name in targets:
            reader = readers[name]
            dtypes = TRAJECTORY_DTYPES_MEMORY if reader.in_memory else TRAJECTORY_DTYPES_FILE
            # Batches come in the order of reader.keys(), so their rows are known from the key
            # check above; the evaluator confirms them by comparing keys instead of a lookup.
            offset = 0
            for source, batch in reader.iter_batches(config.batch_agents):
                check_batch(
                    batch,
                    source,
                    tolerance=config.probability_tolerance,
                    trajectory_dtypes=dtypes,
                    check_finite=False,
                )
                evaluator._update_rows(
                    batch, rows[name][offset : offset + len(batch)], source, same_arrays=reader.in_memory
                )
                offset += len(batch)
                bar.update(len(batch))
    result = evaluator.compute()
    shadow = truth.extra.get("shadowed_split")
    return replace(result, shadowed_split=dict(shadow)) if isinstance(shadow, dict) else result


@dataclass(frozen=True)
class ValidationReport:
    """What ``validate_submission`` checked.

    Attributes:
        source: the submission.
        split: the split it is for.
        n_agents: agents in it.
        n_shards: files it spans.
        meta: its meta.
        keys_checked: whether its agents were compared with the split's (needs a setting, a
            split, a ground truth or a manifest).
        against: what the agents were compared with, e.g. ``closed_world/test_unseen of
            longcomp-synth v1``; "" when only the format was checked.
        shadowed_split: set when that split shadows a shipped one (``splits.registry.shadow_record``).
    """

    source: str
    split: str
    n_agents: int
    n_shards: int
    meta: SubmissionMeta
    keys_checked: bool
    against: str = ""
    shadowed_split: dict[str, str] | None = None

    def summary(self) -> str:
        """One line saying what was checked and against what."""
        if self.keys_checked:
            against = f"against the agents of {self.against or 'the split'}"
        else:
            against = (
                "format only: no setting, split, ground truth or manifest given to compare the agents with"
            )
        shadow = (
            "; on a split that SHADOWS the shipped one, not the frozen benchmark"
            if self.shadowed_split
            else ""
        )
        return (
            f"{self.source}: valid submission for {self.meta.setting}/{self.split} "
            f"({self.n_agents} agents, {self.n_shards} file(s), method {self.meta.method!r}; {against}{shadow})"
        )


def validate_submission(
    predictions: PredictionsLike,
    setting: str | None = None,
    split: str | None = None,
    *,
    gt: GroundTruthLike | None = None,
    manifest: Any = None,
    manifest_sha256: str | None = None,
    dataset: str | None = None,
    version: str | None = None,
    splits_dir: Any = None,
    allow_missing: bool = False,
    batch_agents: int = DEFAULT_BATCH_AGENTS,
    progress: bool = False,
    allow_shadowing: bool = False,
) -> list[ValidationReport]:
    """Check a submission without scoring it.

    The agents are compared with the split's when a ground truth (``gt``), a manifest
    (``manifest`` table or file), a ``setting`` or a ``split`` (the frozen split; the setting,
    when not given, is the submission meta's) is given; otherwise only the format is checked
    (meta, shapes, dtypes, K, finite values, probabilities, duplicates). With both ``gt`` and
    ``manifest``, the cache must be the one built from that manifest.

    Returns:
        One report per split found in the submission(s).

    Raises:
        SubmissionError: the first problem found, naming the file and the agents at fault.
    """
    readers = open_predictions(predictions)
    if split is not None:
        for name, reader in readers.items():
            if name != split:
                raise SubmissionError(
                    f"{reader.source}: meta split is {name!r}, but {split!r} is being validated"
                )
    truth: GroundTruth | None = None
    if gt is not None:
        truth = resolve_ground_truth(
            list(readers),
            setting=setting,
            gt=gt,
            manifest=manifest,
            manifest_sha256=manifest_sha256,
            dataset=dataset or DEFAULT_DATASET,
            version=version,
            splits_dir=splits_dir,
            allow_shadowing=allow_shadowing,
        )
    reports = []
    for name, reader in readers.items():
        expected_sha = manifest_sha256
        keys: tuple[AgentIndex, np.ndarray, np.ndarray] | None = None
        label = f"{setting}/{name}" if setting else name
        against, shadow = "", None
        if truth is not None:
            part = truth.for_split(name)
            keys, expected_sha = (part.index, part.scenario_id, part.track_id), truth.manifest_sha256
            label = _split_label(truth, name)
            against, shadow = f"{label} of the ground truth", truth.extra.get("shadowed_split")
        elif manifest is not None:
            table, expected_sha = _read_manifest(manifest, manifest_sha256)
            cols = manifest_column_arrays(_filter_splits(table, [name]))
            keys = (AgentIndex(cols["scenario_id"], cols["track_id"]), cols["scenario_id"], cols["track_id"])
            against = f"{name} of the given manifest"
        elif setting is not None or split is not None:
            # A split without a setting: the setting the submission names (said in the report).
            used = setting or reader.meta.setting
            try:
                frozen = _load_split(
                    used, name, dataset or reader.meta.dataset, version, splits_dir, allow_shadowing
                )
            except ManifestError as exc:
                if setting is not None:
                    raise
                raise ManifestError(
                    f"{reader.source}: validating split {name} against the frozen {used}/{name} (setting taken from "
                    f"the submission's meta; give --setting, --gt or --manifest to choose): {exc}"
                ) from exc
            cols = manifest_column_arrays(frozen.manifest)
            keys = (AgentIndex(cols["scenario_id"], cols["track_id"]), cols["scenario_id"], cols["track_id"])
            expected_sha, label, shadow = frozen.sha256, f"{used}/{name}", frozen.shadowed
            against = f"{label} of {frozen.dataset} v{frozen.version}" + (
                "" if setting else " (setting taken from the submission's meta)"
            )
        check_meta(
            reader.meta,
            reader.source,
            dataset=dataset,
            setting=setting,
            split=split,
            manifest_sha256=expected_sha,
        )
        sid, tid = reader.keys()
        if tid.dtype != np.int64:
            raise SubmissionError(f"{reader.source}: track_id has dtype {tid.dtype}, expected int64")
        if keys is not None:
            check_keys(sid, tid, keys[0], keys[1], keys[2], reader.source, label, allow_missing=allow_missing)
        else:
            dup = duplicate_mask(sid, tid)
            if dup.any():
                raise SubmissionError(
                    f"{reader.source}: {int(dup.sum())} duplicate agent keys (scenario_id, track_id), "
                    f"e.g. {describe_agents(sid[dup], tid[dup])}"
                )
        dtypes = TRAJECTORY_DTYPES_MEMORY if reader.in_memory else TRAJECTORY_DTYPES_FILE
        with progress_bar(
            enabled=progress, total=reader.num_agents, desc="validate", unit="agent", leave=False
        ) as bar:
            for source, batch in reader.iter_batches(batch_agents):
                check_batch(batch, source, trajectory_dtypes=dtypes)
                bar.update(len(batch))
        reports.append(
            ValidationReport(
                reader.source,
                name,
                reader.num_agents,
                len(reader.shards),
                reader.meta,
                keys is not None,
                against,
                shadow,
            )
        )
    return reports
