"""Locating the data shipped with the package: frozen split manifests and leaderboard entries."""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def _shipped_dir(name: str) -> Path:
    # A wheel carries the folder inside the package; a source checkout keeps it at the repository root.
    installed = _PACKAGE_DIR / "_data" / name
    if installed.is_dir():
        return installed
    return _PACKAGE_DIR.parent / name


def splits_dir() -> Path:
    """Folder of the frozen split manifests shipped with the package."""
    return _shipped_dir("splits")


def leaderboard_dir() -> Path:
    """Folder of the reference leaderboard entries shipped with the package."""
    return _shipped_dir("leaderboard")
