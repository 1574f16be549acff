"""Dense depth maps from projected LiDAR points (C++ kernel ``_core.densify_points``).

Two methods over one Delaunay triangulation of the points in the image
plane (one point per pixel: the nearest one, so background seen by the
LiDAR past a foreground edge does not leak in):

- ``"linear"``: barycentric interpolation at each pixel centre inside a
  triangle, what ``scipy.interpolate.griddata(method="linear")`` does;
- ``"nearest"``: the depth of the nearest point, over the same coverage.

Coverage: inside the points' convex hull, minus triangles longer than
``max_edge`` pixels (off by default, as griddata), minus (``top_window``,
on by default) every pixel above the topmost point within ``top_window``
columns, so a hull chord never invents depth above the top beam. Outside
the coverage the map is 0 (KITTI's "no depth").

>>> import numpy as np
>>> u = np.array([0.0, 9.0, 0.0, 9.0]); v = np.array([0.0, 0.0, 9.0, 9.0])
>>> z = 10.0 + u                                   # a plane: linear is exact
>>> d = densify(u, v, z, (10, 10))
>>> float(d[4, 4]), float(d[9, 9])
(14.0, 19.0)
"""
from __future__ import annotations

import os
import warnings

import numpy as np

from .. import _core
from .velodyne import Projection, check_shape, project_file

METHODS = ("linear", "nearest")

#: Default margin (pixels) around the image whose points are triangulated
#: too, so that border pixels interpolate between measurements instead of
#: being lost: a little more than two beams apart at the bottom of a KITTI image.
MARGIN = 16

#: Default half-width (columns) of the top clip: wider than the gap between
#: neighbouring points of one beam (0.08-0.2 deg at fx ~ 720 is 1-2.5 px),
#: narrow enough that a chord over a 2-3 px dip adds nothing visible.
TOP_WINDOW = 4


def densify(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int], method: str = "linear", *,
            max_edge: float | None = None, top_window: int | None = TOP_WINDOW, margin: int = MARGIN,
            num_threads: int = 0) -> np.ndarray:
    """Dense ``H x W`` float32 depth (0 = none) from image points ``(u, v)`` with depth ``z``.

    ``u``, ``v`` are 0-based pixel coordinates (pixel centres at integers),
    ``z`` metres; points up to ``margin`` pixels outside the image take part
    in the triangulation (they cover the border), points further out are
    ignored, and so are points with non-finite values or ``z`` outside
    (1e-6, 1e6) m (with a ``RuntimeWarning``). ``max_edge`` (pixels)
    drops long triangles, e.g. across depth edges; ``top_window=None``
    turns the top clip off (then the coverage is griddata's). No points, or
    all of them on one line, give an all-zero map.

    >>> import numpy as np
    >>> d = densify(np.array([0.0, 4, 0]), np.array([0.0, 0, 4]), np.array([5.0, 5, 5]), (5, 5), "nearest")
    >>> int((d > 0).sum())                          # the triangle's 15 pixel centres
    15
    """
    return densify_stats(u, v, z, shape, method, max_edge=max_edge, top_window=top_window, margin=margin,
                         num_threads=num_threads)[0]


def densify_stats(u, v, z, shape, method: str = "linear", *, max_edge: float | None = None,
                  top_window: int | None = TOP_WINDOW, margin: int = MARGIN,
                  num_threads: int = 0) -> tuple[np.ndarray, dict]:
    """:func:`densify` and the kernel's counts (points in/invalid/outside/unique/skipped, triangles)."""
    h, w = check_shape(shape)
    u, v, z = (np.asarray(a) for a in (u, v, z))
    for name, a in (("u", u), ("v", v), ("z", z)):
        if a.ndim != 1:
            raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if not (u.shape == v.shape == z.shape):
        raise ValueError(f"u, v, z must have the same length, got {u.shape}, {v.shape}, {z.shape}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if max_edge is not None:
        try:  # float() of a huge int or a string raises; a bool is no length
            ok = not isinstance(max_edge, bool) and bool(np.isfinite(float(max_edge))) and float(max_edge) > 0
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(f"max_edge must be a positive number of pixels or None, got {max_edge!r:.60}")
    from .._checks import check_int, check_threads

    if top_window is not None:
        top_window = check_int(top_window, "top_window", 0, 1 << 20)
    margin = check_int(margin, "margin", 0, 1024)
    num_threads = check_threads(num_threads)
    depth, stats = _core.densify_points(u, v, z, width=w, height=h, method=method,
                                        max_edge=np.inf if max_edge is None else float(max_edge),
                                        top_window=-1 if top_window is None else int(top_window),
                                        margin=int(margin), num_threads=int(num_threads))
    if stats["points_invalid"]:
        warnings.warn(f"{stats['points_invalid']} points with non-finite coordinates or depth outside "
                      "(1e-6, 1e6) m were ignored", RuntimeWarning, stacklevel=3)
    return depth, stats


def densify_projection(proj: Projection, shape: tuple[int, int], method: str = "linear", **kwargs) -> np.ndarray:
    """:func:`densify` of a :class:`~sneroadseg.depth.velodyne.Projection`."""
    return densify(proj.u, proj.v, proj.z, shape, method, **kwargs)


def depth_from_velodyne(scan: str | os.PathLike, calib: str | os.PathLike, shape: tuple[int, int],
                        method: str = "linear", *, min_depth: float = 0.1, margin: int = MARGIN,
                        **kwargs) -> np.ndarray:
    """Dense depth in camera 2 from a KITTI ``.bin`` scan and its calib file (``shape`` = image ``(H, W)``).

    Points within ``margin`` pixels of the image take part (see :func:`densify`).
    Raises ``ValueError`` naming the file when no scan point lands in the image.
    """
    proj = project_file(scan, calib, shape, min_depth=min_depth, margin=margin)
    h, w = shape
    inside = (proj.u >= -0.5) & (proj.u < w - 0.5) & (proj.v >= -0.5) & (proj.v < h - 0.5)
    if not inside.any():
        raise ValueError(f"{scan}: no scan point projects into the {w} x {h} image")
    return densify_projection(proj, shape, method, margin=margin, **kwargs)


__all__ = ["densify", "densify_stats", "densify_projection", "depth_from_velodyne", "METHODS", "TOP_WINDOW",
           "MARGIN"]
