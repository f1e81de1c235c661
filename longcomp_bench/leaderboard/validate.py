"""``longcomp leaderboard validate``: every entry against the schema, itself, and the shipped split.

Three layers of checks, each reported per file:

1. the schema (``longcomp_bench.leaderboard.schema``);
2. internal consistency: the file sits at ``<dataset>/v<version>/<setting>/<method>.json`` of its own fields;
   each headline is the balanced mean of the difficulty classes its evaluation's rule chose
   (``entry_headline_classes``); the headline is the mean of the
   seeds' values and ``headline_std`` their standard deviation; the gap follows from the headlines;
   counts add up and intervals are ordered. Numbers edited by hand, or copied from another run,
   fail here;
3. the split: the entry's ``manifest_sha256`` is the sha256 of the registered manifest of its
   (dataset, setting, manifest_version), loaded and verified with ``load_splits``, and each test
   split of the entry has as many agents as that split.

Whatever the search path, an entry scored on a split that shadows a shipped frozen one (it
records ``shadowed_split``, or its (dataset, setting, manifest_version) is shipped with another
sha256) is invalid: it is not a result on the frozen benchmark.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from longcomp_bench.errors import ConfigError
from longcomp_bench.evaluation.constants import GAP_METRICS, METRIC_NAMES
from longcomp_bench.evaluation.stratify import (
    BALANCE_RULES,
    DIFFICULTY_CLASSES,
    MIN_CLASS_AGENTS,
    NO_CLASS,
    choose_headline_classes,
)
from longcomp_bench.leaderboard.entry import ENTRY_SUFFIX, entry_path
from longcomp_bench.leaderboard.schema import ENTRY_SPLITS, EntryError, entry_schema_errors

REL_TOLERANCE: Final = 1e-9  # relative; means recomputed in another order differ by a few ulps
ABS_TOLERANCE: Final = 1e-12


@dataclass(frozen=True)
class Problem:
    """One failed check of one file."""

    path: Path
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


@dataclass(frozen=True)
class LeaderboardReport:
    """What ``validate_leaderboard`` found.

    Attributes:
        root: the leaderboard folder.
        files: every entry file checked, sorted.
        problems: every failed check, in file order.
        manifest_checked: whether the entries were compared with the registered splits.
    """

    root: Path
    files: tuple[Path, ...]
    problems: tuple[Problem, ...]
    manifest_checked: bool

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        bad = len({p.path for p in self.problems})
        against = (
            "schema, consistency and split hashes" if self.manifest_checked else "schema and consistency"
        )
        if self.ok:
            return f"{len(self.files)} leaderboard entries in {self.root} are valid ({against})"
        return (
            f"{bad} of {len(self.files)} leaderboard entries in {self.root} are invalid: "
            f"{len(self.problems)} problems ({against})"
        )

    def raise_for_problems(self) -> None:
        """``EntryError`` listing the problems, when there are any."""
        if self.problems:
            raise EntryError("; ".join(str(p) for p in self.problems))


# ------------------------------------------------------------------------------------------------
# Internal consistency
# ------------------------------------------------------------------------------------------------


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=REL_TOLERANCE, abs_tol=ABS_TOLERANCE)


def mean_or_none(values: Sequence[float | None]) -> float | None:
    """Mean of JSON values; None when empty or when one is None (undefined)."""
    if not values or any(v is None for v in values):
        return None
    return math.fsum(values) / len(values)  # type: ignore[arg-type]


def std_or_none(values: Sequence[float | None]) -> float | None:
    """Sample standard deviation (ddof 1) of JSON values; None for fewer than two or an undefined one."""
    mean = mean_or_none(values)
    if mean is None or len(values) < 2:
        return None
    return math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (len(values) - 1))  # type: ignore[operator]


def relative_or_none(value: float | None, reference: float | None) -> float | None:
    """value / reference - 1; None when either is undefined or the reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return value / reference - 1.0


def _gap(seen: Mapping[str, float | None], unseen: Mapping[str, float | None]) -> float | None:
    return mean_or_none([relative_or_none(unseen[m], seen[m]) for m in GAP_METRICS])


def _fmt(value: float | None) -> str:
    return "null" if value is None else repr(value)


# Entries scored before the class rule existed record neither the rule nor the classes: their
# headlines averaged each split's non-empty classes (the paper's rule).
LEGACY_BALANCE_RULE: Final = "paper"


