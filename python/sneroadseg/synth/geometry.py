"""Analytic primitives and their exact ray intersections, in road coordinates.

Road coordinates (as in KITTI's ``Tr_cam_to_road``): X right, Y down, Z
forward, the road plane at Y = 0. Every primitive answers three questions for
a batch of rays ``o + t d`` (float64, ``n x 3``):

* ``intersect(o, d, t_min) -> (t, part)``: the nearest ``t > t_min`` where
  the ray meets the surface (``inf`` for a miss) and which piece of it was hit
  (a cylinder's side or cap, for instance);
* ``normal(p, part)``: the unit normal at hit points ``p`` (any orientation;
  :meth:`Scene.cast` turns it towards the ray's origin);
* ``residual(p, part)``: distance from ``p`` to the surface, which the tests
  use to prove that rendered depth is exact.

The road's shape is a :class:`Layout`: a centreline ``x_c(Z) = a Z^2 + b Z + c``
and lateral offsets ``s = X - x_c(Z)``. Curbs and walls are the surfaces
``s = const``; along a ray ``s`` is a quadratic in ``t``, so they are
intersected in closed form (and polished with one Newton step), never by
marching.

>>> import numpy as np
>>> sph = Sphere(material=1, center=(0.0, 0.0, 10.0), radius=1.0)
>>> t, _ = sph.intersect(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), 1e-9)
>>> float(t[0])
9.0
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

# Material ids. Hits carry them; textures and labels key on them.
SKY, ROAD, GRASS, GRAVEL, SIDEWALK, CURB, WALL = 0, 1, 2, 3, 4, 5, 6
CAR, WINDOW, PEDESTRIAN, SKIN, POLE, TRUNK, FOLIAGE, TIRE = 7, 8, 9, 10, 11, 12, 13, 14
MATERIAL_NAMES = ("sky", "road", "grass", "gravel", "sidewalk", "curb", "wall", "car",
                  "window", "pedestrian", "skin", "pole", "trunk", "foliage", "tire")

_INF = np.inf


# Products with 3-vectors and 3x3 matrices written out: ``v @ M`` on n x 3
# arrays goes through BLAS, whose threads (spinning on a busy machine) cost
# more than the arithmetic, and the explicit form does the same sums in the
# same order whatever the thread count.
def dot(v: np.ndarray, a) -> np.ndarray:
    """``v @ a`` for ``v``: n x 3, ``a``: 3."""
    return v[:, 0] * a[0] + v[:, 1] * a[1] + v[:, 2] * a[2]


def matmul(v: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``v @ M`` for ``v``: n x 3, ``M``: 3 x 3."""
    out = np.empty((v.shape[0], 3), np.result_type(v, M))
    for j in range(3):
        out[:, j] = v[:, 0] * M[0, j] + v[:, 1] * M[1, j] + v[:, 2] * M[2, j]
    return out


