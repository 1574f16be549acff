"""KITTI Velodyne scans: reading ``.bin`` files and projecting them into camera 2.

A scan is ``N x 4`` float32 ``(x, y, z, reflectance)`` in the LiDAR frame
(x forward, y left, z up, metres), stored as raw little-endian float32, 16
bytes per point. Projection follows KITTI's devkit:

    x_rect = R0_rect @ Tr_velo_to_cam @ [x y z 1]^T      (both padded to 4 x 4)
    (a, b, w) = P2 @ [x_rect; 1],   u = a / w,   v = b / w,   depth = w

``w`` is the point's z in camera 2's frame (depth along the optical axis,
not the range). Pixel coordinates are 0-based with pixel centres at integers:
pixel ``(row r, column c)`` has its centre at ``(u, v) = (c, r)`` and covers
``[c - 0.5, c + 0.5) x [r - 0.5, r + 0.5)``. A point is *in the image* when
``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``; it lands in pixel
``(floor(v + 0.5), floor(u + 0.5))``, i.e. KITTI's "divide, then round".

>>> import numpy as np
>>> calib = {"P2": np.array([[100., 0, 50, 0], [0, 100, 20, 0], [0, 0, 1, 0]]),
...          "R0_rect": np.eye(3),
...          "Tr_velo_to_cam": np.array([[0., -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])}
>>> pts = np.array([[10.0, 0.0, 0.0, 0.5], [10.0, -1.0, 0.5, 0.5]], np.float32)
>>> p = project_points(pts, calib, (40, 100))       # (H, W)
>>> p.u.tolist(), p.v.tolist(), p.z.tolist()
([50.0, 60.0], [20.0, 15.0], [10.0, 10.0])
"""
from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calib import Calibration
from ..io import atomic_path

PathLike = str | os.PathLike

#: Bytes per point in a KITTI ``.bin`` scan: four little-endian float32.
POINT_BYTES = 16


def read_velodyne(path: PathLike) -> np.ndarray:
    """A KITTI ``.bin`` scan as ``N x 4`` float32 ``(x, y, z, reflectance)``.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming
    the file for a size that is not a multiple of 16 bytes or an empty scan.
    NaN/inf values are kept here; :func:`project_points` drops them.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such scan file")
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: empty scan (0 bytes)")
    if size % POINT_BYTES:
        raise ValueError(f"{path}: {size} bytes is not a multiple of {POINT_BYTES} "
                         "(a KITTI scan is float32 x, y, z, reflectance per point)")
    return np.fromfile(path, dtype="<f4").astype(np.float32).reshape(-1, 4)


def write_velodyne(path: PathLike, points: np.ndarray) -> None:
    """Write ``N x 4`` points as a KITTI ``.bin`` scan, atomically (temporary file + rename)."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must be N x 4 (x, y, z, reflectance), got shape {pts.shape}")
    data = np.ascontiguousarray(pts, dtype="<f4").tobytes()
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def velo_to_rect(calib: Calibration | Mapping[str, np.ndarray] | PathLike) -> np.ndarray:
    """``R0_rect @ Tr_velo_to_cam`` as a 4 x 4 matrix (``R0_rect`` = I when absent)."""
    return Calibration.of(calib).velo_to_rect


@dataclass
class Projection:
    """Scan points that land in the image: pixel coordinates, depth, and their row in the scan."""

    u: np.ndarray       # float64, column coordinate (0-based, centres at integers)
    v: np.ndarray       # float64, row coordinate
    z: np.ndarray       # float64, depth in camera 2 (m)
    index: np.ndarray   # int64, row of each point in the scan
    dropped_nonfinite: int = 0

    @property
    def rows(self) -> np.ndarray:
        """Pixel row of each point (``floor(v + 0.5)``)."""
        return np.floor(self.v + 0.5).astype(np.int64)

    @property
    def cols(self) -> np.ndarray:
        """Pixel column of each point (``floor(u + 0.5)``)."""
        return np.floor(self.u + 0.5).astype(np.int64)


def project_points(points: np.ndarray, calib: Calibration | Mapping[str, np.ndarray] | PathLike,
                   shape: tuple[int, int], *, min_depth: float = 0.1, margin: int = 0) -> Projection:
    """Project LiDAR points into camera 2; keep those in front (depth > ``min_depth``) and in the image.

    ``margin`` > 0 also keeps points up to that many pixels outside the image
    (the densification uses them to cover the border).

    ``points``: ``N x 3`` or ``N x 4`` (reflectance ignored); ``calib`` (a
    :class:`~sneroadseg.calib.Calibration`, a ``KEY -> matrix`` mapping or a
    calib file) needs ``P2`` and ``Tr_velo_to_cam`` (``R0_rect`` defaults to I); ``shape`` is
    ``(H, W)``. Points with NaN/inf coordinates are dropped with a
    ``RuntimeWarning`` giving their count. See the module docstring for the
    pixel convention.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(f"points must be N x 3 or N x 4, got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number) or np.iscomplexobj(pts):
        raise ValueError(f"points must be real numbers, got dtype {pts.dtype}")
    h, w = check_shape(shape)
    if not (np.isfinite(min_depth) and min_depth > 0):
        raise ValueError(f"min_depth must be a positive number of metres, got {min_depth}")
    calib = Calibration.of(calib)
    _ = calib.intrinsics  # refuses non-positive focal lengths, naming the file
    xyz = pts[:, :3].astype(np.float64)
    finite = np.all(np.isfinite(xyz), axis=1)
    bad = int((~finite).sum())
    if bad:
        warnings.warn(f"{bad} scan points with NaN/inf coordinates dropped", RuntimeWarning, stacklevel=2)
    idx = np.nonzero(finite)[0]
    cam = calib.P2 @ calib.velo_to_rect          # 3 x 4: LiDAR -> image (homogeneous)
    hom = xyz[idx] @ cam[:, :3].T + cam[:, 3]
    z = hom[:, 2]
    front = z > min_depth
    idx, hom, z = idx[front], hom[front], z[front]
    u, v = hom[:, 0] / z, hom[:, 1] / z
    if int(margin) != margin or margin < 0:
        raise ValueError(f"margin must be a non-negative integer, got {margin}")
    lo = -0.5 - margin
    inside = (u >= lo) & (u < w - 0.5 + margin) & (v >= lo) & (v < h - 0.5 + margin)
    return Projection(u=u[inside], v=v[inside], z=z[inside], index=idx[inside], dropped_nonfinite=bad)


def project_file(scan: PathLike, calib: PathLike, shape: tuple[int, int], *, min_depth: float = 0.1,
                 margin: int = 0) -> Projection:
    """:func:`project_points` on a ``.bin`` scan and a KITTI calib file."""
    return project_points(read_velodyne(scan), Calibration.from_file(calib), shape, min_depth=min_depth,
                          margin=margin)


def check_shape(shape) -> tuple[int, int]:
    """An image ``shape`` (H, W), NumPy's order, as two whole numbers in 1..32768, else ValueError."""
    try:
        vals = [s.item() if hasattr(s, "item") else s for s in shape]
        if len(vals) != 2 or any(isinstance(s, bool) or int(s) != s for s in vals):
            raise TypeError
        h, w = (int(s) for s in vals)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"shape must be (H, W) whole numbers, got {shape!r}") from None
    if h < 1 or w < 1 or h > 32768 or w > 32768:
        raise ValueError(f"shape must be (H, W) with 1 <= H, W <= 32768, got {shape!r}")
    return h, w


__all__ = ["read_velodyne", "write_velodyne", "velo_to_rect", "Projection", "project_points",
           "project_file", "POINT_BYTES"]
