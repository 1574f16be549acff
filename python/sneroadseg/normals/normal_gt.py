"""Depth frames with exact ground-truth normals (the 3F2N synthetic dataset).

Folder format (see ``../shared/data/normal_gt/SOURCES.md``): ``depth.bin``
(640 x 480 little-endian float32, background exactly 1.0), ``normal.png``
(16-bit RGB, ``n = 1 - 2 rgb / 65535``), ``params.txt`` (``fx fy u0 v0 ...``
with MATLAB 1-based u0, v0). Pillow reads 16-bit RGB PNGs only as 8-bit, so
:func:`read_png_rgb16` decodes them with zlib and NumPy.
"""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

GT_SHAPE = (480, 640)


def _unfilter_sequential(line: list[int], prev: list[int], bpp: int, ftype: int) -> list[int]:
    """Average (3) and Paeth (4) filters: each byte depends on the one to its left."""
    cur = [0] * len(line)
    for i, x in enumerate(line):
        left = cur[i - bpp] if i >= bpp else 0
        up = prev[i]
        if ftype == 3:
            pred = (left + up) >> 1
        else:
            ul = prev[i - bpp] if i >= bpp else 0
            p = left + up - ul
            pa, pb, pc = abs(p - left), abs(p - up), abs(p - ul)
            pred = left if (pa <= pb and pa <= pc) else (up if pb <= pc else ul)
        cur[i] = (x + pred) & 0xFF
    return cur


def _unfilter(raw: bytes, height: int, stride: int, bpp: int) -> np.ndarray:
    """Undo PNG's per-row filters (types 0-4), returning height x stride bytes."""
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int64)
    for y in range(height):
        pos = y * (stride + 1)
        ftype = raw[pos]
        line = np.frombuffer(raw, np.uint8, stride, pos + 1).astype(np.int64)
        if ftype == 0:  # None
            cur = line
        elif ftype == 1:  # Sub: a running sum along each byte of the pixel
            cur = np.cumsum(line.reshape(-1, bpp), axis=0).ravel() & 0xFF
        elif ftype == 2:  # Up
            cur = (line + prev) & 0xFF
        elif ftype in (3, 4):
            cur = np.array(_unfilter_sequential(line.tolist(), prev.tolist(), bpp, ftype))
        else:
            raise ValueError(f"unknown PNG filter type {ftype} in row {y}")
        out[y] = cur
        prev = cur
    return out


def read_png_rgb16(path: str | os.PathLike, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A 16-bit RGB, non-interlaced PNG as ``H x W x 3`` uint16 in R, G, B order.

    The header is read and checked first (``shape`` = the required ``(H, W)``,
    else the size limit of :func:`sneroadseg.io.check_png`), then the image
    data's completeness in bounded pieces: decoding only starts on a file of
    known, acceptable size. Pillow cannot read 16-bit RGB (it keeps 8 bits),
    hence the decoder here.
    """
    from ..io import check_png, read_png_header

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
    check_png(path)
    data = Path(path).read_bytes()
    pos, idat, header = 8, [], None
    while pos + 8 <= len(data):
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if ctype == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            break
        pos += 12 + length
    if header is None:
        raise ValueError(f"{path}: PNG without IHDR")
    width, height, depth, colour, _, _, interlace = header
    if depth != 16 or colour != 2 or interlace != 0:
        raise ValueError(f"{path}: expected a 16-bit RGB non-interlaced PNG "
                         f"(got bit depth {depth}, colour type {colour}, interlace {interlace})")
    stride = width * 6
    try:  # at most one byte more than a complete image: a bomb cannot inflate further
        raw = zlib.decompressobj().decompress(b"".join(idat), height * (stride + 1) + 1)
    except zlib.error as exc:
        raise ValueError(f"{path}: corrupt PNG data ({exc})") from None
    if len(raw) < height * (stride + 1):
        raise ValueError(f"{path}: PNG data has the wrong size")
    raw = raw[:height * (stride + 1)]
    rows = _unfilter(raw, height, stride, bpp=6)
    return rows.view(">u2").reshape(height, width, 3).astype(np.uint16)


def read_normal_gt(folder: str | os.PathLike):
    """``(depth, K, normals)`` of one ground-truth folder.

    ``depth``: 480 x 640 float32, 0 where the file holds the background value 1.
    ``K``: ``(fx, fy, u0, v0)`` with zero-based u0, v0.
    ``normals``: 480 x 640 x 3 float32 unit normals, (0, 0, 0) on the background.

    >>> import os
    >>> folder = "../shared/data/normal_gt/easy_android_3f2nrepo"
    >>> if os.path.isdir(folder):
    ...     depth, K, n = read_normal_gt(folder)
    ...     assert depth.shape == (480, 640) and n.shape == (480, 640, 3)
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
