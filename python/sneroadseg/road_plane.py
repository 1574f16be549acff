"""The road plane of a camera KITTI never calibrated: fitted to depth, smoothed over a stream, or given.

A :class:`RoadPlane` is ``n . X + d = 0`` in the frame of the camera whose
depth it was fitted to (camera 2 for KITTI frames: x right, y down, z
forward, metres), with ``n`` the unit normal pointing up, away from the road,
so ``d`` is the camera's height above the road. Three ways to get one:

- :func:`fit_road_plane`: from the depth of the pixels called road (the
  network's mask, or a ground truth): RANSAC on a seeded sample of the
  back-projected points (candidate planes tilted more than ``max_tilt``
  from the camera's up are skipped), then least squares (the plane through
  the inliers' centroid along their smallest principal axis) on the
  inliers, refitted once on the refit's inliers. Deterministic for a seed.
- :class:`PlaneSmoother`: the exponential mean of a stream's planes
  (normal and height), frames where no plane was found keep the last.
- :meth:`RoadPlane.from_height_pitch`: a camera ``height`` metres above a
  flat road, pitched down by ``pitch`` degrees (no roll).

:meth:`RoadPlane.tr_cam_to_road` gives the 3 x 4 ``Tr_cam_to_road`` that the
bird's-eye view needs, in KITTI's convention (:class:`~sneroadseg.calib.Calibration`:
road X right, Y down with the road at Y = 0, Z forward; the road's origin
below the camera, its Z axis the camera's forward direction projected onto
the road). ``with_plane`` puts it into a calibration.

>>> import numpy as np
>>> K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
>>> truth = RoadPlane.from_height_pitch(1.6, 2.0)
>>> v, u = np.mgrid[300:480, 0:640]
>>> rays = np.stack([(u - 320) / 700, (v - 240) / 700, np.ones(u.shape)], axis=-1)
>>> depth = (-truth.offset / (rays @ truth.normal)).astype(np.float32)   # the road seen by the camera
>>> fit = fit_road_plane(np.vstack([np.zeros((300, 640), np.float32), depth]), K)
>>> round(fit.height, 3), round(fit.pitch, 3), round(fit.angle_to(truth), 3)
(1.6, 2.0, 0.0)
>>> fit.tr_cam_to_road().round(3).tolist()[1]     # row 1: the road's Y (down) of a camera point
[0.0, 0.999, 0.035, -1.6]
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .calib import Calibration

__all__ = ["RoadPlane", "fit_road_plane", "PlaneSmoother", "with_plane", "back_project"]


@dataclass(frozen=True)
class RoadPlane:
    """``normal . X + offset = 0`` (camera frame, ``normal`` unit and pointing up); see the module docstring.

    ``residual`` is the RMS distance (m) of the fit's inliers to the plane,
    ``inliers`` their number and ``points`` the number of points the fit saw
    (0 and 0 for a plane that was not fitted).
    """

    normal: np.ndarray
    offset: float
    residual: float = 0.0
    inliers: int = 0
    points: int = 0

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(self.offset):
            raise ValueError(f"a road plane needs a finite 3-vector normal and offset, got {self.normal!r}, "
                             f"{self.offset!r}")
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise ValueError("a road plane's normal must not be zero")
        n, d = n / norm, float(self.offset) / norm
        if n[1] > 0:  # point up, away from the road (y is down in the camera frame)
            n, d = -n, -d
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", d)

    # -- construction -----------------------------------------------------------

    @classmethod
    def from_height_pitch(cls, height: float, pitch: float) -> RoadPlane:
        """A camera ``height`` m above a flat road, pitched down by ``pitch`` degrees (no roll)."""
        if not (np.isfinite(height) and height > 0):
            raise ValueError(f"camera height must be a positive number of metres, got {height!r}")
        if not (np.isfinite(pitch) and abs(pitch) < 90):
            raise ValueError(f"camera pitch must be in (-90, 90) degrees, got {pitch!r}")
        a = np.radians(pitch)
        return cls(np.array([0.0, -np.cos(a), -np.sin(a)]), float(height))

    @classmethod
    def from_calibration(cls, calib: Calibration) -> RoadPlane:
        """The road plane of a calibration's ``Tr_cam_to_road``, in camera 2's frame (where its depth lies)."""
        tr = calib.Tr_cam_to_road
        if tr is None:
            raise ValueError(f"{calib.source or 'calibration'}: no Tr_cam_to_road to take the road plane from")
        # Road Y = row 1 of Tr applied to the (unrectified) camera point; camera 2 = R0 X_cam + t2.
        down, off = tr[1, :3], float(tr[1, 3])
        t2 = _camera2_offset(calib)
        n_rect = calib.R0_rect @ down                 # down . X_cam = n_rect . (X2 - t2)
        return cls(n_rect, off - float(n_rect @ t2))

    # -- geometry ----------------------------------------------------------------

    @property
    def height(self) -> float:
        """The camera's height above the road (m): its distance to the plane, positive above it."""
        return float(self.offset)

    @property
    def pitch(self) -> float:
        """Degrees the camera looks down towards the road (negative: up)."""
        return float(np.degrees(np.arcsin(np.clip(-self.normal[2], -1.0, 1.0))))

    @property
    def roll(self) -> float:
        """Degrees the camera is rolled about its optical axis (positive: the road rises to the right)."""
        return float(np.degrees(np.arctan2(self.normal[0], -self.normal[1])))

    def angle_to(self, other: RoadPlane) -> float:
        """Degrees between the two planes' normals."""
        return float(np.degrees(np.arccos(np.clip(self.normal @ other.normal, -1.0, 1.0))))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (m, positive above the road) of ``N x 3`` camera-frame points."""
        p = np.asarray(points, np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must be N x 3, got shape {p.shape}")
        return p @ self.normal + self.offset

    def cam_to_road(self) -> np.ndarray:
        """3 x 4 ``[R | t]``: this camera's frame to road coordinates (see the module docstring)."""
        down = -self.normal
        forward = np.array([0.0, 0.0, 1.0]) - self.normal[2] * self.normal   # the optical axis on the road
        if np.linalg.norm(forward) < 1e-6:
            raise ValueError("the camera looks straight down at the road: no forward direction")
        forward /= np.linalg.norm(forward)
        right = np.cross(down, forward)
        r = np.vstack([right, down, forward])
        return np.hstack([r, [[0.0], [-self.offset], [0.0]]])

    def tr_cam_to_road(self, calib: Calibration | None = None) -> np.ndarray:
        """``Tr_cam_to_road`` (3 x 4) in ``calib``'s convention: from the camera frame *before* ``R0_rect``
        and ``P2``'s offset (KITTI's), so that ``with_plane(calib, self).road_to_image`` holds. Without
        ``calib``: a camera with ``P2 = [K | 0]`` and ``R0_rect = I`` (:meth:`cam_to_road`)."""
        tr = self.cam_to_road()
        if calib is None:
            return tr
        r, t = tr[:, :3], tr[:, 3]
        return np.hstack([r @ calib.R0_rect, (r @ _camera2_offset(calib) + t)[:, None]])

    def to_dict(self) -> dict:
        """The plane for a per-frame record (JSON): normal, offset, height, pitch, roll, residual, counts."""
        return {"normal": [float(v) for v in self.normal], "offset_m": self.height, "height_m": self.height,
                "pitch_deg": self.pitch, "roll_deg": self.roll, "residual_m": float(self.residual),
                "inliers": int(self.inliers), "points": int(self.points),
                "cam_to_road": self.cam_to_road().tolist()}


