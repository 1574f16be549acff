"""Depth from a rectified stereo pair: OpenCV's semi-global matching (``StereoSGBM``).

The left image is camera 2 (the frame every other map refers to), the right
one camera 3; ``fx`` and the baseline come from ``P2``/``P3`` of the calib
file (:attr:`sneroadseg.calib.Calibration.baseline`). The pipeline:

1. both images to 8-bit grey;
2. the left disparity by ``StereoSGBM`` (:class:`StereoParams`: defaults
   for KITTI-like rigs), and the right disparity by the same matcher on the
   mirrored pair (``flip(right)`` against ``flip(left)``, then mirrored
   back: in mirrored images the right view becomes a left view);
3. a left-right consistency check: a left pixel ``x`` with disparity ``d``
   keeps it only if the right disparity at ``round(x - d)`` is within
   ``lr_tolerance`` pixels of ``d`` (occlusions and mismatches fail it),
   and a texture check (flat regions have no reliable match);
4. ``z = fx * B / d`` (:func:`sneroadseg.depth.disparity_to_depth`);
   every pixel without a consistent disparity gets depth 0.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> right = (rng.random((64, 160)) * 255).astype(np.uint8)     # a textured plane ...
>>> left = np.roll(right, 8, axis=1)                           # ... 8 px of disparity
>>> d = stereo_disparity(left, right, StereoParams(num_disparities=16, block_size=5))
>>> float(np.median(d[:, 40:]))
8.0
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from ..calib import Calibration
from .disparity import disparity_to_depth


@dataclass(frozen=True)
class StereoParams:
    """Semi-global matching settings; the defaults suit KITTI-like rigs (1242 px wide, ~0.54 m baseline).

    ``num_disparities`` (a multiple of 16; None: 128 scaled by width / 1242,
    at least 16) bounds the search: 128 px reach down to ``fx B / 128`` =
    3.0 m at KITTI's focal length, nearer than the road at the bottom of a
    KITTI frame (~6 m). The leftmost ``num_disparities`` columns have no
    complete search range and stay invalid. ``block_size`` 5 with the
    smoothness penalties ``P1 = 8 * block_size**2`` and
    ``P2 = 32 * block_size**2`` (OpenCV's advice for one grey channel),
    uniqueness 10 %, speckle filtering of regions under 100 pixels that
    vary by more than 2 px, the 3-way mode (OpenCV's fastest; its result does
    not depend on OpenCV's thread count). ``lr_tolerance``: pixels of
    disagreement the left-right check allows. ``texture_threshold``: a
    left pixel whose 9 x 9 neighbourhood has a mean absolute horizontal
    Sobel response (3 x 3, grey levels) below it is invalid: flat regions
    such as a clear sky match anywhere, consistently in both directions, so
    the left-right check alone keeps them (2 drops a flat sky with sensor
    noise and keeps textured surfaces).
    """

    num_disparities: int | None = None
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    lr_tolerance: float = 1.0
    texture_threshold: float = 2.0

    def __post_init__(self) -> None:
        n = self.num_disparities
        if n is not None and (int(n) != n or n < 16 or n % 16):
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {n!r}")
        if int(self.block_size) != self.block_size or self.block_size < 1 or self.block_size % 2 == 0 \
                or self.block_size > 11:
            raise ValueError(f"block_size must be odd and 1..11, got {self.block_size!r}")
        for name in ("uniqueness_ratio", "speckle_window_size", "speckle_range", "pre_filter_cap"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if not 1 <= self.pre_filter_cap <= 63:
            raise ValueError(f"pre_filter_cap must be 1..63, got {self.pre_filter_cap!r}")
        for name in ("lr_tolerance", "texture_threshold"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    def disparities_for(self, width: int) -> int:
        """``num_disparities``, or 128 scaled to ``width`` (a multiple of 16, at least 16)."""
        if self.num_disparities is not None:
            return int(self.num_disparities)
        return max(16, int(round(128 * width / 1242 / 16)) * 16)

    def matcher(self, width: int):
        n, b = self.disparities_for(width), int(self.block_size)
        return cv2.StereoSGBM.create(minDisparity=0, numDisparities=n, blockSize=b, P1=8 * b * b, P2=32 * b * b,
                                     disp12MaxDiff=-1, preFilterCap=int(self.pre_filter_cap),
                                     uniquenessRatio=int(self.uniqueness_ratio),
                                     speckleWindowSize=int(self.speckle_window_size),
                                     speckleRange=int(self.speckle_range), mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def _grey(image: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 (an 8-bit image), got {a.dtype}")
    if a.ndim == 2:
        return np.ascontiguousarray(a)
    if a.ndim == 3 and a.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"{name} must be H x W or H x W x 3 (RGB), got shape {a.shape}")


#: Side of the window of the texture measure (see :class:`StereoParams`).
TEXTURE_WINDOW = 9


def texture(grey: np.ndarray) -> np.ndarray:
    """Mean absolute horizontal 3 x 3 Sobel response over a 9 x 9 window (float32; exact integer sums).

    >>> import numpy as np
    >>> float(texture(np.zeros((12, 12), np.uint8)).max())
    0.0
    """
    g = np.asarray(grey)
    gx = np.abs(cv2.Sobel(g, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT_101)).astype(np.int32)
    r = TEXTURE_WINDOW // 2
    pad = np.pad(gx, r, mode="reflect")
    s = np.zeros((pad.shape[0] + 1, pad.shape[1] + 1), np.int64)
    s[1:, 1:] = pad.cumsum(0).cumsum(1)
    n = TEXTURE_WINDOW
    box = s[n:, n:] - s[:-n, n:] - s[n:, :-n] + s[:-n, :-n]
    return (box / np.float64(n * n)).astype(np.float32)


def lr_check(left: np.ndarray, right: np.ndarray, tolerance: float = 1.0) -> np.ndarray:
    """Where the left disparity agrees with the right one (both float, pixels; <= 0 = none).

    Left pixel ``(y, x)`` with disparity ``d > 0`` passes when ``xr = round(x - d)``
    is inside the image, ``right[y, xr] > 0`` and ``|d - right[y, xr]| <= tolerance``.

    >>> import numpy as np
    >>> left = np.array([[0.0, 0.0, 2.0, 2.0, 5.0]]); right = np.array([[2.0, 2.0, 0.0, 0.0, 0.0]])
    >>> lr_check(left, right).tolist()
    [[False, False, True, True, False]]
    """
    dl, dr = np.asarray(left, np.float64), np.asarray(right, np.float64)
    if dl.ndim != 2 or dl.shape != dr.shape:
        raise ValueError(f"left and right disparities must be H x W of one shape, got {dl.shape} and {dr.shape}")
    h, w = dl.shape
    x = np.arange(w, dtype=np.float64)[None, :]
    ok = np.isfinite(dl) & (dl > 0)
    xr = np.rint(np.where(ok, x - dl, -1.0))
    ok &= (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], dl.shape)
    back = np.zeros_like(dl)
    back[ok] = dr[rows[ok], xr[ok].astype(np.intp)]
    return ok & (back > 0) & (np.abs(dl - back) <= tolerance)


def stereo_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams | None = None) -> np.ndarray:
    """Left disparity (float32 pixels, 1/16 px steps) of a rectified pair, 0 where no consistent match.

    ``left``, ``right``: ``H x W`` grey or ``H x W x 3`` RGB uint8 images of
    one size; two identical images are refused (``ValueError``: a pair of
    one view has no depth). See the module docstring for the steps.
    """
    params = params or StereoParams()
    if not isinstance(params, StereoParams):
        raise ValueError(f"params must be a StereoParams, got {type(params).__name__}")
    gl, gr = _grey(left, "left"), _grey(right, "right")
    if gl.shape != gr.shape:
        raise ValueError(f"left and right images differ in size: {gl.shape[1]} x {gl.shape[0]} "
                         f"and {gr.shape[1]} x {gr.shape[0]}")
    if np.array_equal(gl, gr):
        raise ValueError("the left and right images are the same image: a pair of one view has zero disparity "
                         "everywhere (no depth); give the left (camera 2) and right (camera 3) images")
    h, w = gl.shape
    n = params.disparities_for(w)
    if w <= n or h < params.block_size:
        raise ValueError(f"images of {w} x {h} are too small for {n} disparities and block size "
                         f"{params.block_size} (need a width above {n})")
    sgbm = params.matcher(w)
    dl = sgbm.compute(gl, gr).astype(np.float32) / np.float32(16)
    dr = sgbm.compute(np.ascontiguousarray(gr[:, ::-1]), np.ascontiguousarray(gl[:, ::-1]))
    dr = dr[:, ::-1].astype(np.float32) / np.float32(16)
    ok = lr_check(dl, dr, params.lr_tolerance)
    if params.texture_threshold > 0:
        ok &= texture(gl) >= np.float32(params.texture_threshold)
    return np.where(ok, dl, np.float32(0)).astype(np.float32)


def depth_from_stereo(left: np.ndarray, right: np.ndarray,
                      calib: Calibration | str | os.PathLike, params: StereoParams | None = None) -> np.ndarray:
    """Depth (float32 metres, 0 = none) of the left image from a rectified pair and its ``P2``/``P3``.

    ``calib``: a :class:`~sneroadseg.calib.Calibration` or a calib file path.
    """
    fx, baseline = Calibration.of(calib).baseline
    return disparity_to_depth(stereo_disparity(left, right, params), fx, baseline)


def depth_from_stereo_files(left: str | os.PathLike, right: str | os.PathLike, calib: str | os.PathLike,
                            params: StereoParams | None = None) -> np.ndarray:
    """:func:`depth_from_stereo` of two PNG files (8-bit RGB or grey) and a calib file."""
    from ..io import read_rgb

    cal = Calibration.from_file(calib)
    _ = cal.baseline                          # a missing P3 is an error before any decoding
    l_img, r_img = read_rgb(left), read_rgb(right)
    if l_img.shape != r_img.shape:
        raise ValueError(f"{right}: {r_img.shape[1]} x {r_img.shape[0]} pixels, but the left image {left} "
                         f"is {l_img.shape[1]} x {l_img.shape[0]}")
    if np.array_equal(l_img, r_img):
        raise ValueError(f"{right}: the same image as the left one {left} (zero disparity everywhere, so no "
                         "depth): give the right camera's image (image_3)")
    return depth_from_stereo(l_img, r_img, cal, params)


__all__ = ["StereoParams", "stereo_disparity", "lr_check", "texture", "TEXTURE_WINDOW", "depth_from_stereo", "depth_from_stereo_files"]
