"""The fitted context model shipped beside a benchmark's manifests.

A benchmark's ``c_e``/``c_s`` labels come from autoencoders trained in float32; another CPU
rounds that training differently, so refitting from the recipe does not give the same model
(``docs/contexts.md``). The model that labelled a benchmark is therefore part of the benchmark:
``make-splits`` copies it, labelling-only (encoders, scalers, centres, config, schemas), into
``<dataset>/v<version>/context_model/`` and records the sha256 of every file in both settings'
cards. ``load_context_model`` verifies those hashes and loads it, so that any feature table can
be labelled exactly as the benchmark was (``longcomp label FEATURES --model longcomp-synth/v2``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from longcomp_bench.core.hashing import sha256_file
from longcomp_bench.errors import ManifestError
from longcomp_bench.splits.config import CLOSED_WORLD, DEFAULT_DATASET, SETTINGS

if TYPE_CHECKING:
    from longcomp_bench.contexts.model import ContextModel

CONTEXT_MODEL_DIR: Final = "context_model"
CONTEXT_MODEL_FORMAT: Final = "longcomp-context-model/1"


def folder_digest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """``{"sha256": combined, "files": {relative POSIX path: sha256}, "bytes": total}`` of ``folder``.

    The combined hash covers every file's relative path and content hash, in sorted order.
    """
    root = Path(folder)
    files = {p.relative_to(root).as_posix(): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}
    combined = hashlib.sha256()
    for name, digest in sorted(files.items()):
        combined.update(f"{name}\0{digest}\n".encode())
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    return {"sha256": combined.hexdigest(), "files": files, "bytes": total}


def ship_context_model(model: ContextModel, version_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Write ``model`` labelling-only into ``version_dir/context_model`` and describe it for the card.

    The folder is written to a temporary sibling and renamed, so it is never half-written. An
    existing folder is kept when it holds the same model and refused otherwise (a shipped
    benchmark is never overwritten).

    Returns:
        The card entry: format, folder (relative to the version folder), combined and per-file
        sha256, size in bytes, and the environment that fitted the model.
    """
    target = Path(version_dir) / CONTEXT_MODEL_DIR
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{CONTEXT_MODEL_DIR}.", dir=target.parent))
    try:
        model.save(staging, include_decoder=False)
        digest = folder_digest(staging)
        if target.exists():
            if folder_digest(target)["sha256"] != digest["sha256"]:
                raise ManifestError(
                    f"{target} already holds another context model; a shipped benchmark is never "
                    "overwritten: build it under a new version"
                )
        else:
            os.replace(staging, target)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return {
        "format": CONTEXT_MODEL_FORMAT,
        "folder": CONTEXT_MODEL_DIR,
        **digest,
        "environment": model.environment,
    }


def context_model_entry(card: dict[str, Any], card_path: Path) -> dict[str, Any]:
    """The card's ``context_model`` entry; ``ManifestError`` naming the card when it has none."""
    entry = card.get("context_model")
    if not isinstance(entry, dict):
        raise ManifestError(
            f"{card_path} records no shipped context model: {card.get('dataset')} v{card.get('version')} was "
            "frozen before context models were shipped with benchmarks (see docs/regenerating_splits.md); "
            "its labels can be read from the manifests but not recomputed for new features"
        )
    return entry


def verify_context_model(folder: Path, entry: dict[str, Any]) -> None:
    """Check every file of ``folder`` against the card entry's hashes; ``ManifestError`` naming the first."""
    if not folder.is_dir():
        raise ManifestError(f"the shipped context model {folder} is missing")
    found = folder_digest(folder)["files"]
    expected: dict[str, str] = entry["files"]
    for name in sorted(set(expected) | set(found)):
        if name not in found:
            raise ManifestError(f"the shipped context model {folder} lacks {name}, which its card lists")
        if name not in expected:
            raise ManifestError(
                f"the shipped context model {folder} holds {name}, which its card does not list"
            )
        if found[name] != expected[name]:
            raise ManifestError(
                f"{folder / name} has sha256 {found[name]}, but its card records {expected[name]}: the shipped "
                "context model was modified"
            )


def load_context_model(
    dataset: str = DEFAULT_DATASET,
    version: int | str | None = None,
    splits_dir: str | os.PathLike[str] | None = None,
    setting: str = CLOSED_WORLD,
) -> ContextModel:
    """The context model that labelled a benchmark, verified against its card.

    Args:
        dataset: dataset name of the benchmark.
        version: its version; None = the latest.
        splits_dir: where to look (as ``load_split``).
        setting: whose card to read; both settings of a version share one model.

    Raises:
        ManifestError: the benchmark is unknown, ships no model, or a file's hash does not match.
    """
    from longcomp_bench.contexts.model import ContextModel
    from longcomp_bench.splits.api import load_setting

    if setting not in SETTINGS:
        raise ManifestError(f"setting must be one of {SETTINGS}, got {setting!r}")
    _, card, manifest_path = load_setting(setting, dataset, version, splits_dir)
    card_path = manifest_path.with_name(f"{setting}.card.json")
    entry = context_model_entry(card, card_path)
    folder = manifest_path.parent / entry["folder"]
    verify_context_model(folder, entry)
    return ContextModel.load(folder)


def parse_model_reference(text: str) -> tuple[str, str | None] | None:
    """The (dataset, version) a split reference names, or None when it is a folder.

    ``("longcomp-synth", "2")`` for ``longcomp-synth/v2`` or ``longcomp-synth/2``; ``("longcomp-synth",
    None)`` for ``longcomp-synth``; None when ``text`` is an existing folder.
    """
    if Path(text).is_dir():
        return None
    dataset, _, version = text.partition("/")
    return dataset, (version or None)
