"""Shared fixtures: where the real data lies, and how to skip without it.

Real frames live in ``../shared/data`` beside the checkout (override with
SNEROADSEG_SHARED). A user's clone may not have them: tests that need them
skip there, with the reason. Under CI=true a missing folder is a failure.
The factories the tests import are in the ``helpers`` package (tests/helpers).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from helpers import DATA, require_data, worker_threads


def pytest_configure(config: pytest.Config) -> None:
    # torch starts one thread per CPU in every process; under pytest-xdist each worker takes its share.
    import torch

    torch.set_num_threads(min(torch.get_num_threads(), worker_threads()))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; skips (fails under CI=true) when it is absent."""
    return require_data(DATA)


@pytest.fixture(scope="session")
def kitti_root(shared_data: Path) -> Path:
    """The KITTI road root with ``training/`` and ``testing/``."""
    return require_data(shared_data / "kitti_road")


@pytest.fixture(scope="session")
def normal_gt_dir(shared_data: Path) -> Path:
    return require_data(shared_data / "normal_gt")