def entry_class_counts(entry: Mapping[str, Any], split: str) -> dict[str, int]:
    """Scored agents of each difficulty class in an entry's ``split`` (0 for a class it lacks)."""
    groups = entry["metrics"][split]["by_difficulty"]
    return {c: int(groups[c]["n"]) if c in groups else 0 for c in DIFFICULTY_CLASSES}


def balanced_or_none(block: Mapping[str, Any], classes: Sequence[str], metric: str) -> float | None:
    """The mean over ``classes`` of a ``metrics[split]`` block's class means; None when a class is
    empty or undefined, or ``classes`` is empty."""
    groups = block["by_difficulty"]
    if any(c not in groups or groups[c]["n"] == 0 for c in classes):
        return None
    return mean_or_none([groups[c][metric] for c in classes])


def entry_headline_classes(entry: Mapping[str, Any]) -> dict[str, tuple[str, ...]]:
    """split -> the difficulty classes an entry's stored headlines average.

    What the entry records (``metrics[split].headline_classes``) when it does; otherwise what its
    evaluation's rule (``evaluation.balanced_classes``, the paper's for an entry that predates
    the rule) chooses from its own per-class counts.

    Raises:
        ConfigError: the entry's evaluation names an unknown rule or threshold.
    """
    evaluation = entry["evaluation"]
    rule = evaluation.get("balanced_classes", LEGACY_BALANCE_RULE)
    if rule not in BALANCE_RULES:
        raise ConfigError(f"evaluation.balanced_classes {rule!r} is not one of {BALANCE_RULES}")
    counts = {split: entry_class_counts(entry, split) for split in ENTRY_SPLITS}
    chosen = choose_headline_classes(
        counts, rule, int(evaluation.get("min_class_agents", MIN_CLASS_AGENTS))
    ).classes
    out = {}
    for split in ENTRY_SPLITS:
        recorded = entry["metrics"][split].get("headline_classes")
        out[split] = chosen[split] if recorded is None else tuple(recorded)
    return out


