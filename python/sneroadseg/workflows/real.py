"""The real KITTI road frames as a test set: which frames, where their depth comes from, their scores.

Real depth exists for three training frames: uu_000000 and uu_000001
(KITTI's ``depth_u16``) and um_000000 (its Velodyne scan, densified here as
``sneroadseg depth`` does). They are the RGB-D test frames and are never
trained on. Of the other frames (RGB and labels, no depth), every 4th in
name order is held out as the RGB-only test set; the rest may join training
as RGB-only samples.

>>> train, held_out = real_splits(["uu_000000", "a_1", "a_2", "a_3", "a_4", "a_5"])
>>> train, held_out
(['a_2', 'a_3', 'a_4'], ['a_1', 'a_5'])
"""
from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: The real frames with real depth: the RGB-D test set.
RGBD_FRAMES = ("um_000000", "uu_000000", "uu_000001")


def real_splits(names: Sequence[str]) -> tuple[list[str], list[str]]:
    """(training frames, held-out test frames) among ``names`` without the RGB-D test frames:
    every 4th in name order is held out."""
    others = sorted(n for n in names if n not in RGBD_FRAMES)
    return [n for i, n in enumerate(others) if i % 4], [n for i, n in enumerate(others) if i % 4 == 0]


def real_validation_split(trainable: Sequence[str]) -> tuple[list[str], list[str]]:
    """(training frames, model-selection frames) among the trainable real frames of
    :func:`real_splits`: every 8th in name order picks ``best.pt`` (12 of 93), the rest train.

    >>> real_validation_split([f"a_{i}" for i in range(10)])
    (['a_1', 'a_2', 'a_3', 'a_4', 'a_5', 'a_6', 'a_7', 'a_9'], ['a_0', 'a_8'])
    """
    names = sorted(trainable)
    return [n for i, n in enumerate(names) if i % 8], [n for i, n in enumerate(names) if i % 8 == 0]


def rgbd_test_root(kitti: str | os.PathLike, out: str | os.PathLike, split: str = "training",
                   with_depth: bool = True) -> Path:
    """A KITTI root in ``out`` holding the RGB-D test frames of ``kitti``: links to the real files,
    and the densified Velodyne scan where a frame has a scan but no depth map. With
    ``with_depth=False`` the same frames without their depth (to score them as RGB-only frames).

    ``FileNotFoundError`` when none of the frames has depth or a scan.
    """
    from .. import io as sio
    from ..depth.densify import depth_from_velodyne

    src, root = Path(kitti) / split, Path(out)
    shutil.rmtree(root, ignore_errors=True)
    dst = root / split
    for sub in ("image_2", "calib", "gt_image_2", "depth_u16"):
        (dst / sub).mkdir(parents=True)
    found = 0
    for name in RGBD_FRAMES:
        gt = name.replace("_", "_road_", 1)
        files = [("image_2", f"{name}.png"), ("calib", f"{name}.txt"), ("gt_image_2", f"{gt}.png")]
        depth, scan = src / "depth_u16" / f"{name}.png", src / "velodyne" / f"{name}.bin"
        if not all((src / sub / f).is_file() for sub, f in files) or not (depth.is_file() or scan.is_file()):
            continue
        for sub, f in files:
            os.symlink((src / sub / f).resolve(), dst / sub / f)
        if not with_depth:
            pass
        elif depth.is_file():
            os.symlink(depth.resolve(), dst / "depth_u16" / f"{name}.png")
        else:
            shape = sio.read_rgb(src / "image_2" / f"{name}.png").shape[:2]
            z = depth_from_velodyne(scan, src / "calib" / f"{name}.txt", shape)
            sio.write_depth_u16(dst / "depth_u16" / f"{name}.png", np.where(z <= 65.535, z, 0.0))
        found += 1
    if not found:
        raise FileNotFoundError(f"{src}: none of {', '.join(RGBD_FRAMES)} has a depth map or a Velodyne scan")
    return root


def score_real(model, kitti: str | os.PathLike, work: str | os.PathLike, size: tuple[int, int],
               normals=None, rgbd_without_normals: bool = False, tta: str = "none") -> dict:
    """Per-level metrics of ``model`` on the real RGB-D test frames (normals from their real depth)
    and on the held-out RGB-only frames (zero normals): ``{"rgbd": ..., "rgb": ...}``, each what
    :func:`sneroadseg.workflows.evaluation.evaluate_levels` returns; with ``rgbd_without_normals``
    also ``"rgbd_rgb"``: the RGB-D frames scored with zero normals, as RGB-only frames. ``tta``:
    test-time augmentation (:mod:`sneroadseg.model.tta`)."""
    from ..kitti import KittiRoad
    from .evaluation import evaluate_levels

    _, held_out = real_splits([f.name for f in KittiRoad(kitti)])
    rgbd = evaluate_levels(model, rgbd_test_root(kitti, work), size, normals, tta=tta)
    rgb = evaluate_levels(model, Path(kitti), size, normals, frames=held_out, rgb_only=True, tta=tta)
    out = {"rgbd": rgbd, "rgb": rgb}
    if rgbd_without_normals:
        bare = rgbd_test_root(kitti, Path(work).with_name(Path(work).name + "_rgb"), with_depth=False)
        out["rgbd_rgb"] = evaluate_levels(model, bare, size, normals, rgb_only=True, tta=tta)
    return out


__all__ = ["RGBD_FRAMES", "real_splits", "rgbd_test_root", "score_real"]
