"""The road probability on a metric ground grid, for a planner (format in docs/camera.md).

The grid lies on the road plane, in road coordinates (X right, Y down with
the road at Y = 0, Z forward; metres; :mod:`sneroadseg.road_plane`): cells of
``cell`` metres over ``x_range`` and ``z_range`` (half-open: ``[min, max)``),
row 0 the far edge, column 0 the left, as KITTI's bird's-eye view. The
defaults are KITTI's BEV (0.05 m, X in [-10, 10), Z in [6, 46): 800 x 400
cells; :mod:`sneroadseg.kitti.constants`), but cells are sampled
bilinearly at their centre's projection with zero-based pixel centres (the
project's convention), where the benchmark's BEV copies one pixel with
its one-based rounding: KITTI's BEV (:mod:`sneroadseg.kitti.bev`) stays the
submission format.

Cells whose centre projects outside the image (or lies behind the camera)
are unknown: NaN in the probability, ``known`` False, 0 in the PNG.

>>> import numpy as np
>>> from sneroadseg.calib import Calibration
>>> from sneroadseg.road_plane import RoadPlane
>>> calib = Calibration(P2=np.array([[700.0, 0, 320, 0], [0, 700, 240, 0], [0, 0, 1, 0]]))
>>> plane = RoadPlane.from_height_pitch(1.6, 0.0)
>>> prob = np.zeros((480, 640), np.float32); prob[300:] = 1.0     # the road near the camera
>>> grid = freespace_grid(prob, calib, GridSpec(cell=0.5, x_range=(-4, 4), z_range=(6, 30)), plane=plane)
>>> grid.probability.shape, grid.spec.shape
((48, 16), (48, 16))
>>> near = grid.probability[-1]                   # the row 6 - 6.5 m ahead: road where seen
>>> bool(np.isnan(near[0])), float(near[8])       # 3.75 m left at 6.25 m is out of the image
(True, 1.0)
>>> float(grid.probability[0, 8])                 # 29.75 m ahead is above row 300
0.0
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .calib import Calibration, pad4
from .kitti.constants import BEV_RES, BEV_X_RANGE, BEV_Z_RANGE

__all__ = ["GridSpec", "FreespaceGrid", "freespace_grid", "camera_to_road", "write_grid", "read_grid",
           "GRID_FORMAT"]

#: The ``format`` entry of the ``.npz``; bumped when its fields change meaning.
GRID_FORMAT = "sneroadseg-freespace-grid-1"

#: Largest grid (cells) :class:`GridSpec` accepts: 16 times KITTI's BEV.
MAX_CELLS = 16 * 800 * 400


@dataclass(frozen=True)
class GridSpec:
    """Cell size (m) and the grid's X (right) and Z (forward) ranges in road coordinates (m)."""

    cell: float = BEV_RES
    x_range: tuple[float, float] = BEV_X_RANGE
    z_range: tuple[float, float] = BEV_Z_RANGE

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cell) and self.cell > 0):
            raise ValueError(f"grid cell must be a positive number of metres, got {self.cell!r}")
        for name, r in (("x_range", self.x_range), ("z_range", self.z_range)):
            if len(r) != 2 or not all(np.isfinite(v) for v in r) or not r[0] < r[1]:
                raise ValueError(f"grid {name} must be (min, max) metres with min < max, got {r!r}")
            object.__setattr__(self, name, (float(r[0]), float(r[1])))
        rows, cols = self.shape
        if rows < 1 or cols < 1 or rows * cols > MAX_CELLS:
            raise ValueError(f"grid of {cols} x {rows} cells ({self.cell:g} m over X {self.x_range}, "
                             f"Z {self.z_range}): need 1 to {MAX_CELLS} cells")

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``: Z cells by X cells (a partial last cell counts)."""
        return (int(np.ceil((self.z_range[1] - self.z_range[0]) / self.cell - 1e-9)),
                int(np.ceil((self.x_range[1] - self.x_range[0]) / self.cell - 1e-9)))

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, z)``: the cell centres' X of each column (left to right), Z of each row (far to near)."""
        rows, cols = self.shape
        x = self.x_range[0] + self.cell * (np.arange(cols) + 0.5)
        z = self.z_range[1] - self.cell * (np.arange(rows) + 0.5)
        return x, z


@dataclass(frozen=True)
class FreespaceGrid:
    """One frame's grid: ``probability`` (rows x cols float32, NaN unknown), its ``spec`` and the
    camera's pose: ``camera_to_road`` (4 x 4) maps the image's camera frame (x right, y down, z
    forward, m) to the grid's road coordinates."""

    probability: np.ndarray
    spec: GridSpec
    camera_to_road: np.ndarray

    @property
    def known(self) -> np.ndarray:
        """Cells the camera sees."""
        return ~np.isnan(self.probability)

    def to_u8(self) -> np.ndarray:
        """``round(255 p)``, unknown cells 0: the PNG's pixels."""
        return np.rint(255 * np.nan_to_num(self.probability, nan=0.0)).clip(0, 255).astype(np.uint8)


def camera_to_road(calib: Calibration) -> np.ndarray:
    """4 x 4: the image's camera (camera 2 for KITTI: ``P2 = K [I | t2]``) to ``calib``'s road coordinates."""
    if calib.Tr_cam_to_road is None:
        raise ValueError(f"{calib.source or 'calibration'}: no Tr_cam_to_road (give a road plane)")
    t2 = np.linalg.solve(calib.P2[:, :3], calib.P2[:, 3])
    shift = np.eye(4)
    shift[:3, 3] = -t2                              # camera 2 -> rectified camera 0
    return pad4(calib.Tr_cam_to_road) @ np.linalg.inv(pad4(calib.R0_rect)) @ shift


