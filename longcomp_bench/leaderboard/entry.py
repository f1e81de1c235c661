"""Building, writing and reading leaderboard entries.

An entry is one JSON file, ``<leaderboard>/<dataset>/v<version>/<setting>/<method>.json``, made from the
``evaluate()`` results of a method on both test splits of a setting, over one or several training
seeds (``docs/leaderboard.md`` describes every field):

* ``metrics[split]``: the seed mean of every group's mean (balanced headline, overall, per
  difficulty class, per object type, per composition). Each seed is scored on the same agents, so
  the mean of the group means is the group mean of the seed-averaged per-agent values; the
  headline's sample standard deviation over seeds sits beside it (``headline_std``, null for one
  seed), and the difficulty classes the headline averages (``headline_classes``).
* ``metrics[split].ci``: the seeds' bootstrap intervals, bound by bound averaged. For one seed this
  is that seed's interval; for several it approximates the test-set sampling interval of the mean
  (each seed's interval is over the same test agents), and the seed spread is ``headline_std``.
* ``gap``: the method's own generalization gap, the mean over minADE6, minFDE6 and Brier-minFDE6 of
  Unseen / Seen - 1 on the seed-mean headline values, with the averaged bootstrap interval of the
  seeds' own gaps and the standard deviation of the seeds' gaps.
* ``seeds.per_seed``: each seed's headline values and own gap, so every mean can be checked.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Union

from longcomp_bench import __version__
from longcomp_bench.errors import ConfigError, ShadowedSplitWarning
from longcomp_bench.evaluation.constants import METRIC_NAMES, SEEN_SPLIT, UNSEEN_SPLIT
from longcomp_bench.evaluation.result import EvalResult, SplitResult, generalization_gap, relative_change
from longcomp_bench.evaluation.stratify import GroupStats
from longcomp_bench.io.atomic import atomic_path
from longcomp_bench.leaderboard.schema import (
    ENTRY_FORMAT,
    SHADOW_FIELDS,
    VALIDATION_METRICS,
    EntryError,
    check_entry_schema,
    is_valid_method_name,
)

ResultLike = Union[EvalResult, Mapping[str, Any], str, os.PathLike]
SeedLike = Union[ResultLike, tuple[ResultLike, ResultLike]]

# The paper's names of the reference baselines (Table I); other methods show their own name.
DISPLAY_NAMES: Final = {
    "constant_velocity": "Constant velocity",
    "kalman": "Kalman (6 modes)",
    "mtr": "MTR",
    "mtr_tmn": "MTR + TMN-Inspired",
    "mtr_aux": "MTR + Auxiliary",
    "mtr_both": "MTR + Both",
}
ENTRY_SUFFIX: Final = ".json"


# ------------------------------------------------------------------------------------------------
# Reading evaluation results
# ------------------------------------------------------------------------------------------------


def load_result(result: ResultLike) -> EvalResult:
    """An ``EvalResult`` from itself, its ``to_dict()`` form or a results JSON file.

    Raises:
        EntryError: the dict or file is not an evaluation result.
    """
    if isinstance(result, EvalResult):
        return result
    if isinstance(result, Mapping):
        try:
            return EvalResult.from_dict(result)
        except (KeyError, TypeError, ValueError) as exc:
            raise EntryError(f"not an evaluation result dict ({type(exc).__name__}: {exc})") from exc
    try:
        return EvalResult.load(result)
    except ConfigError as exc:
        raise EntryError(str(exc)) from exc


@dataclass(frozen=True)
class SeedEvaluation:
    """One training seed's scores on both test splits.

    Attributes:
        seen, unseen: the ``test_seen`` and ``test_unseen`` results.
        method, dataset, setting, manifest_sha256: as recorded by the evaluation.
        config: the evaluation options that can change a result.
        gap_ci: bootstrap interval of the seed's own gap, when the evaluation was its own reference.
        source: what the results came from (for messages).
        shadowed_split: the evaluation's record of a split that shadows a shipped one, if any.
    """

    seen: SplitResult
    unseen: SplitResult
    method: str
    dataset: str
    setting: str
    manifest_sha256: str
    config: dict[str, Any]
    gap_ci: tuple[float, float] | None
    source: str
    shadowed_split: dict[str, str] | None = None

    @property
    def gap(self) -> float:
        return own_gap(self.seen.headline, self.unseen.headline)


def _describe(result: ResultLike) -> str:
    if isinstance(result, (str, os.PathLike)):
        return str(result)
    if isinstance(result, EvalResult):
        return f"the evaluation of {result.method or '?'} on {result.setting or '?'}"
    return f"the results dict of {result.get('method') or '?'} on {result.get('setting') or '?'}"


def _same_values(a: Mapping[str, float], b: Mapping[str, float]) -> bool:
    return all((math.isnan(a[m]) and math.isnan(b[m])) or a[m] == b[m] for m in METRIC_NAMES)


def seed_evaluation(seen: ResultLike, unseen: ResultLike | None = None) -> SeedEvaluation:
    """Pair the two test splits of one seed.

    Args:
        seen: a result holding ``test_seen`` (and ``test_unseen`` too when ``unseen`` is None).
        unseen: a result holding ``test_unseen``, when the splits were scored separately.

    Raises:
        EntryError: a split is missing, the two results disagree on what was evaluated, or
            agents of a split were not scored (a partial submission).
    """
    first = load_result(seen)
    second = first if unseen is None else load_result(unseen)
    source = _describe(seen) if unseen is None else f"{_describe(seen)} + {_describe(unseen)}"
    for result, split in ((first, SEEN_SPLIT), (second, UNSEEN_SPLIT)):
        if split not in result.splits:
            raise EntryError(
                f"{source}: the evaluation has no {split} split (has {', '.join(result.splits)})"
            )
    if second is not first:
        for name in ("dataset", "setting", "manifest_sha256"):
            if getattr(first, name) != getattr(second, name):
                raise EntryError(
                    f"{source}: the Seen and Unseen results disagree on {name} "
                    f"({getattr(first, name)!r} vs {getattr(second, name)!r})"
                )
    seen_split, unseen_split = first.splits[SEEN_SPLIT], second.splits[UNSEEN_SPLIT]
    for split in (seen_split, unseen_split):
        if split.n_missing:
            raise EntryError(
                f"{source}: {split.n_missing} agents of {split.split} were not scored; a leaderboard entry "
                "needs predictions for every agent of both test splits"
            )
    gap_ci = None
    comp = second.comparison
    # The evaluator's gap interval is the method's own gap only when Seen was its own reference.
    if (
        second is first
        and comp is not None
        and comp.gap_ci is not None
        and _same_values(comp.reference_seen, seen_split.headline)
    ):
        gap_ci = comp.gap_ci
    return SeedEvaluation(
        seen=seen_split,
        unseen=unseen_split,
        method=first.method,
        dataset=first.dataset,
        setting=first.setting,
        manifest_sha256=first.manifest_sha256,
        config=dict(first.config),
        gap_ci=gap_ci,
        source=source,
        shadowed_split=first.shadowed_split or second.shadowed_split,
    )


# ------------------------------------------------------------------------------------------------
# Aggregation over seeds
# ------------------------------------------------------------------------------------------------


def _num(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _mean(values: Sequence[float]) -> float:
    """Mean, undefined (NaN) as soon as one value is."""
    if any(not math.isfinite(v) for v in values):
        return math.nan
    return math.fsum(values) / len(values)


def _std(values: Sequence[float]) -> float:
    """Sample standard deviation (ddof 1); NaN for fewer than two values or an undefined one."""
    if len(values) < 2 or any(not math.isfinite(v) for v in values):
        return math.nan
    mean = _mean(values)
    return math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (len(values) - 1))


def own_gap(seen: Mapping[str, float], unseen: Mapping[str, float]) -> float:
    """Mean of Unseen / Seen - 1 over minADE6, minFDE6 and Brier-minFDE6 (the paper's gap); NaN if undefined."""
    return generalization_gap(relative_change(unseen, seen))


def _mean_groups(
    groups: Sequence[Mapping[str, GroupStats]], what: str, sources: Sequence[str]
) -> dict[str, Any]:
    keys = list(groups[0])
    for other, source in zip(groups[1:], sources[1:]):
        if list(other) != keys or any(other[k].n != groups[0][k].n for k in keys):
            raise EntryError(
                f"{source}: its {what} groups differ from those of {sources[0]}; every seed must be scored "
                "on the same agents"
            )
    return {k: _mean_group([g[k] for g in groups]) for k in keys}


def _mean_group(stats: Sequence[GroupStats]) -> dict[str, Any]:
    return {
        "n": stats[0].n,
        "n_excluded": stats[0].n_excluded,
        **{m: _num(_mean([s.means[m] for s in stats])) for m in METRIC_NAMES},
    }


def _interval(bounds: Sequence[tuple[float, float] | None]) -> list[float | None] | None:
    if any(b is None for b in bounds):
        return None
    lows, highs = [b[0] for b in bounds], [b[1] for b in bounds]  # type: ignore[index]
    return [_num(_mean(lows)), _num(_mean(highs))]


def split_metrics(results: Sequence[SplitResult], sources: Sequence[str]) -> dict[str, Any]:
    """The ``metrics[split]`` block: seed means of every group, the headline's spread and intervals."""
    first = results[0]
    for other, source in zip(results[1:], sources[1:]):
        for name in ("n_agents", "n_scored", "n_excluded"):
            if getattr(other, name) != getattr(first, name):
                raise EntryError(
                    f"{source}: {first.split} has {name} {getattr(other, name)}, but {sources[0]} has "
                    f"{getattr(first, name)}; every seed must be scored on the same agents"
                )
    classes = first.averaged_classes
    for other, source in zip(results[1:], sources[1:]):
        if other.averaged_classes != classes:
            raise EntryError(
                f"{source}: the {first.split} headline averages {', '.join(other.averaged_classes) or 'no class'}, "
                f"but {sources[0]}'s averages {', '.join(classes) or 'no class'}; seeds must average the same classes"
            )
    n = len(results)
    headline = {m: _num(_mean([r.headline[m] for r in results])) for m in METRIC_NAMES}
    std = {m: _num(_std([r.headline[m] for r in results])) for m in METRIC_NAMES} if n > 1 else None
    ci = None
    if all(r.ci is not None for r in results):
        ci = {m: _interval([r.ci[m] for r in results]) for m in METRIC_NAMES}  # type: ignore[index]
    return {
        "n_agents": first.n_agents,
        "n_scored": first.n_scored,
        "n_excluded": first.n_excluded,
        "n_missing": 0,
        "headline": headline,
        "headline_classes": list(classes),
        "headline_std": std,
        "ci": ci,
        "overall": _mean_group([r.overall for r in results]),
        "by_difficulty": _mean_groups([r.by_difficulty for r in results], "difficulty", sources),
        "by_object_type": _mean_groups([r.by_object_type for r in results], "object type", sources),
        "by_composition": _mean_groups([r.by_composition for r in results], "composition", sources),
    }


def _headline_values(block: Mapping[str, float | None]) -> dict[str, float]:
    return {m: math.nan if block[m] is None else float(block[m]) for m in METRIC_NAMES}


def gap_block(
    seen_headline: Mapping[str, float | None],
    unseen_headline: Mapping[str, float | None],
    seed_gaps: Sequence[float],
    seed_gap_cis: Sequence[tuple[float, float] | None],
) -> dict[str, Any]:
    """The ``gap`` block from the seed-mean headlines and the seeds' own gaps."""
    seen, unseen = _headline_values(seen_headline), _headline_values(unseen_headline)
    rel = relative_change(unseen, seen)
    return {
        "value": _num(generalization_gap(rel)),
        "ci": _interval(seed_gap_cis),
        "std": _num(_std(seed_gaps)) if len(seed_gaps) > 1 else None,
        "relative_unseen": {m: _num(rel[m]) for m in METRIC_NAMES},
    }


# ------------------------------------------------------------------------------------------------
# The entry
# ------------------------------------------------------------------------------------------------


def registered_version(
    dataset: str, setting: str, manifest_sha256: str, splits_dir: str | os.PathLike[str] | None = None
) -> str:
    """The registered split version whose manifest has ``manifest_sha256``.

    Raises:
        EntryError: no registered split of ``dataset``/``setting`` has that hash.
    """
    from longcomp_bench.splits.api import available_splits, search_dirs

    for _folder, entry in available_splits(splits_dir):
        if entry.dataset == dataset and entry.setting == setting and entry.sha256 == manifest_sha256:
            return entry.version
    searched = ", ".join(str(d) for d in search_dirs(splits_dir))
    raise EntryError(
        f"manifest {manifest_sha256[:16]}... of {dataset}/{setting} is not a registered split in {searched}; "
        "a leaderboard entry must be scored on a registered split (or pass manifest_version)"
    )


def _check_url(name: str, url: str | None) -> str | None:
    if url is None or url == "":
        return None
    if not (url.startswith("http://") or url.startswith("https://")) or any(c.isspace() for c in url):
        raise EntryError(f"{name} must be an http(s) URL without spaces, got {url!r}")
    return url


def make_entry(
    seen: ResultLike,
    unseen: ResultLike | None = None,
    *,
    command: str,
    other_seeds: Sequence[SeedLike] = (),
    seed_values: Sequence[int | None] | None = None,
    method: str | None = None,
    display_name: str | None = None,
    dataset: str | None = None,
    setting: str | None = None,
    manifest_version: str | int | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    num_parameters: int | None = None,
    validation_score: float | None = None,
    validation_metric: str = "brier_min_fde",
    validation_split: str = "val",
    code_url: str | None = None,
    paper_url: str | None = None,
    external_data: bool = False,
    notes: str | None = None,
    budget: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A leaderboard entry from ``evaluate()`` results on ``test_seen`` and ``test_unseen``.

    Args:
        seen: the (first) seed's result holding ``test_seen``, and ``test_unseen`` too when
            ``unseen`` is None: an ``EvalResult``, its ``to_dict()`` or a results JSON path.
        unseen: that seed's ``test_unseen`` result, when the splits were scored separately.
        command: the exact command(s) that produced the predictions and the scores.
        other_seeds: the results of the other training seeds, each a result holding both test
            splits or a ``(seen, unseen)`` pair; the entry reports the mean and the standard
            deviation over all seeds.
        seed_values: the training seed of each result, first seed first (None where unknown).
        method: the entry's name, also its file name (default: the evaluation's method name);
            lower case letters, digits, ``_``, ``.``, ``-``.
        display_name: the name shown in tables (default: the paper's name of a reference
            baseline, else ``method``).
        dataset, setting: checked against the evaluation when given.
        manifest_version: the split version; looked up in the split registry by the manifest's
            sha256 when None.
        splits_dir: a splits folder to look the version up in (default: the search path).
        num_parameters: trainable parameters of the model (0 for a method without any).
        validation_score: the model's score on the validation split (checkpoint selection).
        validation_metric: the metric of ``validation_score`` (default Brier-minFDE6).
        validation_split: the split ``validation_score`` was measured on.
        code_url, paper_url: http(s) links.
        external_data: whether the method used data beyond the setting's train split.
        notes: free text: budget, preset, anything a reader needs to interpret the numbers.
        budget: what the runs were trained with, recorded as the entry's ``budget`` (``preset``,
            ``epochs``, ``max_steps``, ``epochs_trained``, ``steps``, ``batch_size``, ``n_seeds``,
            ``device``); ``n_seeds`` must equal the number of seed results. None: no such field.

    Returns:
        The entry, a JSON-ready dict that passes ``check_entry_schema``.

    Raises:
        EntryError: missing splits or agents, seeds scored on different agents or manifests,
            an invalid name, URL or count, or a manifest that is not registered.
    """
    evals = [seed_evaluation(seen, unseen)]
    for item in other_seeds:
        evals.append(seed_evaluation(*item) if isinstance(item, tuple) else seed_evaluation(item))
    first = evals[0]
    for ev in evals[1:]:
        for name in ("dataset", "setting", "manifest_sha256"):
            if getattr(ev, name) != getattr(first, name):
                raise EntryError(
                    f"{ev.source}: evaluated with {name} {getattr(ev, name)!r}, but {first.source} with "
                    f"{getattr(first, name)!r}; all seeds of an entry share one split"
                )
        if ev.config != first.config:
            raise EntryError(
                f"{ev.source}: evaluation options {ev.config} differ from {first.source}'s {first.config}; "
                "intervals of different bootstrap settings cannot be averaged"
            )
    if dataset is not None and dataset != first.dataset:
        raise EntryError(f"{first.source}: evaluated on dataset {first.dataset!r}, not {dataset!r}")
    if setting is not None and setting != first.setting:
        raise EntryError(f"{first.source}: evaluated on setting {first.setting!r}, not {setting!r}")
    name = method if method is not None else first.method
    if not is_valid_method_name(name or ""):
        raise EntryError(
            f"method name {name!r} is not a valid entry name (lower case letters, digits, '_', '.', '-'; "
            "it is the entry's file name): pass method="
        )
    if seed_values is not None and len(seed_values) != len(evals):
        raise EntryError(f"{len(seed_values)} seed values for {len(evals)} seed results")
    seeds = list(seed_values) if seed_values is not None else [None] * len(evals)
    if num_parameters is not None and (
        isinstance(num_parameters, bool) or int(num_parameters) != num_parameters or num_parameters < 0
    ):
        raise EntryError(f"num_parameters must be a non-negative integer, got {num_parameters!r}")
    if validation_metric not in VALIDATION_METRICS:
        raise EntryError(
            f"validation_metric {validation_metric!r} is not one of {', '.join(VALIDATION_METRICS)}"
        )
    if validation_score is not None and not math.isfinite(float(validation_score)):
        raise EntryError(f"validation_score must be finite, got {validation_score!r}")
    if not command or not command.strip():
        raise EntryError("an entry needs the exact command that produced it (command=)")
    version = (
        str(manifest_version)
        if manifest_version is not None
        else registered_version(first.dataset, first.setting, first.manifest_sha256, splits_dir)
    )
    shadow = next((ev.shadowed_split for ev in evals if ev.shadowed_split), None)
    if shadow is None:
        from longcomp_bench.splits.registry import shadow_record

        shadow = shadow_record(first.dataset, first.setting, version, first.manifest_sha256, first.source)
    if shadow is not None:
        warnings.warn(
            f"SHADOWED SPLIT: the entry of {name} is scored on {first.dataset} {first.setting} v{version} with "
            f"manifest {first.manifest_sha256[:16]}..., not the shipped {shadow['shipped_sha256'][:16]}...; it "
            "records this and `leaderboard validate` refuses it",
            ShadowedSplitWarning,
            stacklevel=2,
        )
    sources = [ev.source for ev in evals]
    metrics = {
        SEEN_SPLIT: split_metrics([ev.seen for ev in evals], sources),
        UNSEEN_SPLIT: split_metrics([ev.unseen for ev in evals], sources),
    }
    entry: dict[str, Any] = {
        "format": ENTRY_FORMAT,
        "method": name,
        "display_name": display_name or DISPLAY_NAMES.get(name, name),
        "dataset": first.dataset,
        "setting": first.setting,
        "package_version": __version__,
        "manifest_version": version,
        "manifest_sha256": first.manifest_sha256,
        "metrics": metrics,
        "gap": gap_block(
            metrics[SEEN_SPLIT]["headline"],
            metrics[UNSEEN_SPLIT]["headline"],
            [ev.gap for ev in evals],
            [ev.gap_ci for ev in evals],
        ),
        "seeds": {
            "n": len(evals),
            "per_seed": [
                {
                    "seed": None if s is None else int(s),
                    SEEN_SPLIT: {m: _num(ev.seen.headline[m]) for m in METRIC_NAMES},
                    UNSEEN_SPLIT: {m: _num(ev.unseen.headline[m]) for m in METRIC_NAMES},
                    "gap": _num(ev.gap),
                    "gap_ci": None if ev.gap_ci is None else [_num(ev.gap_ci[0]), _num(ev.gap_ci[1])],
                }
                for s, ev in zip(seeds, evals)
            ],
        },
        "evaluation": dict(first.config),
        "num_parameters": None if num_parameters is None else int(num_parameters),
        "validation_score": None
        if validation_score is None
        else {"metric": validation_metric, "split": validation_split, "value": float(validation_score)},
        "code_url": _check_url("code_url", code_url),
        "paper_url": _check_url("paper_url", paper_url),
        "external_data": bool(external_data),
        "command": command.strip(),
        "notes": notes or None,
    }
    if shadow is not None:
        entry["shadowed_split"] = {k: str(shadow[k]) for k in SHADOW_FIELDS}
    if budget is not None:
        if budget.get("n_seeds") != len(evals):
            raise EntryError(f"budget n_seeds {budget.get('n_seeds')!r} for {len(evals)} seed results")
        entry["budget"] = dict(budget)
    check_entry_schema(entry, f"entry {name} ({first.dataset}/{first.setting})")
    return entry


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` atomically, with the permissions of a plain ``open()`` (files meant to be shared)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def entry_path(entry: Mapping[str, Any], leaderboard_dir: str | os.PathLike[str]) -> Path:
    """``<leaderboard_dir>/<dataset>/v<manifest_version>/<setting>/<method>.json``.

    The split version is part of the path: one method has one entry per benchmark version.
    """
    return (
        Path(leaderboard_dir)
        / entry["dataset"]
        / f"v{entry['manifest_version']}"
        / entry["setting"]
        / f"{entry['method']}{ENTRY_SUFFIX}"
    )


def entry_json(entry: Mapping[str, Any]) -> str:
    """The entry's file content: indented JSON, keys in the entry's order, a final newline."""
    return json.dumps(entry, indent=2, allow_nan=False, ensure_ascii=False) + "\n"


def write_entry(
    entry: Mapping[str, Any], leaderboard_dir: str | os.PathLike[str], *, overwrite: bool = True
) -> Path:
    """Check ``entry`` against the schema and write it atomically at ``entry_path(entry, dir)``.

    Args:
        entry: an entry (``make_entry``).
        leaderboard_dir: the leaderboard folder.
        overwrite: replace an entry already there (a resubmission); ``EntryError`` otherwise.

    Returns:
        The path written.
    """
    check_entry_schema(entry)
    path = entry_path(entry, leaderboard_dir)
    if path.exists() and not overwrite:
        raise EntryError(f"{path} exists; pass overwrite=True to replace the entry")
    write_text(path, entry_json(entry))
    return path


def read_entry(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read an entry file and check it against the schema.

    Raises:
        EntryError: unreadable, not JSON, or not a valid entry (the message names the file and the fields).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise EntryError(f"{path}: cannot read the entry ({exc})") from exc
    try:
        entry = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        raise EntryError(f"{path}: not valid JSON ({exc})") from exc
    check_entry_schema(entry, str(path))
    return entry


def _reject_constant(name: str) -> float:
    # Python's json accepts NaN and Infinity, which JSON does not; an entry must not hold them.
    raise ValueError(f"{name} is not valid JSON")


def entry_files(leaderboard_dir: str | os.PathLike[str]) -> list[Path]:
    """The entry files of a leaderboard folder, ``<dataset>/v<version>/<setting>/<method>.json``, sorted."""
    root = Path(leaderboard_dir)
    return sorted(p for p in root.glob(f"*/*/*/*{ENTRY_SUFFIX}") if p.is_file())


def read_entries(leaderboard_dir: str | os.PathLike[str]) -> list[tuple[Path, dict[str, Any]]]:
    """Every entry of a leaderboard folder, schema-checked, as ``(path, entry)`` sorted by path."""
    return [(path, read_entry(path)) for path in entry_files(leaderboard_dir)]


# ------------------------------------------------------------------------------------------------
# From reference runs (``longcomp train`` run folders)
# ------------------------------------------------------------------------------------------------


def entry_from_runs(
    run_dirs: Sequence[str | os.PathLike[str]], *, command: str, **options: Any
) -> dict[str, Any]:
    """An entry from the run folders of ``longcomp train`` (one per seed of the same method).

    Each folder holds ``run.json`` (method, seed, parameter count, epoch history) and
    ``evaluation.json`` (both test splits). The validation score is the best validation
    Brier-minFDE6 of the run's history (the checkpoint selection criterion), averaged over seeds.

    Args:
        run_dirs: the seeds' run folders.
        command: the exact commands of the runs.
        **options: passed to ``make_entry`` (``code_url``, ``notes``, ``splits_dir``...); they take
            precedence over what the runs record.

    Raises:
        EntryError: a folder is not a finished run, or the runs are of different methods.
    """
    if not run_dirs:
        raise EntryError("entry_from_runs needs at least one run folder")
    records = []
    for run in run_dirs:
        path = Path(run) / "run.json"
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise EntryError(f"{path}: not a readable run record ({exc}); is {run} a finished run?") from exc
        evaluation = Path(run) / str(record.get("evaluation", "evaluation.json"))
        if not evaluation.is_file():
            raise EntryError(f"{evaluation} not found: the run {run} has not been scored")
        records.append((record, evaluation))
    methods = {r["config"]["method"] for r, _ in records}
    if len(methods) != 1:
        raise EntryError(
            f"runs {', '.join(map(str, run_dirs))} are of several methods: {', '.join(sorted(methods))}"
        )
    seeds = [r["config"].get("train", {}).get("seed") for r, _ in records]
    params = {r.get("num_parameters") for r, _ in records}
    val_scores = []
    for record, _ in records:
        # NaN (an epoch whose validation agents had no future) is written as NaN by json.dumps.
        values = [h.get("val_brier_min_fde") for h in record.get("history") or []]
        finite = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
        if finite:
            val_scores.append(min(finite))
    defaults: dict[str, Any] = {
        "method": methods.pop(),
        "seed_values": seeds if any(s is not None for s in seeds) else None,
        "num_parameters": params.pop() if len(params) == 1 else None,
        "validation_score": _mean(val_scores) if len(val_scores) == len(records) else None,
    }
    defaults.update(options)
    evaluations = [e for _, e in records]
    return make_entry(evaluations[0], command=command, other_seeds=evaluations[1:], **defaults)
