"""Depth frames with exact ground-truth normals (the 3F2N synthetic dataset).

Folder format (see ``../shared/data/normal_gt/SOURCES.md``): ``depth.bin``
(640 x 480 little-endian float32, background exactly 1.0), ``normal.png``
(16-bit RGB, ``n = 1 - 2 rgb / 65535``), ``params.txt`` (``fx fy u0 v0 ...``
with MATLAB 1-based u0, v0). OpenCV decodes the 16-bit RGB PNGs at full
precision (:func:`read_png_rgb16`).
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

GT_SHAPE = (480, 640)


def read_png_rgb16(path: str | os.PathLike, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A 16-bit RGB, non-interlaced PNG as ``H x W x 3`` uint16 in R, G, B order.

    The header is read and checked first (``shape`` = the required ``(H, W)``,
    else the size limit of :mod:`sneroadseg.io`), then the file is checked
    and decoded as every PNG is (:func:`sneroadseg.io.read_rgb16`).
    """
    from ..io import read_png_header, read_rgb16

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        width, height, depth, colour, interlace = read_png_header(path)
    except struct.error:
        raise ValueError(f"{path}: PNG header (IHDR) is cut short") from None
    if depth != 16 or colour != 2 or interlace != 0:
        raise ValueError(f"{path}: expected a 16-bit RGB non-interlaced PNG "
                         f"(got bit depth {depth}, colour type {colour}, interlace {interlace})")
    if shape is not None and (height, width) != tuple(shape):
        raise ValueError(f"{path}: expected {shape[1]} x {shape[0]} pixels, the header says {width} x {height}")
    return read_rgb16(path)


def read_normal_gt(folder: str | os.PathLike):
    """``(depth, K, normals)`` of one ground-truth folder.

    ``depth``: 480 x 640 float32, 0 where the file holds the background value 1.
    ``K``: ``(fx, fy, u0, v0)`` with zero-based u0, v0.
    ``normals``: 480 x 640 x 3 float32 unit normals, (0, 0, 0) on the background.

    A folder written here (tests/test_normals.py reads the shared real ones):

    >>> import shutil, tempfile
    >>> import cv2
    >>> folder = Path(tempfile.mkdtemp())
    >>> z = np.full(GT_SHAPE, 2.0, "<f4"); z[:, :320] = 1.0        # the left half is background
    >>> z.tofile(folder / "depth.bin")
    >>> rgb = np.full(GT_SHAPE + (3,), 32767, np.uint16); rgb[..., 2] = 65535   # n = (0, 0, -1)
    >>> cv2.imwrite(str(folder / "normal.png"), np.ascontiguousarray(rgb[..., ::-1]))   # OpenCV writes BGR
    True
    >>> _ = (folder / "params.txt").write_text("500 500 320.5 240.5")
    >>> depth, K, n = read_normal_gt(folder)
    >>> depth.shape, n.shape, K
    ((480, 640), (480, 640, 3), (500.0, 500.0, 319.5, 239.5))
    >>> float(depth[0, 0]), float(depth[0, 400]), n[0, 0].tolist(), np.round(n[0, 400], 3).tolist()
    (0.0, 2.0, [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    >>> shutil.rmtree(folder)
    """
    folder = Path(folder)
    for name in ("depth.bin", "normal.png", "params.txt"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: missing")
    raw = np.fromfile(folder / "depth.bin", dtype="<f4")
    if raw.size != GT_SHAPE[0] * GT_SHAPE[1]:
        raise ValueError(f"{folder / 'depth.bin'}: expected {GT_SHAPE[0] * GT_SHAPE[1]} floats, got {raw.size}")
    z = raw.reshape(GT_SHAPE).astype(np.float32)
    background = z == 1.0
    depth = np.where(background, 0.0, z).astype(np.float32)
    params = (folder / "params.txt").read_text().split()
    if len(params) < 4:
        raise ValueError(f"{folder / 'params.txt'}: expected 'fx fy u0 v0 ...'")
    fx, fy, u0, v0 = (float(p) for p in params[:4])
    K = (fx, fy, u0 - 1.0, v0 - 1.0)  # MATLAB 1-based principal point
    rgb = read_png_rgb16(folder / "normal.png", GT_SHAPE)
    if rgb.shape[:2] != GT_SHAPE:
        raise ValueError(f"{folder / 'normal.png'}: expected {GT_SHAPE}, got {rgb.shape[:2]}")
    n = 1.0 - 2.0 * rgb.astype(np.float64) / 65535.0
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[background] = 0.0
    return depth, K, n.astype(np.float32)