def freespace_grid(probability: np.ndarray, calib: Calibration, spec: GridSpec | None = None, *,
                   plane=None) -> FreespaceGrid:
    """The grid of ``probability`` (H x W float in [0, 1], or uint8 confidence = 255 p) seen through ``calib``.

    The road plane is ``calib``'s ``Tr_cam_to_road``, or ``plane`` (a
    :class:`~sneroadseg.road_plane.RoadPlane` in the image's camera frame)
    when given.
    """
    import cv2

    p = np.asarray(probability)
    if p.ndim != 2 or min(p.shape) < 1:
        raise ValueError(f"probability must be H x W, got shape {p.shape}")
    if p.dtype == np.uint8:
        p = p.astype(np.float32) / np.float32(255.0)
    elif np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float32)
        finite = p[np.isfinite(p)]
        if finite.size != p.size or finite.min() < 0 or finite.max() > 1:
            raise ValueError("probability must be finite and in [0, 1]")
    else:
        raise ValueError(f"probability must be float in [0, 1] or uint8 confidence, got {p.dtype}")
    spec = spec or GridSpec()
    if plane is not None:
        from .road_plane import with_plane

        calib = with_plane(calib, plane)
    pose = camera_to_road(calib)
    h, w = p.shape
    map_x, map_y, seen = _lookup(np.ascontiguousarray(calib.P2[:, :3]).tobytes(), pose.tobytes(), w, h, spec)
    sampled = cv2.remap(p, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = np.where(seen, sampled, np.nan).astype(np.float32)
    return FreespaceGrid(out, spec, pose)


@lru_cache(maxsize=4)
def _lookup(k_bytes: bytes, pose_bytes: bytes, w: int, h: int, spec: GridSpec
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each cell's centre projects (float32 maps for ``cv2.remap``) and which cells are seen;
    made once per camera, pose, image size and grid (a fixed road plane: once per stream)."""
    k = np.frombuffer(k_bytes, np.float64).reshape(3, 3)
    pose = np.frombuffer(pose_bytes, np.float64).reshape(4, 4)
    x, z = spec.centres()
    rows, cols = spec.shape
    road = np.stack([np.broadcast_to(x[None, :], (rows, cols)), np.zeros((rows, cols)),
                     np.broadcast_to(z[:, None], (rows, cols)), np.ones((rows, cols))], axis=-1)
    cam = road @ np.linalg.inv(pose).T                 # rows x cols x 4, camera frame
    img = cam[..., :3] @ k.T
    depth = img[..., 2]
    ahead = depth > 1e-3
    safe = np.where(ahead, depth, 1.0)
    u, v = img[..., 0] / safe, img[..., 1] / safe
    seen = ahead & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    map_x = np.where(seen, u, -10.0).astype(np.float32)
    map_y = np.where(seen, v, -10.0).astype(np.float32)
    for a in (map_x, map_y, seen):
        a.setflags(write=False)   # shared by every caller of the cache
    return map_x, map_y, seen


def write_grid(path: str | os.PathLike, grid: FreespaceGrid) -> tuple[Path, Path]:
    """Write ``PATH.png`` (8-bit ``round(255 p)``, unknown 0) and ``PATH.npz`` beside it; returns both paths.

    ``path`` may end in ``.png`` or have no suffix. The ``.npz`` holds
    ``probability`` (float32, NaN unknown), ``known`` (bool), ``cell_size``,
    ``x_range``, ``z_range`` (metres), ``camera_to_road`` (4 x 4) and
    ``format`` (:data:`GRID_FORMAT`); docs/camera.md describes them.
    """
    from . import io as sio

    base = Path(path)
    if base.suffix.lower() == ".png":
        base = base.with_suffix("")
    png, npz = base.with_name(base.name + ".png"), base.with_name(base.name + ".npz")
    sio.write_png(png, grid.to_u8())
    with sio.atomic_path(npz, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, probability=grid.probability, known=grid.known,
                            cell_size=np.float64(grid.spec.cell), x_range=np.array(grid.spec.x_range),
                            z_range=np.array(grid.spec.z_range), camera_to_road=grid.camera_to_road,
                            format=np.str_(GRID_FORMAT))
    return png, npz


def read_grid(path: str | os.PathLike) -> FreespaceGrid:
    """A grid written by :func:`write_grid` (its ``.npz``; ``.png`` or no suffix accepted too)."""
    p = Path(path)
    if p.suffix.lower() in (".png", ""):
        p = p.with_name((p.stem if p.suffix else p.name) + ".npz")
    try:
        with np.load(p, allow_pickle=False) as z:
            fmt = str(z["format"])
            if fmt != GRID_FORMAT:
                raise ValueError(f"{p}: grid format {fmt!r}, expected {GRID_FORMAT!r}")
            spec = GridSpec(float(z["cell_size"]), tuple(z["x_range"]), tuple(z["z_range"]))
            prob = np.asarray(z["probability"], np.float32)
            pose = np.asarray(z["camera_to_road"], np.float64)
    except FileNotFoundError:
        raise
    except (OSError, KeyError, EOFError, ValueError) as exc:
        if str(exc).startswith(f"{p}: "):
            raise
        raise ValueError(f"{p}: not a readable freespace grid ({type(exc).__name__})") from None
    if prob.shape != spec.shape or pose.shape != (4, 4):
        raise ValueError(f"{p}: probability is {prob.shape}, its cell size and ranges give {spec.shape}")
    return FreespaceGrid(prob, spec, pose)
