"""KITTI road ground truth and 8-bit confidence maps.

Ground truth PNGs use four colours: magenta road, red not road, black outside
the evaluation area, blue road excluded from evaluation. The benchmark reads
them channel-wise (valid = R > 0, road = B > 0); we do the same but first
insist on the four colours, because anything else (a resized or JPEG'd file,
a class-index mask) would be read silently as garbage.

>>> import numpy as np
>>> road = np.array([[True, False], [True, False]])
>>> valid = np.array([[True, True], [False, False]])
>>> rgb = encode_gt(road, valid)
>>> rgb[0].tolist()
[[255, 0, 255], [255, 0, 0]]
>>> r, v = decode_gt(rgb)
>>> bool((r & v == road & valid).all()), bool((v == valid).all())
(True, True)
"""
from __future__ import annotations

import os

import numpy as np

from ..io import read_gray8, read_rgb, write_png

PathLike = str | os.PathLike

ROAD = (255, 0, 255)
NOT_ROAD = (255, 0, 0)
OUTSIDE = (0, 0, 0)
EXCLUDED = (0, 0, 255)
COLOURS = (ROAD, NOT_ROAD, OUTSIDE, EXCLUDED)


def _check_rgb(rgb: np.ndarray, name: str = "rgb") -> np.ndarray:
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must be H x W x 3, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {a.dtype}")
    return a


def decode_gt(rgb: np.ndarray, *, name: str = "rgb", num_threads: int = 0
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(road, valid)`` boolean masks of a ground-truth image (``H x W x 3`` uint8).

    ``valid`` is R > 0 (magenta or red), ``road`` is B > 0 (magenta or blue;
    blue is road outside the evaluation, so it is not valid). Raises
    ``ValueError`` naming the first pixel whose colour is none of the four.
    """
    a = _check_rgb(rgb, name)
    from .._core import kitti_decode_gt

    road, valid, bad = kitti_decode_gt(a, num_threads)
    if bad >= 0:
        raise colour_error(name, a, bad)
    return road, valid


def colour_error(name: str, rgb: np.ndarray, flat_index: int) -> ValueError:
    """The error for a pixel (given by its flat index) that is not a KITTI colour."""
    y, x = divmod(int(flat_index), rgb.shape[1])
    return ValueError(
        f"{name}: pixel (row {y}, col {x}) has colour {tuple(int(c) for c in rgb[y, x])}, "
        "not one of the KITTI ground-truth colours (magenta, red, black, blue)")


def encode_gt(road: np.ndarray, valid: np.ndarray, excluded: np.ndarray | None = None) -> np.ndarray:
    """Ground-truth RGB from masks: valid road magenta, valid non-road red,
    ``excluded`` (road not evaluated) blue, everything else black."""
    road = np.asarray(road, dtype=bool)
    valid = np.asarray(valid, dtype=bool)
    if road.ndim != 2 or road.shape != valid.shape:
        raise ValueError(f"road and valid must be equal H x W masks, got {road.shape} and {valid.shape}")
    out = np.zeros(road.shape + (3,), np.uint8)
    out[valid & road] = ROAD
    out[valid & ~road] = NOT_ROAD
    if excluded is not None:
        excluded = np.asarray(excluded, dtype=bool)
        if excluded.shape != road.shape:
            raise ValueError(f"excluded must have shape {road.shape}, got {excluded.shape}")
        out[excluded & ~valid] = EXCLUDED
    return out


def read_gt(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(road, valid)`` of a ground-truth PNG; errors name the file."""
    return decode_gt(read_rgb(path), name=str(path))


def read_confidence(path: PathLike) -> np.ndarray:
    """An 8-bit confidence PNG as ``H x W`` uint8 (255 = surely road)."""
    return read_gray8(path)


def to_uint8_confidence(prob: np.ndarray, name: str = "prob") -> np.ndarray:
    """uint8 passes through; floats in [0, 1] become ``round(255 p)``."""
    p = np.asarray(prob)
    if p.dtype == np.uint8:
        return p
    if p.dtype == bool or not np.issubdtype(p.dtype, np.floating):
        raise ValueError(f"{name} must be uint8 or float in [0, 1], got {p.dtype}")
    if not np.all(np.isfinite(p)) or p.min(initial=0) < 0 or p.max(initial=0) > 1:
        raise ValueError(f"{name} must be finite and in [0, 1]")
    return np.rint(p.astype(np.float64) * 255.0).astype(np.uint8)


def write_confidence(path: PathLike, prob: np.ndarray) -> None:
    """Write an ``H x W`` confidence map as an 8-bit grey PNG, atomically."""
    p = np.asarray(prob)
    if p.ndim != 2:
        raise ValueError(f"prob must be H x W, got shape {p.shape}")
    write_png(path, to_uint8_confidence(p))
