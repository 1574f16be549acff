"""Shared fixtures: where the real data lies, and how to skip without it.

Real frames live in ``../shared/data`` beside the checkout (override with
SNEROADSEG_SHARED). A user's clone may not have them: tests that need them
skip there, with the reason. Under CI=true a missing folder is a failure.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SNEROADSEG_SHARED", REPO.parent / "shared"))
DATA = SHARED / "data"


def _require(path: Path) -> Path:
    if not path.exists():
        msg = f"needs the shared data folder {path} (set SNEROADSEG_SHARED)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + "; under CI=true it must be present")
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; skips (fails under CI=true) when it is absent."""
    return _require(DATA)


@pytest.fixture(scope="session")
def kitti_root(shared_data: Path) -> Path:
    """The KITTI road root with ``training/`` and ``testing/``."""
    return _require(shared_data / "kitti_road")


@pytest.fixture(scope="session")
def normal_gt_dir(shared_data: Path) -> Path:
    return _require(shared_data / "normal_gt")
