"""Write a rendered scene set in the KITTI road layout.

    <out>/<split>/image_2/<cat>_<id>.png          8-bit RGB
    <out>/<split>/image_3/<cat>_<id>.png          with stereo=True: the right camera's image
    <out>/<split>/depth_u16/<cat>_<id>.png        measured depth, mm (0 = none)
    <out>/<split>/gt_image_2/<cat>_road_<id>.png  magenta road, red everything else
    <out>/<split>/calib/<cat>_<id>.txt            P2, P3, R0_rect, Tr_cam_to_road (+ Tr_velo_to_cam)
    <out>/<split>/normal_gt/<cat>_<id>.npy        exact normals, H x W x 3 float32
    <out>/<split>/meta/<cat>_<id>.json            the scene's description
    <out>/<split>/velodyne/<cat>_<id>.bin         with lidar=True: N x 4 float32 scan
    <out>/<split>/scenes.json                     config and every frame's meta

``cat`` follows KITTI's meaning: ``um`` marked two-lane roads, ``umm`` marked
multi-lane roads, ``uu`` unmarked roads; ``id`` is the frame's index in the
set (unique over all categories). Frame ``i`` is rendered from the seed
``(seed, i)`` and its noise from ``(seed, i, 1)``, so its files depend only
on (seed, i, config), whatever the number of workers.

>>> import tempfile
>>> out = tempfile.mkdtemp()
>>> names = write_dataset(out, 2, seed=0, config=SceneConfig(size=(104, 32)), progress=False)
>>> len(names)
2
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .._checks import MAX_THREADS
from .._lock import lock_folder
from ..calib import Calibration
from ..io import DEPTH_U16_SCALE, TEMP_MARK, atomic_path, current_umask, disk_full_error, write_depth_u16, write_png
from ..progress import progress_bar
from .noise import apply_depth_noise
from .render import render, render_right
from .scene import SceneConfig, sample_scene

#: depth_u16 cannot hold more than 65.535 m; farther surfaces are written as "no depth".
U16_MAX_DEPTH = 65535 / DEPTH_U16_SCALE

#: Most frames one set may hold (the job list is built up front; a million KITTI-size frames is ~2 TB).
MAX_FRAMES = 1_000_000

SUBDIRS = ("image_2", "depth_u16", "gt_image_2", "calib", "normal_gt", "meta")


def _json(obj) -> str:
    def plain(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")
    return json.dumps(obj, sort_keys=True, indent=1, default=plain) + "\n"


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)


def _write_npy(path: Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array)


def encode_gt(road: np.ndarray, valid: np.ndarray) -> np.ndarray:
    from ..kitti.groundtruth import encode_gt as kitti_encode
    return kitti_encode(road, valid)


def write_frame(split_dir: Path, index: int, seed: int, config: SceneConfig, lidar: bool = False,
                stereo: bool = False) -> dict:
    """Render and write frame ``index`` of the set; returns its meta (with ``name``)."""
    scene = sample_scene((seed, index), config)
    frame = render(scene)
    name = f"{scene.category}_{index:06d}"
    calib = dict(frame.calib)
    points = None
    if lidar or config.depth_noise == "lidar":
        from .lidar import simulate_scan

        lidar_rng = np.random.default_rng(np.random.SeedSequence((seed, index, 2)))
        points, tr_velo_to_cam = simulate_scan(scene, lidar_rng, range_noise=config.lidar_range_noise)
        calib["Tr_velo_to_cam"] = np.asarray(tr_velo_to_cam, np.float64)
    if config.depth_noise == "lidar":
        from .lidar import scan_depth

        assert points is not None  # scanned above: depth_noise "lidar" implies the scan
        measured = scan_depth(points, calib, frame.depth.shape)
    else:
        noise_rng = np.random.default_rng(np.random.SeedSequence((seed, index, 1)))
        measured = apply_depth_noise(frame.depth, config.depth_noise, noise_rng, coeff=config.noise_coeff,
                                     hole_fraction=config.hole_fraction, max_range=config.max_range)
    measured[measured > U16_MAX_DEPTH] = 0.0
    write_png(split_dir / "image_2" / f"{name}.png", frame.rgb)
    if stereo:
        write_png(split_dir / "image_3" / f"{name}.png", render_right(scene))
    write_depth_u16(split_dir / "depth_u16" / f"{name}.png", measured)
    # Every pixel is evaluated: freespace is road, the rest (sky included) is not.
    gt = encode_gt(frame.freespace, np.ones_like(frame.freespace))
    write_png(split_dir / "gt_image_2" / f"{scene.category}_road_{index:06d}.png", gt)
    if lidar:
        with atomic_path(split_dir / "velodyne" / f"{name}.bin") as tmp:
            np.asarray(points, "<f4").tofile(tmp)
    Calibration.from_entries(calib).write(split_dir / "calib" / f"{name}.txt")
    _write_npy(split_dir / "normal_gt" / f"{name}.npy", frame.normals)
    meta = dict(frame.meta, name=name, index=index, seed=[seed, index])
    _write_text(split_dir / "meta" / f"{name}.json", _json(meta))
    return meta


def _work(args):
    return write_frame(*args)


def write_dataset(out_dir: str | os.PathLike, count: int, seed: int, config: SceneConfig | None = None, *,
                  split: str = "training", lidar: bool = False, stereo: bool = False, progress: bool = True,
                  workers: int = 1, overwrite: bool = False) -> list[str]:
    """Render ``count`` scenes into ``out_dir/split`` (see the module docstring); returns the frame names.

    ``workers > 1`` renders in that many processes; the files are the same.
    ``stereo`` also renders the right camera (``image_3``, baseline
    :data:`sneroadseg.synth.render.STEREO_BASELINE`, as ``P3`` says).

    The set is written into a hidden sibling folder and renamed to
    ``out_dir/split`` only when complete, so a reader never sees a partial
    or mixed set (a run cut short leaves the previous state). An existing
    ``out_dir/split`` is refused unless it is empty, or it is a previous set
    (it has ``scenes.json``) and ``overwrite`` is given: then it is replaced
    as a whole, so no stale frame of a larger set survives. The run holds
    the lock of ``out_dir`` (:func:`sneroadseg._lock.lock_folder`, the one
    ``train`` takes): a second writer into the same root is refused with a
    ``ValueError`` while the first one runs.
    """
    config = config or SceneConfig()
    if not isinstance(config, SceneConfig):
        raise ValueError(f"config must be a SceneConfig, got {type(config).__name__}")
    if int(count) != count or count < 0 or count > MAX_FRAMES:
        raise ValueError(f"count must be an integer from 0 to {MAX_FRAMES}, got {count!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if int(workers) != workers or not 1 <= workers <= MAX_THREADS:
        raise ValueError(f"workers must be an integer from 1 to {MAX_THREADS}, got {workers!r}")
    if workers > 1:  # a worker of a script without a main guard: it ends, its parent says why
        from .._processes import exit_if_starting_worker

        exit_if_starting_worker()
    if not split or "/" in split or split in (".", ".."):
        raise ValueError(f"split must be a plain folder name, got {split!r}")
    final_dir = Path(out_dir) / split
    if final_dir.exists() and not final_dir.is_dir():
        raise ValueError(f"{final_dir}: exists and is not a folder")
    # One writer per root (the lock train takes too): a second run would delete the first one's
    # hidden set as stale, and the two renames would leave a mix of both.
    with lock_folder(final_dir.parent, "synth"):
        return _write_locked(final_dir, count, seed, config, lidar, stereo, progress, workers, overwrite)


def _write_locked(final_dir: Path, count: int, seed: int, config: SceneConfig, lidar: bool, stereo: bool,
                  progress: bool, workers: int, overwrite: bool) -> list[str]:
    split = final_dir.name
    if final_dir.is_dir() and any(final_dir.iterdir()):
        if not (final_dir / "scenes.json").is_file():
            raise ValueError(f"{final_dir}: the folder is not empty and is not a synth set "
                             "(no scenes.json); choose another --out or --split")
        if not overwrite:
            raise ValueError(f"{final_dir}: already holds a scene set; pass --overwrite to replace it")
    remove_stale_sets(final_dir.parent, split)
    try:
        split_dir = Path(tempfile.mkdtemp(prefix=f".{split}{TEMP_MARK}.", dir=final_dir.parent))
    except OSError as exc:
        raise disk_full_error(exc, final_dir) from None
    try:
        os.chmod(split_dir, 0o777 & ~current_umask())  # mkdtemp makes 0700; the set gets the usual mode
        metas = _render_all(split_dir, count, seed, config, lidar, progress, workers, stereo)
        summary = {"config": asdict(config), "seed": int(seed), "count": int(count), "frames": metas}
        _write_text(split_dir / "scenes.json", _json(summary))
        _move_into_place(split_dir, final_dir)
    except BaseException as exc:
        shutil.rmtree(split_dir, ignore_errors=True)
        if isinstance(exc, OSError):
            raise disk_full_error(exc, final_dir) from None  # name the set, not the hidden folder
        raise
    return [m["name"] for m in metas]


def remove_stale_sets(parent: Path, split: str) -> None:
    """Delete the hidden folders that an interrupted :func:`write_dataset` of ``split`` left."""
    for p in parent.glob(f".{split}{TEMP_MARK}.*"):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)


def _move_into_place(new: Path, final: Path) -> None:
    """Rename ``new`` to ``final``; an existing ``final`` is first moved aside, then deleted."""
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}{TEMP_MARK}.", dir=final.parent))
        os.replace(final, old / final.name)
    os.replace(new, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _render_all(split_dir: Path, count: int, seed: int, config: SceneConfig, lidar: bool, progress: bool,
                workers: int, stereo: bool = False) -> list[dict]:
    for sub in SUBDIRS + (("image_3",) if stereo else ()):
        (split_dir / sub).mkdir(parents=True, exist_ok=True)
    jobs = [(split_dir, i, int(seed), config, lidar, stereo) for i in range(int(count))]
    bar = progress_bar(total=len(jobs), desc="synth", unit="frame", enabled=progress)
    metas = []
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            metas.append(_work(job))
            bar.update()
    else:  # fails fast, one line, when the workers die as they start (a script without a main guard)
        from .._processes import map_in_processes

        for meta in map_in_processes(_work, jobs, int(workers), f"write_dataset(workers={int(workers)})"):
            metas.append(meta)
            bar.update()
    bar.close()
    return metas
