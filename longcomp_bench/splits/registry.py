"""The registry of split manifests: ``registry.json`` at the root of a splits folder.

Layout of a splits folder::

    registry.json
    <dataset>/v<version>/<setting>.parquet
    <dataset>/v<version>/<setting>.card.json

Versions are positive integers, written as strings (``"1"``). A registered (dataset, setting,
version) is immutable: registering it again with other content raises, so a changed split must
take a new version and an old one is never overwritten.

Shadowing: the registry shipped with the package (``resources.splits_dir()``) pins every frozen
(dataset, setting, version) to the sha256 of its manifest. A registry elsewhere (a folder in
``LONGCOMP_SPLITS``, ``splits_dir=``, a ``make-splits`` output) that claims a shipped name with
another manifest *shadows* the frozen benchmark; ``shadow_record`` describes such a claim, and the
stages refuse it unless told ``allow_shadowing`` (then they warn and record it; see
``docs/reliability.md``).
"""

from __future__ import annotations

import json
import os
import re
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from longcomp_bench import resources
from longcomp_bench.errors import ManifestError, ShadowedSplitWarning
from longcomp_bench.io.atomic import atomic_write_text
from longcomp_bench.splits.config import check_setting

REGISTRY_FILE: Final = "registry.json"
REGISTRY_FORMAT: Final = "longcomp-split-registry/1"
_DATASET_NAME: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class RegistryEntry:
    """One registered manifest. Paths are POSIX, relative to the splits folder."""

    dataset: str
    setting: str
    version: str
    manifest: str
    card: str
    sha256: str
    content_sha256: str


def normalize_version(version: int | str) -> str:
    """``"3"`` for ``3``, ``"3"``, ``"v3"``; ``ManifestError`` for anything but a positive integer."""
    text = str(version).strip()
    text = text[1:] if text[:1] in ("v", "V") else text
    if not text.isdigit() or int(text) < 1:
        raise ManifestError(f"split version must be a positive integer such as 1, got {version!r}")
    return str(int(text))


def check_dataset_name(dataset: str) -> str:
    """``dataset`` when it is a valid dataset name, else ``ManifestError`` saying which characters are allowed."""
    if not _DATASET_NAME.match(dataset):
        raise ManifestError(
            f"dataset name {dataset!r} must start with a letter or digit and use only letters, digits, '.', '_', '-'"
        )
    return dataset


def relative_paths(dataset: str, setting: str, version: int | str) -> tuple[str, str]:
    """POSIX paths of the manifest and the card, relative to the splits folder."""
    base = f"{check_dataset_name(dataset)}/v{normalize_version(version)}/{check_setting(setting)}"
    return f"{base}.parquet", f"{base}.card.json"


def read_registry(splits_dir: str | os.PathLike[str]) -> list[RegistryEntry]:
    """All entries of ``splits_dir/registry.json`` (none when the file is absent), sorted."""
    path = Path(splits_dir) / REGISTRY_FILE
    if not path.is_file():
        return []
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"split registry {path} is not valid JSON: {exc}") from exc
    if (
        not isinstance(raw, dict)
        or raw.get("format") != REGISTRY_FORMAT
        or not isinstance(raw.get("entries"), list)
    ):
        raise ManifestError(f"{path} is not a split registry (expected format {REGISTRY_FORMAT!r})")
    try:
        entries = [RegistryEntry(**e) for e in raw["entries"]]
    except TypeError as exc:
        raise ManifestError(f"split registry {path} has a malformed entry: {exc}") from exc
    return sorted(entries, key=_sort_key)


def _sort_key(e: RegistryEntry) -> tuple[str, str, int]:
    return (e.dataset, e.setting, int(e.version))


def _write_registry(splits_dir: Path, entries: list[RegistryEntry]) -> None:
    doc: dict[str, Any] = {
        "format": REGISTRY_FORMAT,
        "entries": [asdict(e) for e in sorted(entries, key=_sort_key)],
    }
    atomic_write_text(splits_dir / REGISTRY_FILE, json.dumps(doc, indent=2, sort_keys=True) + "\n")


def lookup(
    splits_dir: str | os.PathLike[str], dataset: str, setting: str, version: int | str | None = None
) -> RegistryEntry | None:
    """The entry of (dataset, setting, version), the latest version when ``version`` is None."""
    wanted = None if version is None else normalize_version(version)
    hits = [e for e in read_registry(splits_dir) if e.dataset == dataset and e.setting == setting]
    if wanted is not None:
        hits = [e for e in hits if e.version == wanted]
    return max(hits, key=_sort_key) if hits else None