def _camera2_offset(calib: Calibration) -> np.ndarray:
    """``t2`` of ``P2 = K [I | t2]``: camera 2's centre is at ``-t2`` in rectified coordinates."""
    return np.linalg.solve(calib.P2[:, :3], calib.P2[:, 3])


def with_plane(calib: Calibration, plane: RoadPlane) -> Calibration:
    """``calib`` with ``Tr_cam_to_road`` taken from ``plane`` (fitted in camera 2's frame)."""
    return Calibration(P2=calib.P2, R0_rect=calib.R0_rect, Tr_cam_to_road=plane.tr_cam_to_road(calib),
                       extra=dict(calib.extra), source=calib.source)


# --------------------------------------------------------------------------- fitting


def back_project(depth: np.ndarray, K, mask: np.ndarray | None = None) -> np.ndarray:
    """``N x 3`` camera-frame points of the pixels with depth (and ``mask``), row-major order.

    ``K``: 3 x 3 or ``(fx, fy, u0, v0)``; pixel ``(r, c)`` looks along
    ``((c - u0) / fx, (r - v0) / fy, 1)`` (zero-based centres, as SNE+ and the renderer).
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {d.shape}")
    fx, fy, u0, v0 = _intrinsics(K)
    ok = np.isfinite(d) & (d > 0)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != d.shape:
            raise ValueError(f"mask has shape {m.shape}, depth {d.shape}")
        ok &= m.astype(bool)
    r, c = np.nonzero(ok)
    z = d[r, c].astype(np.float64)
    return np.stack([(c - u0) / fx * z, (r - v0) / fy * z, z], axis=1)


def _intrinsics(K) -> tuple[float, float, float, float]:
    k = np.asarray(K, np.float64)
    if k.shape == (3, 3):
        fx, fy, u0, v0 = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    elif k.shape == (4,):
        fx, fy, u0, v0 = k
    else:
        raise ValueError(f"K must be 3 x 3 or (fx, fy, u0, v0), got shape {k.shape}")
    if not (fx > 0 and fy > 0 and np.isfinite([u0, v0]).all()):
        raise ValueError(f"K needs positive focal lengths, got fx={fx:g}, fy={fy:g}")
    return float(fx), float(fy), float(u0), float(v0)


def _least_squares(points: np.ndarray) -> tuple[np.ndarray, float]:
    centre = points.mean(axis=0)
    q = points - centre
    _, vectors = np.linalg.eigh(q.T @ q)   # ascending eigenvalues: the first vector is the normal
    n = vectors[:, 0]
    return n, -float(n @ centre)


def fit_road_plane(depth: np.ndarray, K, mask: np.ndarray | None = None, *, seed: int = 0,
                   iterations: int = 200, threshold: float = 0.05, max_points: int = 20000,
                   max_depth: float = 40.0, max_tilt: float = 30.0, min_points: int = 50) -> RoadPlane:
    """The road plane of ``depth`` (H x W metres, 0 = none) where ``mask`` (H x W bool) is True.

    RANSAC (``iterations`` three-point planes on at most ``max_points``
    points drawn with ``seed``; inliers within ``threshold`` m; candidate
    normals more than ``max_tilt`` degrees from the camera's up, -y, are
    skipped), then least squares on the best candidate's inliers, refitted
    once. Points farther than ``max_depth`` m are left out (stereo and
    LiDAR depth is coarse far away). ``ValueError`` when fewer than
    ``min_points`` points remain or no candidate is found.
    """
    for name, value, lo in (("iterations", iterations, 1), ("max_points", max_points, 3), ("min_points", min_points, 3)):
        if int(value) != value or value < lo:
            raise ValueError(f"{name} must be a whole number >= {lo}, got {value!r}")
    for label, metres in (("threshold", threshold), ("max_depth", max_depth)):
        if not (np.isfinite(metres) and metres > 0):
            raise ValueError(f"{label} must be a positive number of metres, got {metres!r}")
    if not (np.isfinite(max_tilt) and 0 < max_tilt <= 90):
        raise ValueError(f"max_tilt must be in (0, 90] degrees, got {max_tilt!r}")
    d = np.asarray(depth)
    pts = back_project(np.where(np.asarray(d, np.float64) <= max_depth, d, 0), K, mask)
    if len(pts) < min_points:
        raise ValueError(f"only {len(pts)} road pixels with depth (<= {max_depth:g} m); "
                         f"a road plane needs at least {min_points}")
    rng = np.random.default_rng(seed)
    sample = pts if len(pts) <= max_points else pts[np.sort(rng.choice(len(pts), max_points, replace=False))]
    tri = rng.integers(0, len(sample), size=(int(iterations), 3))   # a repeated point gives no plane: skipped
    a, b, c = sample[tri[:, 0]], sample[tri[:, 1]], sample[tri[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    normals[good] /= norms[good, None]
    normals[normals[:, 1] > 0] *= -1
    good &= -normals[:, 1] >= np.cos(np.radians(max_tilt))
    if not good.any():
        raise ValueError(f"no road plane within {max_tilt:g} degrees of the camera's up among the "
                         f"{len(sample)} road points")
    normals, a = normals[good], a[good]
    offsets = -np.einsum("ij,ij->i", normals, a)
    counts = (np.abs(sample @ normals.T + offsets) < threshold).sum(axis=0)
    best = int(np.argmax(counts))   # the first of equal counts: deterministic
    n, off = normals[best], float(offsets[best])
    for _ in range(2):
        inl = pts[np.abs(pts @ n + off) < threshold]
        if len(inl) < 3:
            break
        n, off = _least_squares(inl)
    dist = pts @ n + off
    inl = np.abs(dist) < threshold
    residual = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float("nan")
    return RoadPlane(n, off, residual=residual, inliers=int(inl.sum()), points=len(pts))


@dataclass
class PlaneSmoother:
    """The exponential mean of a stream's road planes: ``s <- (1 - alpha) s + alpha p`` on normal and height.

    ``update(plane)`` returns the smoothed plane; ``update(None)`` (no plane
    found in this frame) returns the last one (``None`` before the first).
    A plane more than ``max_jump`` degrees from the smoothed one is taken as
    a bad fit and ignored (the smoothed plane is returned unchanged).

    >>> s = PlaneSmoother(alpha=0.5)
    >>> s.update(RoadPlane.from_height_pitch(1.0, 0.0)).height
    1.0
    >>> round(s.update(RoadPlane.from_height_pitch(2.0, 0.0)).height, 3)
    1.5
    """

    alpha: float = 0.2
    max_jump: float = 10.0
    state: RoadPlane | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.alpha) and 0 < self.alpha <= 1):
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha!r}")
        if not (np.isfinite(self.max_jump) and self.max_jump > 0):
            raise ValueError(f"max_jump must be a positive number of degrees, got {self.max_jump!r}")

    def update(self, plane: RoadPlane | None) -> RoadPlane | None:
        if plane is None:
            return self.state
        if self.state is None:
            self.state = plane
        elif plane.angle_to(self.state) <= self.max_jump:
            a = self.alpha
            n = (1 - a) * self.state.normal + a * plane.normal
            self.state = RoadPlane(n / np.linalg.norm(n), (1 - a) * self.state.offset + a * plane.offset,
                                   residual=plane.residual, inliers=plane.inliers, points=plane.points)
        return self.state

