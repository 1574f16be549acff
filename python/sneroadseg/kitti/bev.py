"""Perspective images to the benchmark's 400 x 800 bird's-eye view (BEV).

Each BEV cell (0.05 m, X in [-10, 10) m, Z in [6, 46) m, row 0 far) copies
the image pixel its centre projects to through ``Calibration.road_to_image``;
cells outside the image are 0, so a ground truth in BEV has them invalid.
The projection is done once per (calibration, image size) and cached; the
copies are C++ gathers.

>>> import numpy as np
>>> from sneroadseg.kitti import Calibration
>>> P2 = np.array([[700., 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
>>> road = np.array([[1., 0, 0, 0], [0, 1, 0, -1.6], [0, 0, 1, 0]])
>>> calib = Calibration(P2=P2, R0_rect=np.eye(3), Tr_cam_to_road=road)
>>> img = np.full((375, 1242), 7, np.uint8)
>>> bev = to_bev(img, calib)
>>> bev.shape, int(bev[799, 200]), int(bev[0, 0])    # near centre seen, far left corner too
((800, 400), 7, 7)
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .. import _core
from ..calib import MAX_CONDITION, Calibration
from .constants import BEV_HEIGHT, BEV_WIDTH

__all__ = ["BEV_HEIGHT", "BEV_WIDTH", "BevLookup", "bev_lookup", "to_bev"]


@dataclass(frozen=True)
class BevLookup:
    """Which image pixel each BEV cell copies: ``index`` (800 x 400 int64, flat
    ``row * width + col``, -1 = no pixel) for images of ``image_size = (W, H)``."""

    index: np.ndarray
    image_size: tuple[int, int]

    @property
    def valid(self) -> np.ndarray:
        """Cells that see an image pixel."""
        return self.index >= 0


@lru_cache(maxsize=64)
def _cached_lookup(tr33_bytes: bytes, width: int, height: int, num_threads: int) -> BevLookup:
    tr33 = np.frombuffer(tr33_bytes, dtype=np.float64).reshape(3, 3)
    index = _core.kitti_bev_lookup(tr33, width, height, num_threads)
    index.setflags(write=False)  # shared by every caller of the cache
    return BevLookup(index, (width, height))


def bev_lookup(calib: Calibration | np.ndarray, image_size: tuple[int, int],
               *, num_threads: int = 0) -> BevLookup:
    """The BEV lookup of a calibration (or a 3x3 ``road_to_image``) for images of ``(W, H)``.

    >>> import numpy as np
    >>> lk = bev_lookup(np.array([[700., 600, 0], [0, 180, 1120], [0, 1, 0]]), (1242, 375))
    >>> lk.index.shape, bool(lk.valid[799, 200])
    ((800, 400), True)
    """
    tr33 = calib.road_to_image if isinstance(calib, Calibration) else np.asarray(calib, np.float64)
    if tr33.shape != (3, 3):
        raise ValueError(f"calib must be a Calibration or a 3x3 road_to_image, got shape {tr33.shape}")
    if not np.all(np.isfinite(tr33)):
        raise ValueError("road_to_image has non-finite entries")
    if not np.linalg.cond(tr33) <= MAX_CONDITION:  # it would map the whole road plane to a line or a point
        raise ValueError("road_to_image is singular: it does not map the road plane onto the image")
    from .._checks import check_threads

    num_threads = check_threads(num_threads)
    if len(image_size) != 2:
        raise ValueError(f"image_size must be (width, height), got {image_size!r}")
    width, height = (int(s) for s in image_size)
    if width < 1 or height < 1:
        raise ValueError(f"image_size must be positive, got {image_size!r}")
    # num_threads is part of the key only for simplicity: the result does not depend on it.
    return _cached_lookup(np.ascontiguousarray(tr33, np.float64).tobytes(), width, height,
                          int(num_threads))


def to_bev(image: np.ndarray, calib_or_lookup: Calibration | BevLookup | np.ndarray,
           *, num_threads: int = 0) -> np.ndarray:
    """``image`` (H x W grey / H x W x C; uint8, bool or float32) in BEV: 800 x 400 (x C), same dtype.

    Pass a :class:`Calibration` (or 3x3 ``road_to_image``) or a :class:`BevLookup`
    made for this image size. A singular ``road_to_image`` (it would map the
    whole grid to one line of pixels) is a ``ValueError``.
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise ValueError(f"image must be H x W or H x W x C, got shape {img.shape}")
    size = (img.shape[1], img.shape[0])
    if isinstance(calib_or_lookup, BevLookup):
        lookup = calib_or_lookup
        if lookup.image_size != size:
            raise ValueError(f"lookup was made for images of {lookup.image_size[0]} x "
                             f"{lookup.image_size[1]}, image is {size[0]} x {size[1]}")
    else:
        lookup = bev_lookup(calib_or_lookup, size, num_threads=num_threads)
    return _core.kitti_bev_gather(img, lookup.index, num_threads)