def versions(splits_dir: str | os.PathLike[str], dataset: str) -> list[str]:
    """Registered versions of ``dataset`` (any setting), ascending."""
    found = {e.version for e in read_registry(splits_dir) if e.dataset == dataset}
    return sorted(found, key=int)


def register(splits_dir: str | os.PathLike[str], entry: RegistryEntry) -> bool:
    """Add ``entry`` to the registry.

    Returns:
        True when added, False when an identical entry was already registered.

    Raises:
        ManifestError: the (dataset, setting, version) is registered with other content.
    """
    splits_dir = Path(splits_dir)
    entries = read_registry(splits_dir)
    for e in entries:
        if (e.dataset, e.setting, e.version) == (entry.dataset, entry.setting, entry.version):
            if e.sha256 == entry.sha256 and e == entry:
                return False
            raise ManifestError(
                f"{entry.dataset} {entry.setting} version {entry.version} is already registered in "
                f"{splits_dir / REGISTRY_FILE} with other content (sha256 {e.sha256}, new {entry.sha256}); "
                "a registered split is never overwritten: build it under a new version"
            )
    _write_registry(splits_dir, [*entries, entry])
    return True


# ------------------------------------------------------------------------------------------------
# Shadowing the shipped frozen splits


def is_shipped_dir(splits_dir: str | os.PathLike[str]) -> bool:
    """Whether ``splits_dir`` is the folder of frozen manifests shipped with the package."""
    try:
        return Path(splits_dir).resolve() == resources.splits_dir().resolve()
    except OSError:
        return False


def shipped_entry(dataset: str, setting: str, version: int | str) -> RegistryEntry | None:
    """The shipped registry's entry of (dataset, setting, version); None when it ships none."""
    try:
        wanted = normalize_version(version)
    except ManifestError:
        return None
    return lookup(resources.splits_dir(), dataset, setting, wanted)


def shadow_record(
    dataset: str, setting: str, version: int | str | None, manifest_sha256: str, source: str
) -> dict[str, str] | None:
    """How a split named (dataset, setting, version) with ``manifest_sha256`` shadows a shipped one.

    Returns:
        ``{"dataset", "setting", "version", "manifest_sha256", "shipped_sha256", "source"}`` when
        the package ships that name with another manifest; None when it ships no such split or
        the very same manifest.
    """
    if version in (None, ""):
        return None
    shipped = shipped_entry(dataset, setting, str(version))
    if shipped is None or shipped.sha256 == manifest_sha256:
        return None
    return {
        "dataset": dataset,
        "setting": setting,
        "version": shipped.version,
        "manifest_sha256": manifest_sha256,
        "shipped_sha256": shipped.sha256,
        "source": source,
    }


def shadow_description(record: dict[str, str]) -> str:
    """One sentence naming where a shadowing split lives and what it holds."""
    return (
        f"{record['source']} holds {record['dataset']} {record['setting']} v{record['version']} with manifest "
        f"sha256 {record['manifest_sha256'][:16]}..., but the package ships that split with sha256 "
        f"{record['shipped_sha256'][:16]}...: it would pose as the frozen benchmark"
    )


def check_shadowing(record: dict[str, str] | None, *, allow_shadowing: bool, declared: bool = False) -> None:
    """Refuse a shadowing split, or (allowed or declared by its builder) warn loudly.

    Args:
        record: ``shadow_record``'s answer (None: nothing to check).
        allow_shadowing: the caller's explicit consent.
        declared: the split's builder consented (``make-splits --allow-shadowing``, recorded in its card).

    Raises:
        ManifestError: a shadowing split without consent.
    """
    if record is None:
        return
    if not (allow_shadowing or declared):
        raise ManifestError(
            f"{shadow_description(record)}. Use another dataset name or version for your own splits "
            "(make-splits --dataset/--version), remove the folder from LONGCOMP_SPLITS, or pass "
            "allow_shadowing=True (--allow-shadowing) to use it anyway: results and leaderboard entries then "
            "record it, and `leaderboard validate` refuses them"
        )
    warnings.warn(
        f"SHADOWED SPLIT: {shadow_description(record)}; results made with it are recorded as such and are "
        "not results on the frozen benchmark",
        ShadowedSplitWarning,
        stacklevel=3,
    )
