"""Shared fixtures. Real data samples live beside the repository and are never copied into it."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


def shared_path(*parts: str) -> Path:
    """Path inside the real-data samples; skips the calling test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data sample {path} is not available")
    return path


@pytest.fixture
def womd_tfrecord() -> Path:
    return shared_path("womd_raw", "motion_data_one_scenario.tfrecord")


@pytest.fixture
def scenarionet_root() -> Path:
    return shared_path("scenarionet")


@pytest.fixture
def unitraj_root() -> Path:
    return shared_path("unitraj_nuscenes")
