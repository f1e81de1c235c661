"""``verify-splits``: re-check every registered manifest of a splits folder from scratch."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from longcomp_bench.errors import ManifestError
from longcomp_bench.splits.config import SPLITS
from longcomp_bench.splits.invariants import check_manifest_invariants
from longcomp_bench.splits.manifest import content_sha256, read_card, read_manifest
from longcomp_bench.splits.registry import REGISTRY_FILE, RegistryEntry, read_registry
from longcomp_bench.splits.report import split_statistics


@dataclass(frozen=True)
class VerifiedEntry:
    """A manifest that passed every check."""

    dataset: str
    setting: str
    version: str
    path: Path
    agents: int
    invariants: tuple[str, ...]


def verify_entry(root: Path, entry: RegistryEntry) -> VerifiedEntry:
    """Verify one registered manifest of the splits folder ``root``; see ``verify_splits``."""
    name = f"{entry.dataset} {entry.setting} v{entry.version}"
    card = read_card(root / entry.card)
    for key in ("dataset", "setting", "version", "sha256", "content_sha256"):
        if str(card.get(key)) != str(getattr(entry, key)):
            raise ManifestError(
                f"{name}: card {root / entry.card} records {key}={card.get(key)!r}, the registry "
                f"{getattr(entry, key)!r}"
            )
    table = read_manifest(root / entry.manifest, expected_sha256=entry.sha256)
    if content_sha256(table) != entry.content_sha256:
        raise ManifestError(f"{name}: the content hash of {root / entry.manifest} differs from its card")
    invariants = check_manifest_invariants(table, entry.setting)
    missing = sorted(set(card.get("invariants_checked", [])) - set(invariants))
    if missing:
        raise ManifestError(f"{name}: the card lists invariants {missing} that were not re-checked")
    stats = split_statistics(table)
    counts = {s: stats["splits"][s]["agents"] for s in SPLITS} | {"total": stats["agents"]}
    if card.get("counts") != counts:
        raise ManifestError(f"{name}: card counts {card.get('counts')} differ from the manifest's {counts}")
    return VerifiedEntry(
        entry.dataset, entry.setting, entry.version, root / entry.manifest, table.num_rows, invariants
    )


def verify_splits(splits_dir: str | os.PathLike[str]) -> list[VerifiedEntry]:
    """Check every manifest registered in ``splits_dir``.

    For each entry: the card exists and agrees with the registry, the manifest's sha256 and
    content hash match, its schema is right, every invariant of its setting holds, and the card's
    counts are those of the manifest.

    Raises:
        ManifestError: the registry is missing or empty, or an entry fails a file check.
        SplitInvariantError: a manifest violates an invariant.
    """
    root = Path(splits_dir)
    entries = read_registry(root)
    if not entries:
        raise ManifestError(f"{root / REGISTRY_FILE} does not exist or registers no manifest")
    return [verify_entry(root, e) for e in entries]