def consistency_errors(entry: Mapping[str, Any]) -> list[str]:
    """Contradictions between an entry's numbers (the entry must already pass the schema).

    Returns:
        Messages naming the field and both values; empty when the entry is consistent.
    """
    errors: list[str] = []
    try:
        headline_classes = entry_headline_classes(entry)
    except ConfigError as exc:
        return [str(exc)]
    evaluation = entry["evaluation"]
    rule = evaluation.get("balanced_classes", LEGACY_BALANCE_RULE)
    expected_classes = choose_headline_classes(
        {split: entry_class_counts(entry, split) for split in ENTRY_SPLITS},
        rule,
        int(evaluation.get("min_class_agents", MIN_CLASS_AGENTS)),
    ).classes
    per_seed = entry["seeds"]["per_seed"]
    n = entry["seeds"]["n"]
    if len(per_seed) != n:
        errors.append(f"seeds.n is {n}, but seeds.per_seed has {len(per_seed)} items")
    budget = entry.get("budget")
    if budget is not None and budget["n_seeds"] != n:
        errors.append(f"budget.n_seeds is {budget['n_seeds']}, but seeds.n is {n}")
    for split in ENTRY_SPLITS:
        block = entry["metrics"][split]
        where = f"metrics.{split}"
        total = block["n_scored"] + block["n_excluded"] + block["n_missing"]
        if total != block["n_agents"]:
            errors.append(
                f"{where}: n_scored + n_excluded + n_missing = {total}, but n_agents = {block['n_agents']}"
            )
        classes = block["by_difficulty"]
        unknown = sorted(set(classes) - {*DIFFICULTY_CLASSES, NO_CLASS})
        if unknown:
            errors.append(f"{where}.by_difficulty: unknown classes {unknown}")
        counted = sum(g["n"] for g in classes.values())
        if counted != block["n_scored"]:
            errors.append(
                f"{where}.by_difficulty: classes hold {counted} agents, but n_scored = {block['n_scored']}"
            )
        averaged = headline_classes[split]
        if averaged != expected_classes[split]:
            errors.append(
                f"{where}.headline_classes is {list(averaged)}, but the rule {rule!r} of its evaluation "
                f"chooses {list(expected_classes[split])} from its class counts"
            )
        for m in METRIC_NAMES:
            balanced = balanced_or_none(block, averaged, m)
            if not _close(block["headline"][m], balanced):
                errors.append(
                    f"{where}.headline.{m} is {_fmt(block['headline'][m])}, but the balanced mean of its "
                    f"difficulty classes ({', '.join(averaged) or 'none'}) is {_fmt(balanced)}"
                )
            seeds = [s[split][m] for s in per_seed]
            if not _close(block["headline"][m], mean_or_none(seeds)):
                errors.append(
                    f"{where}.headline.{m} is {_fmt(block['headline'][m])}, but the mean of seeds.per_seed is "
                    f"{_fmt(mean_or_none(seeds))}"
                )
            if block["ci"] is not None:
                low, high = block["ci"][m]
                if low is not None and high is not None and low > high:
                    errors.append(f"{where}.ci.{m}: low {low!r} is above high {high!r}")
        std = block["headline_std"]
        if len(per_seed) < 2:
            if std is not None:
                errors.append(f"{where}.headline_std must be null with one seed")
        elif std is None:
            errors.append(f"{where}.headline_std is null, but there are {len(per_seed)} seeds")
        else:
            for m in METRIC_NAMES:
                expected = std_or_none([s[split][m] for s in per_seed])
                if not _close(std[m], expected):
                    errors.append(
                        f"{where}.headline_std.{m} is {_fmt(std[m])}, but the seeds' standard deviation is "
                        f"{_fmt(expected)}"
                    )
    seen, unseen = (
        entry["metrics"][ENTRY_SPLITS[0]]["headline"],
        entry["metrics"][ENTRY_SPLITS[1]]["headline"],
    )
    gap = entry["gap"]
    if not _close(gap["value"], _gap(seen, unseen)):
        errors.append(f"gap.value is {_fmt(gap['value'])}, but the headlines give {_fmt(_gap(seen, unseen))}")
    for m in METRIC_NAMES:
        expected = relative_or_none(unseen[m], seen[m])
        if not _close(gap["relative_unseen"][m], expected):
            errors.append(
                f"gap.relative_unseen.{m} is {_fmt(gap['relative_unseen'][m])}, but the headlines give {_fmt(expected)}"
            )
    for i, s in enumerate(per_seed):
        expected = _gap(s[ENTRY_SPLITS[0]], s[ENTRY_SPLITS[1]])
        if not _close(s["gap"], expected):
            errors.append(
                f"seeds.per_seed[{i}].gap is {_fmt(s['gap'])}, but its headlines give {_fmt(expected)}"
            )
    if len(per_seed) > 1 and not _close(gap["std"], std_or_none([s["gap"] for s in per_seed])):
        errors.append(
            f"gap.std is {_fmt(gap['std'])}, but the seeds' gaps give {_fmt(std_or_none([s['gap'] for s in per_seed]))}"
        )
    if len(per_seed) < 2 and gap["std"] is not None:
        errors.append("gap.std must be null with one seed")
    for where, interval in [("gap.ci", gap["ci"])] + [
        (f"seeds.per_seed[{i}].gap_ci", s["gap_ci"]) for i, s in enumerate(per_seed)
    ]:
        if interval is not None and None not in interval and interval[0] > interval[1]:
            errors.append(f"{where}: low {interval[0]!r} is above high {interval[1]!r}")
    return errors


# ------------------------------------------------------------------------------------------------
# Against the registered split
# ------------------------------------------------------------------------------------------------


def shadowing_errors(entry: Mapping[str, Any]) -> list[str]:
    """An entry scored on a split that poses as a shipped frozen one (a schema-valid entry)."""
    from longcomp_bench.splits.registry import shipped_entry

    label = f"{entry['dataset']}/{entry['setting']}/v{entry['manifest_version']}"
    recorded = entry.get("shadowed_split")
    if recorded is not None:
        return [
            f"scored on a split that shadows the shipped {label} (manifest {recorded['manifest_sha256'][:16]}..., "
            f"shipped {recorded['shipped_sha256'][:16]}...; recorded in shadowed_split): not a result on the "
            "frozen benchmark"
        ]
    shipped = shipped_entry(entry["dataset"], entry["setting"], entry["manifest_version"])
    if shipped is not None and shipped.sha256 != entry["manifest_sha256"]:
        return [
            f"manifest_sha256 {entry['manifest_sha256'][:16]}... is not that of the shipped {label} "
            f"({shipped.sha256[:16]}...): the entry was scored on a split that shadows the frozen benchmark"
        ]
    return []


