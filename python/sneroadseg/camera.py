"""Your own camera: one reader for the calibration files the field writes, and lens undistortion.

:func:`read_camera` reads, by content (the file name's extension does not matter):

- a KITTI calib file (``P2: ...`` lines, see :mod:`sneroadseg.calib`);
- a ROS ``camera_info`` YAML, as ``camera_calibration_parsers`` writes it
  (``image_width``, ``image_height``, ``camera_matrix``, ``distortion_model``,
  ``distortion_coefficients``, ``rectification_matrix``, ``projection_matrix``,
  each matrix a ``{rows, cols, data}`` map) or as the message itself
  (``width``, ``height``, ``K``, ``D``, ``R``, ``P``; ROS 2's lower-case
  ``k``, ``d``, ``r``, ``p`` too);
- an OpenCV ``FileStorage`` YAML or XML (``camera_matrix``,
  ``distortion_coefficients``, ``image_width``, ``image_height``), read with
  ``cv2.FileStorage``;
- a plain text file of 4 to 9 numbers: ``fx fy cx cy [k1 k2 p1 p2 k3]``.

It gives a :class:`Camera`: the raw camera matrix ``K``, the distortion
coefficients in OpenCV's order (``k1 k2 p1 p2 [k3 [k4 k5 k6]]``), the
rectification ``R`` (identity unless a ROS file gives one), the image size
the file is for (``None`` for KITTI and plain files) and :attr:`Camera.calibration`,
the project's :class:`~sneroadseg.calib.Calibration` of the *undistorted*
images: ``P2`` is ROS's projection matrix where the file has one (a
non-zero one), else ``[K | 0]`` (with any skew dropped); ``R0_rect`` is the
identity (the undistorted image is already rectified). A KITTI file's
calibration is the file's own, unchanged.

Image size: an image of the file's size is used as is; one of another size
with the same aspect ratio (each side within one pixel of the file's scaled
by the width ratio) is taken as a resized image, and the intrinsics are
scaled with it (``fx' = s_x fx``, ``cx' = s_x (cx + 0.5) - 0.5`` for
zero-based pixel centres, the same in y; distortion coefficients act on
normalised coordinates and stay); any other size is refused
(:meth:`Camera.for_size`).

Undistortion (:class:`Undistorter`): OpenCV's maps (``cv2.initUndistortRectifyMap``
from ``K``, distortion and ``R`` to the calibration's ``P2``) are computed once
per image size and applied to RGB bilinearly and to depth by nearest
neighbour across edges and inverse-depth bilinearly elsewhere, so no depth
is invented across an object's edge (:data:`DEPTH_EDGE_RATIO`; a depth map is
``z`` in the camera's frame; where ``R`` is not the identity it is rotated
into the rectified frame). Output pixels whose source lies outside the
image are 0 (black, no depth). Without distortion and rectification the
arrays are returned as they are. Refused with ``ValueError`` naming the
file: zero or negative focal lengths, and distortion that folds the image
(its radial function stops increasing inside the image, or the map is not
monotonic along rows and columns where it lands in the image).

>>> import os, tempfile
>>> d = tempfile.mkdtemp()
>>> p = os.path.join(d, "cam.txt")
>>> _ = open(p, "w").write("700 700 320 240 -0.05 0.01 0 0 0\\n")
>>> cam = read_camera(p)
>>> cam.intrinsics, cam.distortion.tolist()
((700.0, 700.0, 320.0, 240.0), [-0.05, 0.01, 0.0, 0.0, 0.0])
>>> und = cam.undistorter((640, 480))
>>> und.rgb(np.zeros((480, 640, 3), np.uint8)).shape
(480, 640, 3)
>>> y = os.path.join(d, "ros.yaml")
>>> _ = open(y, "w").write('''image_width: 640
... image_height: 480
... camera_matrix: {rows: 3, cols: 3, data: [700, 0, 320, 0, 700, 240, 0, 0, 1]}
... distortion_model: plumb_bob
... distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}
... ''')
>>> ros = read_camera(y)
>>> ros.size, ros.for_size((320, 240)).intrinsics
((640, 480), (350.0, 350.0, 159.75, 119.75))
>>> ros.for_size((640, 360))
Traceback (most recent call last):
...
ValueError: ...ros.yaml: the image is 640 x 360 but the camera file is for 640 x 480 (another aspect ratio: not a resized image)
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .calib import Calibration

PathLike = str | os.PathLike

#: Distortion vector lengths OpenCV's pinhole model accepts (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]).
DISTORTION_LENGTHS = (4, 5, 8, 12, 14)

#: Depth is interpolated (bilinearly in inverse depth, which is exact on a plane) between the four
#: source pixels around a point where all four have depth and the largest is at most this many times
#: the smallest; elsewhere (an object's edge, a hole) the nearest source pixel's depth is copied, so no
#: depth is invented across an edge. (Nearest everywhere puts each depth on a ray up to half a pixel
#: off, which tilts SNE+ normals by about a degree on most of a road.)
DEPTH_EDGE_RATIO = 1.1

#: ROS distortion models this reader takes (both are OpenCV's pinhole model).
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")

__all__ = ["Camera", "Undistorter", "read_camera", "write_ros_yaml", "write_opencv_yaml",
           "DISTORTION_LENGTHS", "DISTORTION_MODELS", "DEPTH_EDGE_RATIO"]


# --------------------------------------------------------------------------- the camera


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera read by :func:`read_camera`; see the module docstring for the fields' meaning."""

    calibration: Calibration
    K: np.ndarray
    distortion: np.ndarray
    rectification: np.ndarray = field(default_factory=lambda: np.eye(3))
    size: tuple[int, int] | None = None
    source: str | None = None
    _undistorters: dict = field(default_factory=dict, repr=False)

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, u0, v0)`` of the undistorted images, as SNE+ needs them."""
        return self.calibration.intrinsics

    @property
    def is_pinhole(self) -> bool:
        """No distortion, no rectification and ``P2``'s 3 x 3 block equal to ``K``: images are used as they are."""
        return (not np.any(self.distortion) and np.array_equal(self.rectification, np.eye(3))
                and np.array_equal(self.calibration.P2[:, :3], self.K))

    def for_size(self, size: tuple[int, int]) -> Camera:
        """This camera for images of ``size = (W, H)``: itself, scaled, or ``ValueError`` (module docstring)."""
        w, h = _check_size(size, "image size")
        if self.size is None or self.size == (w, h):
            return self
        w0, h0 = self.size
        sx, sy = w / w0, h / h0
        if abs(sx * h0 - h) > 1.0 or abs(sy * w0 - w) > 1.0:
            raise ValueError(f"{self._where()}the image is {w} x {h} but the camera file is for {w0} x {h0} "
                             "(another aspect ratio: not a resized image)")
        s = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        c = self.calibration
        extra = {k: (s @ v if re.fullmatch(r"P\d", k) else v) for k, v in c.extra.items()}
        calib = Calibration(P2=s @ c.P2, R0_rect=c.R0_rect, Tr_cam_to_road=c.Tr_cam_to_road,
                            extra=extra, source=c.source)
        return Camera(calib, s @ self.K, self.distortion, self.rectification, (w, h), self.source)

    def undistorter(self, size: tuple[int, int]) -> Undistorter:
        """The :class:`Undistorter` of images of ``size = (W, H)``; made once per size and kept."""
        key = _check_size(size, "image size")
        if key not in self._undistorters:
            self._undistorters[key] = Undistorter(self.for_size(key), key)
        return self._undistorters[key]


