"""Factories and paths the test modules share (``from helpers import synth_root``).

The fixtures live in conftest.py; everything a test imports lives here:
:mod:`helpers.reliability` (crafted PNGs, a full file system, a tiny data set),
:mod:`helpers.normals_cases` (depth images of known geometry for the normals tests).
"""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("SNEROADSEG_SHARED", REPO.parent / "shared"))
DATA = SHARED / "data"


def worker_threads() -> int:
    """This test process's share of the CPUs: all of them in one pytest process, an equal part
    under pytest-xdist. Tests that pick a thread count use it, so that two workers never run four
    busy threads on two cores (torch's threads spin while they wait, and then cost several times
    their work)."""
    cpus = len(os.sched_getaffinity(0))
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    return max(1, cpus // max(1, workers))


def load_bench(name: str) -> ModuleType:
    """The benchmark script ``bench/<name>.py`` as a module (the bench folder is not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def require_data(path: Path) -> Path:
    """``path`` if it exists; else skip the test naming it (fail under CI=true, where the shared data must be)."""
    if not path.exists():
        msg = f"needs the shared data folder {path} (set SNEROADSEG_SHARED)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + "; under CI=true it must be present")
        pytest.skip(msg)
    return path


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