def manifest_errors(
    entry: Mapping[str, Any], splits_dir: str | os.PathLike[str] | None = None, *, _cache: dict | None = None
) -> list[str]:
    """Compare an entry with its registered split (``load_splits``, which verifies the manifest bytes).

    Args:
        entry: a schema-valid entry.
        splits_dir: a splits folder instead of the search path (the shipped splits).

    Returns:
        Messages; empty when the hash and both test splits' sizes match.
    """
    from longcomp_bench.errors import ManifestError
    from longcomp_bench.splits import load_splits

    key = (entry["dataset"], entry["setting"], entry["manifest_version"])
    cache = {} if _cache is None else _cache
    if key not in cache:
        try:
            cache[key] = load_splits(
                entry["setting"], ENTRY_SPLITS, entry["dataset"], entry["manifest_version"], splits_dir
            )
        except ManifestError as exc:
            cache[key] = exc
    splits = cache[key]
    label = f"{entry['dataset']}/{entry['setting']}/v{entry['manifest_version']}"
    if isinstance(splits, ManifestError):
        return [f"the split {label} cannot be loaded: {splits}"]
    errors = []
    expected = splits[ENTRY_SPLITS[0]].sha256
    if entry["manifest_sha256"] != expected:
        errors.append(
            f"manifest_sha256 {entry['manifest_sha256']} does not match the split {label}, whose manifest has "
            f"sha256 {expected}: the entry was scored on another manifest"
        )
    for name in ENTRY_SPLITS:
        have, want = entry["metrics"][name]["n_agents"], len(splits[name])
        if have != want:
            errors.append(
                f"metrics.{name}.n_agents is {have}, but the split {label}/{name} has {want} agents"
            )
    return errors


# ------------------------------------------------------------------------------------------------
# Entries and folders
# ------------------------------------------------------------------------------------------------


def validate_entry(
    entry: Any,
    *,
    path: str | os.PathLike[str] | None = None,
    root: str | os.PathLike[str] | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    check_manifest: bool = True,
    _cache: dict | None = None,
) -> list[str]:
    """Every problem of one entry: schema, then consistency and (optionally) the split.

    Args:
        entry: the parsed entry.
        path, root: the entry's file and its leaderboard folder, to check the file's place.
        splits_dir: a splits folder instead of the search path.
        check_manifest: compare with the registered split.

    Returns:
        The messages; empty when the entry is valid. Consistency and split checks run only on a
        schema-valid entry.
    """
    errors = entry_schema_errors(entry)
    if errors:
        return errors
    if path is not None and root is not None:
        expected = entry_path(entry, root)
        if Path(path).resolve() != expected.resolve():
            errors.append(
                f"the file should be {expected.relative_to(root)} (<dataset>/v<version>/<setting>/<method>.json of its "
                f"fields), not {Path(path).resolve().relative_to(Path(root).resolve())}"
            )
    errors.extend(consistency_errors(entry))
    errors.extend(shadowing_errors(entry))
    if check_manifest:
        errors.extend(manifest_errors(entry, splits_dir, _cache=_cache))
    return errors


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def validate_leaderboard(
    leaderboard_dir: str | os.PathLike[str],
    *,
    splits_dir: str | os.PathLike[str] | None = None,
    check_manifest: bool = True,
) -> LeaderboardReport:
    """Check every ``.json`` file under a leaderboard folder.

    Args:
        leaderboard_dir: the folder (``leaderboard/`` of the repository, by default the shipped one).
        splits_dir: a splits folder instead of the search path.
        check_manifest: compare each entry with its registered split.

    Returns:
        The report; ``report.ok`` when every file is a valid entry in its place.

    Raises:
        EntryError: the folder does not exist.
    """
    root = Path(leaderboard_dir)
    if not root.is_dir():
        raise EntryError(f"leaderboard folder {root} does not exist")
    files = sorted(p for p in root.rglob(f"*{ENTRY_SUFFIX}") if p.is_file())
    problems: list[Problem] = []
    cache: dict = {}
    for path in files:
        if len(path.relative_to(root).parts) != 4:
            problems.append(
                Problem(path, "an entry must sit at <dataset>/v<version>/<setting>/<method>.json")
            )
            continue
        try:
            entry = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
        except (OSError, ValueError) as exc:
            problems.append(Problem(path, f"not valid JSON ({exc})"))
            continue
        for message in validate_entry(
            entry, path=path, root=root, splits_dir=splits_dir, check_manifest=check_manifest, _cache=cache
        ):
            problems.append(Problem(path, message))
    return LeaderboardReport(root, tuple(files), tuple(problems), check_manifest)