class Undistorter:
    """Undistortion of one image size: OpenCV's maps, computed once (see the module docstring).

    ``calibration`` is the pinhole camera of the output; ``valid`` the output
    pixels whose source lies inside the image (``None``: all of them).
    """

    def __init__(self, camera: Camera, size: tuple[int, int]):
        import cv2

        w, h = _check_size(size, "image size")
        camera = camera.for_size((w, h))
        self.camera, self.size = camera, (w, h)
        self.calibration = camera.calibration
        self.map_x: np.ndarray | None = None
        self.map_y: np.ndarray | None = None
        self.depth_factor: np.ndarray | None = None
        self.valid: np.ndarray | None = None
        if camera.is_pinhole:
            return
        _check_radial(camera, (w, h))
        new_k = camera.calibration.P2[:, :3]
        self.map_x, self.map_y = cv2.initUndistortRectifyMap(
            camera.K, camera.distortion, camera.rectification, new_k, (w, h), cv2.CV_32FC1)
        inside = (self.map_x >= -0.5) & (self.map_x <= w - 0.5) & (self.map_y >= -0.5) & (self.map_y <= h - 0.5)
        _check_monotonic(self.map_x, self.map_y, inside, camera._where())
        self.valid = inside
        self._depth_plan = _depth_plan(self.map_x, self.map_y, inside, (w, h))
        if not np.array_equal(camera.rectification, np.eye(3)):
            # z' = z / (R^T (x', y', 1))_z: the same point's depth in the rectified frame.
            xs = (np.arange(w) - new_k[0, 2]) / new_k[0, 0]
            ys = (np.arange(h) - new_k[1, 2]) / new_k[1, 1]
            r = camera.rectification
            dz = r[0, 2] * xs[None, :] + r[1, 2] * ys[:, None] + r[2, 2]
            self.depth_factor = np.where(dz > 0, 1.0 / np.where(dz > 0, dz, 1.0), 0.0).astype(np.float32)

    @property
    def is_identity(self) -> bool:
        """True where images pass through unchanged."""
        return self.map_x is None

    def _check(self, image: np.ndarray, name: str, channels: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(image)
        w, h = self.size
        ok = a.shape[:2] == (h, w) and (a.ndim == 2 and 0 in channels or a.ndim == 3 and a.shape[2] in channels)
        if not ok:
            raise ValueError(f"{name} must be {h} x {w}" + (" x 3" if 0 not in channels else "")
                             + f" (the undistorter's size), got shape {a.shape}")
        return a

    def rgb(self, image: np.ndarray) -> np.ndarray:
        """``image`` (H x W x 3 or H x W) undistorted, bilinear; 0 where the source is outside."""
        import cv2

        a = self._check(image, "image", (0, 1, 3, 4))
        if self.map_x is None:
            return a
        return cv2.remap(a, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` (H x W, metres, 0 = none) undistorted, float32; see :data:`DEPTH_EDGE_RATIO`."""
        d = self._check(depth, "depth", (0,))
        if self.map_x is None:
            return d
        d = np.nan_to_num(np.asarray(d, np.float32), nan=0.0, posinf=0.0, neginf=0.0).ravel()
        d = np.where(d > 0, d, np.float32(0.0))
        plan = self._depth_plan
        corners = d[plan.corners]                                  # 4 x H x W
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        smooth = plan.interior & (lo > 0) & (hi <= DEPTH_EDGE_RATIO * lo)
        inv = np.divide(1.0, corners, out=np.zeros_like(corners), where=corners > 0)
        with np.errstate(divide="ignore"):
            linear = np.float32(1.0) / (plan.weights * inv).sum(axis=0)
        out = np.where(smooth, linear, np.where(plan.inside, d[plan.nearest], np.float32(0.0)))
        out = out.astype(np.float32, copy=False)
        if self.depth_factor is not None:
            out *= self.depth_factor
        return out


@dataclass(frozen=True)
class _DepthPlan:
    """Where each output pixel reads the depth map: its four source neighbours and weights, its nearest."""

    corners: np.ndarray    # 4 x H x W flat indices (top-left, top-right, bottom-left, bottom-right)
    weights: np.ndarray    # 4 x H x W float32 bilinear weights
    interior: np.ndarray   # H x W: all four neighbours inside the image
    nearest: np.ndarray    # H x W flat index of the nearest source pixel
    inside: np.ndarray     # H x W: the nearest source pixel is inside the image


def _depth_plan(map_x: np.ndarray, map_y: np.ndarray, inside: np.ndarray, size: tuple[int, int]) -> _DepthPlan:
    w, h = size
    mx, my = map_x.astype(np.float64), map_y.astype(np.float64)
    x0, y0 = np.floor(mx).astype(np.int64), np.floor(my).astype(np.int64)
    ax, ay = (mx - x0).astype(np.float32), (my - y0).astype(np.float32)
    interior = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    xc, yc = np.clip(x0, 0, max(w - 2, 0)), np.clip(y0, 0, max(h - 2, 0))
    x1, y1 = np.minimum(xc + 1, w - 1), np.minimum(yc + 1, h - 1)
    corners = np.stack([yc * w + xc, yc * w + x1, y1 * w + xc, y1 * w + x1])
    weights = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay])
    nx = np.clip(np.floor(mx + 0.5).astype(np.int64), 0, w - 1)
    ny = np.clip(np.floor(my + 0.5).astype(np.int64), 0, h - 1)
    return _DepthPlan(corners, weights, interior, ny * w + nx, inside)


def _check_size(size, name: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
        if (w, h) != tuple(size):
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (width, height) whole numbers, got {size!r}") from None
    if w < 1 or h < 1:
        raise ValueError(f"{name} must be positive, got {w} x {h}")
    return w, h


def _check_radial(camera: Camera, size: tuple[int, int]) -> None:
    """The radial function ``r * (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + ...)`` increases over the image."""
    k = np.zeros(8)
    dist = camera.distortion[:8]
    k[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    w, h = size
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    xs = (np.array([-0.5, w - 0.5]) - cx) / fx
    ys = (np.array([-0.5, h - 0.5]) - cy) / fy
    r_image = float(np.sqrt((np.abs(xs).max()) ** 2 + (np.abs(ys).max()) ** 2))  # distorted radius of a corner
    r = np.linspace(0.0, 20.0 * r_image + 1.0, 200001)
    r2 = r * r
    den = 1 + k4 * r2 + k5 * r2 ** 2 + k6 * r2 ** 3
    g = np.where(den > 0, r * (1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3) / np.where(den > 0, den, 1.0), -np.inf)
    reach = np.nonzero(g >= r_image)[0]
    end = int(reach[0]) if reach.size else g.size - 1
    rising = np.diff(g[: end + 1]) > 0
    if not reach.size or not rising.all():
        stop = float(r[int(np.argmin(rising))]) if not rising.all() else float(r[-1])
        raise ValueError(f"{camera._where()}the distortion folds the image: its radial function stops increasing "
                         f"at normalised radius {stop:.3g}, before the image's corners (radius {r_image:.3g}); "
                         "check distortion_coefficients")


def _check_monotonic(map_x: np.ndarray, map_y: np.ndarray, inside: np.ndarray, where: str) -> None:
    """Source columns increase along every row and source rows down every column, where they land inside."""
    row_pairs = inside[:, 1:] & inside[:, :-1]
    col_pairs = inside[1:, :] & inside[:-1, :]
    bad_x = row_pairs & ~(np.diff(map_x, axis=1) > 0)
    bad_y = col_pairs & ~(np.diff(map_y, axis=0) > 0)
    for bad in (bad_x, bad_y):
        if bad.any():
            r, c = (int(v) for v in np.argwhere(bad)[0])
            raise ValueError(f"{where}the distortion folds the image: the undistortion map is not monotonic "
                             f"(near pixel row {r}, column {c}); check distortion_coefficients")


# --------------------------------------------------------------------------- reading


def read_camera(path: PathLike) -> Camera:
    """The :class:`Camera` of a KITTI, ROS, OpenCV or plain camera file (see the module docstring).

    ``FileNotFoundError`` for a missing file; ``ValueError`` naming the file
    and the missing or bad field otherwise.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such camera file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (a camera file is KITTI, ROS or OpenCV YAML/XML, "
                         "or plain numbers)") from None
    body = text.lstrip("\ufeff").lstrip()
    if not body:
        raise ValueError(f"{path}: empty camera file")
    if body.startswith("<") or body.startswith("%YAML:"):
        return _from_fields(_read_filestorage(path, text), path, "OpenCV")
    tokens = re.sub(r"#.*", "", body).split()
    if tokens and all(_is_number(t) for t in tokens):
        return _from_plain([float(t) for t in tokens], path)
    if re.search(r"^\s*P2\s*:", text, re.MULTILINE) and not re.search(r"^\s*P2\s*:\s*[\[{]", text, re.MULTILINE):
        calib = Calibration.from_file(path)
        return Camera(calib, calib.K, np.zeros(5), np.eye(3), None, str(path))
    return _from_fields(_parse_yaml(text, path), path, "ROS")


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def _from_plain(values: list[float], path: Path) -> Camera:
    if not 4 <= len(values) <= 9:
        raise ValueError(f"{path}: a plain camera file holds fx fy cx cy [k1 k2 p1 p2 k3] (4 to 9 numbers), "
                         f"got {len(values)}")
    if not all(np.isfinite(values)):
        raise ValueError(f"{path}: non-finite value in fx fy cx cy [k1 k2 p1 p2 k3]")
    fx, fy, cx, cy = values[:4]
    k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = np.zeros(5)
    dist[: len(values) - 4] = values[4:]
    return _make(path, k, dist, None, None, None)


def _make(path: Path, k: np.ndarray, dist: np.ndarray, rect: np.ndarray | None, proj: np.ndarray | None,
          size: tuple[int, int] | None) -> Camera:
    where = f"{path}: "
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise ValueError(f"{where}camera_matrix has focal lengths fx={k[0, 0]:g}, fy={k[1, 1]:g}; "
                         "both must be positive")
    if not (k[2, 0] == 0 and k[2, 1] == 0 and k[1, 0] == 0 and k[2, 2] == 1):
        raise ValueError(f"{where}camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
    if proj is None or not np.any(proj):
        proj = np.hstack([k, np.zeros((3, 1))])
        proj[0, 1] = 0.0
    elif proj[0, 1] != 0:
        raise ValueError(f"{where}projection_matrix has skew {proj[0, 1]:g}; a pinhole without skew is needed")
    if not (proj[0, 0] > 0 and proj[1, 1] > 0):
        raise ValueError(f"{where}projection_matrix has focal lengths fx={proj[0, 0]:g}, fy={proj[1, 1]:g}; "
                         "both must be positive")
    rect = np.eye(3) if rect is None or not np.any(rect) else rect
    if np.abs(rect @ rect.T - np.eye(3)).max() > 1e-3 or np.linalg.det(rect) <= 0:
        raise ValueError(f"{where}rectification_matrix is not a rotation")
    calib = Calibration(P2=proj, R0_rect=np.eye(3), source=str(path))
    cam = Camera(calib, k, dist, rect, size, str(path))
    if size is not None and not cam.is_pinhole:
        cam.undistorter(size)  # refuses distortion that folds the image now, not at the first frame
    return cam


# Field names: the camera_calibration_parsers file, the CameraInfo message (ROS 1), ROS 2.
_FIELDS = {
    "K": ("camera_matrix", "K", "k"),
    "D": ("distortion_coefficients", "D", "d"),
    "R": ("rectification_matrix", "R", "r"),
    "P": ("projection_matrix", "P", "p"),
    "width": ("image_width", "width"),
    "height": ("image_height", "height"),
    "model": ("distortion_model",),
}


def _field(fields: dict[str, Any], what: str) -> tuple[str | None, Any]:
    for name in _FIELDS[what]:
        if name in fields:
            return name, fields[name]
    return None, None


def _matrix(value: Any, name: str, shape: tuple[int, int] | None, path: Path) -> np.ndarray:
    """A matrix field: an array, a ``{rows, cols, data}`` map (ROS, OpenCV) or a flat list."""
    rows = cols = None
    if isinstance(value, dict):
        if "data" not in value:
            raise ValueError(f"{path}: {name} has no data")
        rows, cols, value = value.get("rows"), value.get("cols"), value["data"]
    if value is None:
        value = []
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {name} must hold numbers, got {value!r}"[:200]) from None
    if rows is not None and cols is not None:
        try:
            r, c = int(float(rows)), int(float(cols))
            m = m.reshape(r, c)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: {name} says {rows} x {cols} but holds {m.size} values"
                             .replace(".0 x", " x").replace(".0 but", " but")) from None
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{path}: {name} has non-finite values")
    if shape is not None:
        if m.size != shape[0] * shape[1]:
            raise ValueError(f"{path}: {name} needs {shape[0]} x {shape[1]} values, got {m.size}")
        m = m.reshape(shape)
    return m


def _from_fields(fields: dict[str, Any], path: Path, kind: str) -> Camera:
    if not isinstance(fields, dict):
        raise ValueError(f"{path}: not a {kind} camera file (no fields)")
    kname, kval = _field(fields, "K")
    if kname is None:
        have = ", ".join(list(fields)[:8]) or "nothing"
        raise ValueError(f"{path}: missing camera_matrix (or K): no intrinsics in this {kind} camera file "
                         f"(has: {have})")
    k = _matrix(kval, kname, (3, 3), path)
    if not np.any(k):
        raise ValueError(f"{path}: {kname} is all zeros: the camera is not calibrated")
    dname, dval = _field(fields, "D")
    dist = np.zeros(5) if dname is None else _matrix(dval, dname, None, path).ravel()
    if dist.size == 0:
        dist = np.zeros(5)
    mname, model = _field(fields, "model")
    if model not in (None, "") and model not in DISTORTION_MODELS:
        raise ValueError(f"{path}: distortion_model {model!r} is not supported (one of {', '.join(DISTORTION_MODELS)})")
    if dist.size not in DISTORTION_LENGTHS:
        raise ValueError(f"{path}: {dname} has {dist.size} coefficients; OpenCV's model takes "
                         f"{', '.join(map(str, DISTORTION_LENGTHS))} (k1 k2 p1 p2 [k3 ...])")
    rname, rval = _field(fields, "R")
    rect = None if rname is None else _matrix(rval, rname, (3, 3), path)
    pname, pval = _field(fields, "P")
    proj = None if pname is None else _matrix(pval, pname, (3, 4), path)
    size = None
    wname, wval = _field(fields, "width")
    hname, hval = _field(fields, "height")
    if (wname is None) != (hname is None):
        raise ValueError(f"{path}: has {wname or hname} but not {'image_height' if hname is None else 'image_width'}")
    if wname is not None:
        try:
            w, h = float(wval), float(hval)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: {wname} and {hname} must be whole numbers, got {wval!r}, {hval!r}") from None
        if not (w == int(w) and h == int(h)):
            raise ValueError(f"{path}: {wname} and {hname} must be whole numbers, got {wval!r}, {hval!r}")
        if w > 0 and h > 0:
            size = (int(w), int(h))
        elif not (w == 0 and h == 0):  # 0 x 0: ROS's "not set"
            raise ValueError(f"{path}: {wname} x {hname} is {w:g} x {h:g}; both must be positive")
    return _make(path, k, dist, rect, proj, size)


def _read_filestorage(path: Path, text: str) -> dict[str, Any]:
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        ok = fs.isOpened()
    except (cv2.error, SystemError) as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file ({first[:160]})") from None
    if not ok:
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        root = fs.root()
        if not root.isMap():
            raise ValueError(f"{path}: not a camera file (no fields at the top level)")
        return {key: _node_value(root.getNode(key)) for key in root.keys()}
    except (cv2.error, SystemError) as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file ({first[:160]})") from None
    finally:
        fs.release()


def _node_value(node) -> Any:
    if node.isMap():
        m = node.mat()
        if m is not None:
            return np.asarray(m, np.float64)
        return {k: _node_value(node.getNode(k)) for k in node.keys()}
    if node.isSeq():
        return [_node_value(node.at(i)) for i in range(node.size())]
    if node.isInt() or node.isReal():
        return node.real()
    if node.isString():
        return node.string()
    return None


# --------------------------------------------------------------------------- a YAML subset (ROS files)


def _parse_yaml(text: str, path: Path) -> dict[str, Any]:
    """The block mappings, block and flow sequences and flow maps of ROS camera files (no PyYAML needed)."""
    lines: list[tuple[int, str, int]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw).rstrip()
        stripped = line.strip()
        if not stripped or stripped.startswith("%"):
            continue
        if stripped in ("---", "..."):
            if lines:
                break  # the first document only (rostopic echo ends each message with ---)
            continue
        if "\t" in line[: len(line) - len(line.lstrip())]:
            raise ValueError(f"{path}:{lineno}: tab in indentation (YAML indents with spaces)")
        lines.append((len(line) - len(line.lstrip()), stripped, lineno))
    pos = 0

    def parse_block(indent: int) -> Any:
        nonlocal pos
        if pos >= len(lines):
            return None
        ind, s, lineno = lines[pos]
        if s.startswith("- ") or s == "-":
            out_list: list[Any] = []
            while pos < len(lines) and lines[pos][0] == ind and (lines[pos][1].startswith("- ") or lines[pos][1] == "-"):
                item = lines[pos][1][1:].strip()
                pos += 1
                if item:
                    out_list.append(_scalar_or_flow(item, path, lines[pos - 1][2]))
                else:
                    out_list.append(parse_block(ind + 1) if pos < len(lines) and lines[pos][0] > ind else None)
            return out_list
        out: dict[str, Any] = {}
        while pos < len(lines) and lines[pos][0] == ind:
            _, s, lineno = lines[pos]
            key, sep, rest = s.partition(":")
            if not sep or (rest and not rest.startswith(" ")):
                raise ValueError(f"{path}:{lineno}: expected 'key: value', got {s!r}")
            key, rest = key.strip().strip("'\""), rest.strip()
            if rest.startswith("!!"):  # a tag (OpenCV's !!opencv-matrix): the value follows
                rest = rest.partition(" ")[2].strip()
            pos += 1
            if rest and rest[0] in "[{" and not _balanced(rest):
                while pos < len(lines) and not _balanced(rest):
                    rest += " " + lines[pos][1]
                    pos += 1
            if rest:
                out[key] = _scalar_or_flow(rest, path, lineno)
            elif pos < len(lines) and (lines[pos][0] > ind or lines[pos][0] == ind and lines[pos][1].startswith("-")):
                out[key] = parse_block(lines[pos][0])
            else:
                out[key] = None
        if pos < len(lines) and lines[pos][0] > ind:
            raise ValueError(f"{path}:{lines[pos][2]}: unexpected indentation")
        return out

    result = parse_block(lines[0][0]) if lines else {}
    if pos < len(lines):
        raise ValueError(f"{path}:{lines[pos][2]}: unexpected indentation")
    if not isinstance(result, dict):
        raise ValueError(f"{path}: not a camera file (a YAML mapping of fields is expected)")
    return result


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _balanced(s: str) -> bool:
    return s.count("[") + s.count("{") == s.count("]") + s.count("}")


def _scalar_or_flow(s: str, path: Path, lineno: int) -> Any:
    s = s.strip()
    if s.startswith("[") or s.startswith("{"):
        value, rest = _flow(s, 0, path, lineno)
        if s[rest:].strip():
            raise ValueError(f"{path}:{lineno}: unexpected text after {s[:rest]!r}")
        return value
    return _scalar(s)


def _scalar(s: str) -> Any:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    try:
        return float(s)
    except ValueError:
        return s


def _flow(s: str, i: int, path: Path, lineno: int) -> tuple[Any, int]:
    """A flow sequence ``[a, b]`` or map ``{k: v}`` starting at ``s[i]``; (value, index after it)."""
    close = "]" if s[i] == "[" else "}"
    items: list[Any] = []
    mapping: dict[str, Any] = {}
    i += 1
    token = ""
    while i < len(s):
        ch = s[i]
        if ch in "[{":
            value, i = _flow(s, i, path, lineno)
            token = value  # type: ignore[assignment]
            continue
        if ch in ",]}":
            if ch not in (",", close):
                raise ValueError(f"{path}:{lineno}: mismatched brackets in {s!r}"[:200])
            item = token if not isinstance(token, str) else token.strip()
            if close == "}":
                if isinstance(item, str) and item:
                    key, _, val = item.partition(":")
                    mapping[key.strip().strip("'\"")] = _scalar(val)
                elif isinstance(item, tuple):
                    mapping[item[0]] = item[1]
            elif not (isinstance(item, str) and item == "" and ch == close and not items):
                items.append(_scalar(item) if isinstance(item, str) else item)
            token = ""
            i += 1
            if ch == close:
                return (mapping if close == "}" else items), i
            continue
        if ch == ":" and close == "}" and isinstance(token, str) and i + 1 < len(s) and s[i + 1] in " [{":
            key = token.strip().strip("'\"")
            j = i + 1
            while j < len(s) and s[j] == " ":
                j += 1
            if j < len(s) and s[j] in "[{":
                value, i = _flow(s, j, path, lineno)
                token = (key, value)  # type: ignore[assignment]
                continue
        if isinstance(token, str):
            token += ch
        i += 1
    raise ValueError(f"{path}:{lineno}: unclosed {s[0]!r} in {s!r}"[:200])


# --------------------------------------------------------------------------- writing (tests, conversions)


def write_ros_yaml(path: PathLike, K: np.ndarray, size: tuple[int, int], distortion=None,
                   P: np.ndarray | None = None, R: np.ndarray | None = None) -> None:
    """Write a ROS ``camera_info`` YAML (``camera_calibration_parsers``' layout), numbers round-trip exact."""
    from .io import atomic_path

    dist = np.zeros(5) if distortion is None else np.asarray(distortion, np.float64).ravel()
    p = np.hstack([np.asarray(K, np.float64), np.zeros((3, 1))]) if P is None else np.asarray(P, np.float64)

    def mat(name: str, m: np.ndarray) -> str:
        m = np.atleast_2d(np.asarray(m, np.float64))
        data = ", ".join(repr(float(v)) for v in m.ravel())
        return f"{name}:\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  data: [{data}]\n"

    text = (f"image_width: {int(size[0])}\nimage_height: {int(size[1])}\ncamera_name: camera\n"
            + mat("camera_matrix", np.asarray(K)) + "distortion_model: "
            + ("plumb_bob" if dist.size <= 5 else "rational_polynomial") + "\n"
            + mat("distortion_coefficients", dist[None]) + mat("rectification_matrix", np.eye(3) if R is None else R)
            + mat("projection_matrix", p))
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)


def write_opencv_yaml(path: PathLike, K: np.ndarray, size: tuple[int, int], distortion=None) -> None:
    """Write an OpenCV ``FileStorage`` file (YAML, or XML for a ``.xml`` name) as ``calibrateCamera`` samples do."""
    import cv2

    path = Path(path)
    dist = np.zeros((1, 5)) if distortion is None else np.asarray(distortion, np.float64).reshape(1, -1)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # FileStorage picks the format by the suffix
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(size[0]))
        fs.write("image_height", int(size[1]))
        fs.write("camera_matrix", np.asarray(K, np.float64))
        fs.write("distortion_coefficients", dist)
    finally:
        fs.release()
    os.replace(tmp, path)

