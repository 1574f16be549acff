"""KITTI road calibration: camera matrices and the road-plane homography.

The road benchmark measures in a metric bird's-eye view of the road plane.
``Tr_cam_to_road`` places the rectified camera above that plane; together
with ``P2`` and ``R0_rect`` it gives the 3x3 homography ``road_to_image``
that maps a road point ``(X, 0, Z)`` to 1-based image pixels ``(u, v)``.

>>> import numpy as np, tempfile, os
>>> P2 = np.array([[700., 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
>>> road = np.array([[1., 0, 0, 0], [0, 1, 0, -1.6], [0, 0, 1, 0]])
>>> c = Calibration(P2=P2, R0_rect=np.eye(3), Tr_cam_to_road=road)
>>> c.intrinsics
(700.0, 700.0, 600.0, 180.0)
>>> a, b, w = c.road_to_image @ np.array([0.0, 10.0, 1.0])   # 10 m ahead
>>> round(float(a / w), 3), round(float(b / w), 3)
(600.0, 292.0)
>>> p = os.path.join(tempfile.mkdtemp(), "calib.txt")
>>> c.write(p)
>>> np.allclose(Calibration.from_file(p).road_to_image, c.road_to_image)
True
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..calib import format_calib, parse_calib, require, write_calib

PathLike = str | os.PathLike


def _matrix(value: np.ndarray | None, shape: tuple[int, int], name: str) -> np.ndarray | None:
    if value is None:
        return None
    m = np.asarray(value, dtype=np.float64)
    if m.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} has non-finite entries")
    return m


def _pad4(m: np.ndarray) -> np.ndarray:
    """A 3x3 or 3x4 matrix as 4x4, with the homogeneous row/column added."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass
class Calibration:
    """Camera 2 of a KITTI road frame.

    ``P2`` (3x4) projects rectified camera coordinates, ``R0_rect`` (3x3)
    rectifies, ``Tr_cam_to_road`` (3x4, optional) maps rectified camera to
    road coordinates (X right, Y down, road plane at Y = 0, Z forward).
    ``extra`` holds any further matrices (e.g. ``Tr_velo_to_cam``, ``P3``),
    kept and written back in order.
    """

    P2: np.ndarray
    R0_rect: np.ndarray = field(default_factory=lambda: np.eye(3))
    Tr_cam_to_road: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    source: str | None = None  # file it came from, for error messages

    def __post_init__(self) -> None:
        self.P2 = _matrix(self.P2, (3, 4), "P2")
        self.R0_rect = _matrix(self.R0_rect, (3, 3), "R0_rect")
        self.Tr_cam_to_road = _matrix(self.Tr_cam_to_road, (3, 4), "Tr_cam_to_road")
        self.extra = {k: np.asarray(v, dtype=np.float64) for k, v in self.extra.items()}

    # -- reading and writing -------------------------------------------------

    @classmethod
    def from_file(cls, path: PathLike) -> "Calibration":
        """Read a KITTI calib file; ``ValueError`` names the file (and line) when it is wrong.

        ``P2`` is required, ``R0_rect`` defaults to identity when absent (some
        road calib files written by tools omit it), ``Tr_cam_to_road`` may be
        absent (then :attr:`road_to_image` raises).
        """
        entries = parse_calib(path)
        p2 = require(entries, "P2", path)
        r0 = entries.get("R0_rect", np.eye(3))
        road = entries.get("Tr_cam_to_road")
        extra = {k: v for k, v in entries.items() if k not in ("P2", "R0_rect", "Tr_cam_to_road")}
        return cls(P2=p2, R0_rect=r0, Tr_cam_to_road=road, extra=extra, source=str(path))

    def matrices(self) -> dict[str, np.ndarray]:
        """All matrices by KITTI key, in file order (P2, R0_rect, Tr_cam_to_road, extras)."""
        out: dict[str, np.ndarray] = {"P2": self.P2, "R0_rect": self.R0_rect}
        if self.Tr_cam_to_road is not None:
            out["Tr_cam_to_road"] = self.Tr_cam_to_road
        out.update(self.extra)
        return out

    def to_text(self) -> str:
        """The calib file text: one ``KEY: v1 v2 ...`` line per matrix."""
        return format_calib(self.matrices())

    def write(self, path: PathLike) -> None:
        """Write the calib file atomically."""
        write_calib(path, self.matrices())

    # -- derived geometry ----------------------------------------------------

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic part of ``P2``."""
        return self.P2[:, :3].copy()

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, u0, v0)`` as SNE+ needs them."""
        p = self.P2
        return float(p[0, 0]), float(p[1, 1]), float(p[0, 2]), float(p[1, 2])

    @property
    def road_to_image(self) -> np.ndarray:
        """``Tr33``: road plane ``(X, Z, 1)`` -> homogeneous 1-based image pixels.

        ``Tr = P2 @ R0 @ inv(Tr_cam_to_road)`` with 4x4 padding, keeping the
        columns of X, Z and the translation (Y = 0 on the road plane).
        """
        if self.Tr_cam_to_road is None:
            where = f"{self.source}: " if self.source else ""
            raise ValueError(f"{where}calibration has no Tr_cam_to_road; the bird's-eye view needs it")
        m = _pad4(self.Tr_cam_to_road)
        if not np.isfinite(np.linalg.cond(m)) or np.linalg.cond(m) > 1e12:
            where = f"{self.source}: " if self.source else ""
            raise ValueError(f"{where}Tr_cam_to_road is singular (not a rigid transform); "
                             "the bird's-eye view needs an invertible one")
        road_to_cam = np.linalg.inv(m)
        tr = self.P2 @ _pad4(self.R0_rect) @ road_to_cam
        return np.ascontiguousarray(tr[:, [0, 2, 3]])
