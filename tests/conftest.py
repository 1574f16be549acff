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


# --- factories shared by the test modules ---------------------------------------------


def model_inputs(batch: int, height: int, width: int, *, normal_channels: int = 3, seed: int = 0):
    """Seeded network inputs: RGB in [0, 1) and normals in [-1, 1), ``batch x C x height x width``."""
    import torch

    g = torch.Generator().manual_seed(seed)
    return (torch.rand(batch, 3, height, width, generator=g),
            torch.rand(batch, normal_channels, height, width, generator=g) * 2 - 1)


def synth_root(root: Path, count: int, seed: int, size: tuple[int, int], *, lidar: bool = False,
               split: str = "training") -> Path:
    """A synthetic KITTI-layout root of ``count`` rendered frames at ``size`` (W, H); returns ``root``."""
    from sneroadseg.synth import SceneConfig, write_dataset

    write_dataset(root, count, seed, SceneConfig(size=size), split=split, progress=False, lidar=lidar)
    return root


def rgb_only_root(root: Path, count: int, seed: int, size: tuple[int, int]) -> Path:
    """:func:`synth_root` without depth or exact normals: frames with RGB and labels only, as the
    real KITTI frames without depth."""
    import shutil

    synth_root(root, count, seed, size)
    for png in (root / "training" / "depth_u16").glob("*.png"):
        png.unlink()
    shutil.rmtree(root / "training" / "normal_gt")
    return root