def solve_quadratic(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both real roots of ``a t^2 + b t + c`` (nan where none), stable also for ``a == 0``.

    Uses ``q = -(b + sign(b) sqrt(disc)) / 2``, roots ``q / a`` and ``c / q``:
    no cancellation, and ``c / q = -c / b`` is the linear root when ``a = 0``.
    """
    a = np.broadcast_to(a, np.shape(b))
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)  # nan where disc < 0
        q = -0.5 * (b + np.copysign(root, b))
        t1 = q / a
        t2 = c / q
    t1 = np.where(np.isfinite(t1), t1, np.nan)
    t2 = np.where(np.isfinite(t2), t2, np.nan)
    return t1, t2


def polish_roots(t: np.ndarray, a, b, c) -> np.ndarray:
    """One Newton step on ``a t^2 + b t + c`` (removes the last ulps of error)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        f = (a * t + b) * t + c
        df = 2.0 * a * t + b
        step = np.where(df != 0, f / df, 0.0)
    return np.where(np.isfinite(step), t - step, t)


def _nearest(t_min: float, *candidates: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Smallest candidate ``t > t_min`` among ``(t, ok)`` pairs, with the index of its pair."""
    t0, ok0 = candidates[0]
    best = np.where(ok0 & (t0 > t_min), t0, _INF)
    part = np.zeros(best.shape, np.int8)
    for k, (t, ok) in enumerate(candidates[1:], start=1):
        tk = np.where(ok & (t > t_min), t, _INF)
        closer = tk < best
        best = np.where(closer, tk, best)
        part[closer] = k
    return best, part


@dataclass
class Primitive:
    """Base class: a surface with a material and an optional bounding sphere for culling."""

    material: int
    tint: int = field(default=0, kw_only=True)  # which of the material's colours (car paint, plaster)

    @property
    def bound(self) -> np.ndarray | None:
        """Bounding spheres as a ``k x 4`` array of ``(cx, cy, cz, r)`` rows, or None (unbounded)."""
        return None

    def materials(self, p: np.ndarray, part: np.ndarray) -> np.ndarray:
        return np.full(len(p), self.material, np.int8)

    def tints(self, p: np.ndarray, part: np.ndarray) -> np.ndarray:
        return np.full(len(p), self.tint, np.int64)


# ---------------------------------------------------------------- road layout

@dataclass
class Layout:
    """The road's plan view: centreline ``x_c(Z) = a Z^2 + b Z + c`` and its width."""

    a: float = 0.0      # half the curvature (1/m)
    b: float = 0.0      # heading at Z = 0 (rad, small-angle slope dX/dZ)
    c: float = 0.0      # lateral position of the centreline at Z = 0 (m)
    width: float = 8.0  # road width (m)
    z_far: float = 300.0  # the ground ends here (beyond: sky)
    s_far: float = 80.0   # and this far to the sides

    def centre(self, z: np.ndarray) -> np.ndarray:
        return (self.a * z + self.b) * z + self.c

    def lateral(self, p: np.ndarray) -> np.ndarray:
        """Signed lateral offset ``s = X - x_c(Z)`` of points (road frame)."""
        return p[:, 0] - self.centre(p[:, 2])

    def heading(self, z: float) -> float:
        """Direction of the centreline at ``z`` (rad, positive towards +X)."""
        return float(np.arctan(2.0 * self.a * z + self.b))


@dataclass
class PlaneY(Primitive):
    """The horizontal plane ``Y = y0`` where ``keep(p)`` holds; ``shade(p)`` gives materials."""

    y0: float = 0.0
    keep: Callable[[np.ndarray], np.ndarray] | None = None
    shade: Callable[[np.ndarray], np.ndarray] | None = None

    def intersect(self, o, d, t_min):
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (self.y0 - o[:, 1]) / d[:, 1]
        ok = np.isfinite(t) & (t > t_min)
        if self.keep is not None and ok.any():
            idx = np.nonzero(ok)[0]
            p = o[idx if o.shape[0] > 1 else 0] + t[idx, None] * d[idx]
            ok[idx] = self.keep(np.atleast_2d(p))
        return np.where(ok, t, _INF), np.zeros(t.shape, np.int8)

    def normal(self, p, part):
        n = np.zeros((len(p), 3))
        n[:, 1] = -1.0
        return n

    def residual(self, p, part):
        return np.abs(p[:, 1] - self.y0)

    def materials(self, p, part):
        if self.shade is None:
            return super().materials(p, part)
        return self.shade(p)


@dataclass
class LateralSurface(Primitive):
    """The surface ``s(X, Z) = s0`` (perpendicular to the road plane) for ``Y in [y_top, y_bottom]``.

    With a curved centreline it is a parabolic cylinder, planar when ``a = 0``.
    Also limited to ``Z in [z_lo, z_hi]`` (a wall segment, a building front).
    """

    layout: Layout = field(default_factory=Layout)
    s0: float = 0.0
    y_top: float = -0.15
    y_bottom: float = 0.0
    z_lo: float = -_INF
    z_hi: float = _INF

    def _coeffs(self, o, d):
        L = self.layout
        ox, oz, dx, dz = o[:, 0], o[:, 2], d[:, 0], d[:, 2]
        A = -L.a * dz * dz
        B = dx - (2.0 * L.a * oz + L.b) * dz
        C = np.broadcast_to(ox - L.centre(oz) - self.s0, B.shape)
        return A, B, C

    def intersect(self, o, d, t_min):
        return self._solve(o, d, t_min), np.zeros(len(d), np.int8)

    def _solve(self, o, d, t_min):
        A, B, C = self._coeffs(o, d)
        if self.layout.a == 0.0:  # straight road: a plane, one linear root
            with np.errstate(invalid="ignore", divide="ignore"):
                roots = (-C / B,)
        else:
            roots = solve_quadratic(A, B, C)
        cands = []
        for t in roots:
            with np.errstate(invalid="ignore"):
                y = o[:, 1] + t * d[:, 1]
                z = o[:, 2] + t * d[:, 2]
                ok = (y >= self.y_top) & (y <= self.y_bottom) & (z >= self.z_lo) & (z <= self.z_hi)
            cands.append((t, ok))
        t, _ = _nearest(t_min, *cands)
        if len(roots) == 2:
            hit = np.nonzero(np.isfinite(t))[0]
            t[hit] = polish_roots(t[hit], A[hit], B[hit], C[hit])
        return t

    def normal(self, p, part):
        slope = 2.0 * self.layout.a * p[:, 2] + self.layout.b
        n = np.stack([np.ones(len(p)), np.zeros(len(p)), -slope], axis=1)
        return n / np.sqrt(1.0 + slope * slope)[:, None]

    def residual(self, p, part):
        slope = 2.0 * self.layout.a * p[:, 2] + self.layout.b
        return np.abs(self.layout.lateral(p) - self.s0) / np.sqrt(1.0 + slope * slope)

    @cached_property
    def bound(self):
        if not (np.isfinite(self.z_lo) and np.isfinite(self.z_hi)):
            return None
        z = np.linspace(self.z_lo, self.z_hi, 9)
        pts = np.stack([self.layout.centre(z) + self.s0, np.full(9, self.y_top), z], 1)
        pts = np.concatenate([pts, pts * [1, 0, 1] + [0, self.y_bottom, 0]])
        lo, hi = pts.min(0), pts.max(0)
        # The parabola bulges at most a (dz/2)^2 beyond the chords of the samples.
        sag = abs(self.layout.a) * ((self.z_hi - self.z_lo) / 16) ** 2
        return _spheres((lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2 + sag + 1e-6))


# ---------------------------------------------------------------- objects

def _spheres(center, radius) -> np.ndarray:
    """One bounding sphere, slightly inflated so that rounding can only make it larger."""
    return np.array([[*np.asarray(center, np.float64), float(radius) * (1 + 1e-9) + 1e-9]])


def _chain(p0, p1, cross: float, max_pieces: int = 8) -> np.ndarray:
    """Spheres covering the segment ``p0 -> p1`` swept by a disc of radius ``cross``.

    A tall pole or a long car inside one sphere would be tested against a
    large screen area; a chain of small spheres hugs it.
    """
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    length = float(np.linalg.norm(p1 - p0))
    k = int(min(max_pieces, max(1, np.ceil(length / max(2.0 * cross, 1e-6)))))
    piece = length / k
    centres = p0 + (np.arange(k)[:, None] + 0.5) / k * (p1 - p0)
    r = np.hypot(cross, piece / 2) * (1 + 1e-9) + 1e-9
    return np.column_stack([centres, np.full(k, r)])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


@dataclass
class Sphere(Primitive):
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0

    def intersect(self, o, d, t_min):
        w = np.broadcast_to(o - np.asarray(self.center, np.float64), d.shape)
        A = np.einsum("ij,ij->i", d, d)
        B = 2.0 * np.einsum("ij,ij->i", w, d)
        C = np.einsum("ij,ij->i", w, w) - self.radius ** 2
        t1, t2 = solve_quadratic(A, B, C)
        t, _ = _nearest(t_min, (t1, np.isfinite(t1)), (t2, np.isfinite(t2)))
        hit = np.nonzero(np.isfinite(t))[0]
        t[hit] = polish_roots(t[hit], A[hit], B[hit], C[hit])
        return t, np.zeros(len(d), np.int8)

    def normal(self, p, part):
        n = p - np.asarray(self.center)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def residual(self, p, part):
        return np.abs(np.linalg.norm(p - np.asarray(self.center), axis=1) - self.radius)

    @cached_property
    def bound(self):
        return _spheres(self.center, self.radius)


@dataclass
class Cylinder(Primitive):
    """A capped cylinder from ``base`` along the unit ``axis`` for ``height`` (parts: side, top, bottom)."""

    base: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (0.0, -1.0, 0.0)
    radius: float = 0.1
    height: float = 1.0
    cap_material: int | None = None

    def intersect(self, o, d, t_min):
        b, ax = np.asarray(self.base, np.float64), _unit(self.axis)
        w = np.broadcast_to(o - b, d.shape)
        wa, da = dot(w, ax), dot(d, ax)
        wp, dp = w - wa[:, None] * ax, d - da[:, None] * ax
        A = np.einsum("ij,ij->i", dp, dp)
        B = 2.0 * np.einsum("ij,ij->i", wp, dp)
        C = np.einsum("ij,ij->i", wp, wp) - self.radius ** 2
        cands = []
        for t in solve_quadratic(A, B, C):
            t = polish_roots(t, A, B, C)  # cylinders cover few rays: polish both roots
            with np.errstate(invalid="ignore"):
                h = wa + t * da
            cands.append((t, (h >= 0) & (h <= self.height)))
        for level in (self.height, 0.0):
            with np.errstate(invalid="ignore", divide="ignore"):
                t = (level - wa) / da
                r2 = np.einsum("ij,ij->i", wp + t[:, None] * dp, wp + t[:, None] * dp)
            cands.append((t, np.isfinite(t) & (r2 <= self.radius ** 2)))
        t, part = _nearest(t_min, *cands)
        part = np.where(part <= 1, 0, part - 1).astype(np.int8)  # 0 side, 1 top, 2 bottom
        return t, part

    def normal(self, p, part):
        b, ax = np.asarray(self.base, np.float64), _unit(self.axis)
        w = p - b
        radial = w - dot(w, ax)[:, None] * ax
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-300)
        cap = np.where(part[:, None] == 1, ax, -ax)
        return np.where(part[:, None] == 0, radial, cap)

    def residual(self, p, part):
        b, ax = np.asarray(self.base, np.float64), _unit(self.axis)
        w = p - b
        h = dot(w, ax)
        r = np.linalg.norm(w - h[:, None] * ax, axis=1)
        return np.where(part == 0, np.abs(r - self.radius),
                        np.where(part == 1, np.abs(h - self.height), np.abs(h)))

    def materials(self, p, part):
        m = np.full(len(p), self.material, np.int8)
        if self.cap_material is not None:
            m[part != 0] = self.cap_material
        return m

    @cached_property
    def bound(self):
        b, ax = np.asarray(self.base, np.float64), _unit(self.axis)
        return _chain(b, b + ax * self.height, self.radius)


@dataclass
class Box(Primitive):
    """An oriented box: ``center``, ``half`` extents, ``rotation`` (columns = local axes in road frame)."""

    center: tuple = (0.0, 0.0, 0.0)
    half: tuple = (1.0, 1.0, 1.0)
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def _local(self, p):
        return matmul(p - np.asarray(self.center), self.rotation)

    def intersect(self, o, d, t_min):
        ol = np.broadcast_to(self._local(o), d.shape)
        dl = matmul(d, self.rotation)
        h = np.asarray(self.half, np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            t1 = (-h - ol) / dl
            t2 = (h - ol) / dl
        lo, hi = np.fmin(t1, t2), np.fmax(t1, t2)
        # fmax/fmin skip the nan of 0/0 (a ray in a slab's plane); a ray parallel to a
        # slab and outside it misses.
        tn = np.fmax(np.fmax(lo[:, 0], lo[:, 1]), lo[:, 2])
        tf = np.fmin(np.fmin(hi[:, 0], hi[:, 1]), hi[:, 2])
        outside = (dl == 0) & (np.abs(ol) > h)
        ok = (tn <= tf) & ~(outside[:, 0] | outside[:, 1] | outside[:, 2])
        t, _ = _nearest(t_min, (tn, ok), (tf, ok))
        return t, np.zeros(len(d), np.int8)

    def _face(self, pl):
        return np.argmax(np.abs(pl) / np.asarray(self.half), axis=1)

    def normal(self, p, part):
        pl = self._local(p)
        face = self._face(pl)
        nl = np.zeros_like(pl)
        nl[np.arange(len(p)), face] = np.sign(pl[np.arange(len(p)), face])
        return matmul(nl, self.rotation.T)

    def residual(self, p, part):
        pl = self._local(p)
        face = self._face(pl)
        k = np.arange(len(p))
        return np.abs(np.abs(pl[k, face]) - np.asarray(self.half)[face])

    @cached_property
    def bound(self):
        h = np.asarray(self.half, np.float64)
        k = int(np.argmax(h))  # chain along the longest axis
        axis = self.rotation[:, k] * h[k]
        c = np.asarray(self.center, np.float64)
        return _chain(c - axis, c + axis, float(np.linalg.norm(np.delete(h, k))))


def yaw_rotation(yaw: float) -> np.ndarray:
    """Rotation about the road's Y axis: local x (length) points at ``yaw`` from +Z towards +X."""
    c, s = np.cos(yaw), np.sin(yaw)
    # columns: local x = width axis, local y = road Y, local z = length axis
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
