"""The road and everything along it as one primitive: ground, raised sidewalks, curbs, walls.

Intersecting each curb and wall piece separately costs a quadratic solve per
ray and piece. Treated together they are cheap and still exact:

* The ground (``Y = 0``) and each raised sidewalk (``Y = -h``) are planes:
  one division per ray, then the lateral offset ``s = X - x_c(Z)`` of the hit
  decides whether that plane exists there.
* A curb face ``s = +-w/2`` spans ``Y in [-h, 0]``, so a ray can meet it only
  while it is inside that height band, i.e. for ``t`` between its two plane
  hits. Along the ray ``s(t)`` is a quadratic; its range over that interval
  (end points and vertex) tells which rays cross the curb at all, and only
  those few get the quadratic solved.
* A wall side ``s = +-s_w`` is solved once per ray (not per segment); the Z of
  each root is looked up among that side's segments (``searchsorted``) and
  checked against the segment's height.

Parts: 0 ground, 1/2 raised left/right, 3/4 curb left/right, 5 + k wall
segment k (in the order of :attr:`RoadSurface.segments`).

>>> import numpy as np
>>> road = RoadSurface(material=1, layout=Layout(width=8.0),
...                    sides=(RoadSide(sign=-1), RoadSide(sign=1, raised=True, curb=0.15)))
>>> o = np.array([[0.0, -1.65, 0.0]]); d = np.array([[0.0, 0.1, 1.0], [0.25, 0.1, 1.0]])
>>> t, part = road.intersect(o, d, 1e-9)
>>> np.round(t, 6).tolist(), part.tolist()
([16.5, 16.0], [0, 4])
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import geometry as g
from .geometry import Layout, polish_roots, solve_quadratic

_INF = np.inf


@dataclass
class RoadSide:
    """One side of the road: ``sign`` -1 left, +1 right."""

    sign: int
    raised: bool = False        # a curb and a raised sidewalk (else road-level verge)
    curb: float = 0.0           # curb height (m)
    sidewalk: float = 0.0       # sidewalk width behind the curb (m)
    shoulder: float = 0.0       # gravel band of a road-level edge (m)
    verge: int = g.GRASS        # material further out
    wall: float | None = None   # lateral offset of the walls (m, positive)
    segments: list = field(default_factory=list)  # (z0, z1, height, tint), sorted, disjoint

    @property
    def base(self) -> float:
        return -self.curb if self.raised else 0.0


@dataclass
class RoadSurface(g.Primitive):
    layout: Layout = field(default_factory=Layout)
    sides: tuple = (RoadSide(-1), RoadSide(1))
    z_lo: float = -30.0

    @cached_property
    def segments(self) -> list[tuple[int, float, float, float, int]]:
        """All wall segments as (side sign, z0, z1, height, tint), left side first."""
        return [(s.sign, *seg) for s in self.sides if s.wall is not None for seg in s.segments]

    # -------------------------------------------------------------- helpers

    def _s_coeffs(self, o, d):
        L = self.layout
        A = -L.a * d[:, 2] * d[:, 2]
        B = d[:, 0] - (2.0 * L.a * o[:, 2] + L.b) * d[:, 2]
        C = np.broadcast_to(o[:, 0] - L.centre(o[:, 2]), B.shape)
        return A, B, C

    def _raised_at(self, s):
        left, right = self.sides
        half = self.layout.width / 2
        out = np.zeros(s.shape, bool)
        if left.raised:
            out |= s <= -half
        if right.raised:
            out |= s >= half
        return out

    def _in_z(self, z):
        return (z > self.z_lo) & (z < self.layout.z_far)

    def _roots(self, A, B, C):
        if self.layout.a == 0.0:
            with np.errstate(invalid="ignore", divide="ignore"):
                return (-C / B,), False
        return solve_quadratic(A, B, C), True

    # -------------------------------------------------------------- intersection

    def intersect(self, o, d, t_min):
        n = len(d)
        best = np.full(n, _INF)
        part = np.zeros(n, np.int8)

        def offer(t, ok, k, idx=None):
            tk = np.where(ok & (t > t_min), t, _INF)
            if idx is None:
                closer = tk < best
                best[closer] = tk[closer]
                part[closer] = k if np.isscalar(k) else k[closer]
            else:
                closer = tk < best[idx]
                best[idx[closer]] = tk[closer]
                part[idx[closer]] = k if np.isscalar(k) else k[closer]

        A, B, C = self._s_coeffs(o, d)
        with np.errstate(invalid="ignore", divide="ignore"):
            # Ground, sidewalks and curbs live in the layer Y in [y_lo, 0]: a ray from above
            # that does not go down never reaches it (the sky half of an image, shadow rays).
            y_lo = min([-s.curb for s in self.sides if s.raised] + [0.0])
            reach = ((d[:, 1] > 0) & (o[:, 1] < 0)) | (o[:, 1] >= y_lo)
            idx = np.nonzero(reach)[0]
            if idx.size:
                oi = o if o.shape[0] == 1 else o[idx]
                for t, ok, k in self._layer(oi, d[idx], A[idx], B[idx], C[idx], t_min):
                    offer(t, ok, k, idx)
            for side in self.sides:
                if side.wall is not None and side.segments:
                    t, k = self._wall(o, d, A, B, C, side, t_min)
                    offer(t, np.isfinite(t), k)
        return best, part

    def _layer(self, o, d, A, B, C, t_min):
        """Candidate hits ``(t, ok, part)`` with the ground, the raised sidewalks and the curbs."""
        L = self.layout
        half = L.width / 2
        oy, oz, dy, dz = o[:, 1], o[:, 2], d[:, 1], d[:, 2]
        t0 = -oy / dy
        s0 = (A * t0 + B) * t0 + C
        ok = np.isfinite(t0) & self._in_z(oz + t0 * dz) & (np.abs(s0) < L.s_far) & ~self._raised_at(s0)
        out = [(t0, ok, 0)]
        for j, side in enumerate(self.sides):
            if not side.raised:
                continue
            sg = side.sign
            th = (-side.curb - oy) / dy
            sh = (A * th + B) * th + C
            ok = np.isfinite(th) & self._in_z(oz + th * dz) & (sg * sh >= half) & (sg * sh < L.s_far)
            out.append((th, ok, 1 + j))
            out.append((self._curb(o, d, A, B, C, t0, th, side, t_min), True, 3 + j))
        return out

    def _curb(self, o, d, A, B, C, t0, th, side, t_min):
        """Nearest crossing of ``s = sign * w/2`` while the ray is inside the curb's height band."""
        target = side.sign * self.layout.width / 2
        inside = (o[:, 1] >= -side.curb) & (o[:, 1] <= 0.0)
        flat = d[:, 1] == 0
        ta = np.where(flat, np.where(inside, t_min, _INF), np.fmin(t0, th))
        tb = np.where(flat, np.where(inside, _INF, -_INF), np.fmax(t0, th))
        ta = np.maximum(ta, t_min)
        t = np.full(len(d), _INF)
        # The range of s(t) over [ta, tb]: its ends and, if inside, the vertex.
        sa = (A * ta + B) * ta + C
        sb = (A * tb + B) * tb + C
        lo, hi = np.fmin(sa, sb), np.fmax(sa, sb)
        if self.layout.a != 0.0:  # a curved edge: s(t) may turn inside the interval
            tv = -B / np.where(A != 0, 2 * A, 1.0)
            tv = np.clip(np.where(A != 0, tv, ta), ta, np.where(np.isfinite(tb), tb, ta))
            sv = (A * tv + B) * tv + C
            lo, hi = np.fmin(lo, sv), np.fmax(hi, sv)
        cand = (ta <= tb) & (((lo <= target) & (hi >= target)) | ~np.isfinite(tb))
        idx = np.nonzero(cand)[0]
        if idx.size == 0:
            return t
        a_, b_, c_ = A[idx], B[idx], C[idx] - target
        roots, quad = self._roots(a_, b_, c_)
        oi = o if o.shape[0] == 1 else o[idx]
        best = np.full(idx.size, _INF)
        for r in roots:
            if quad:
                r = polish_roots(r, a_, b_, c_)
            y = oi[:, 1] + r * d[idx, 1]
            z = oi[:, 2] + r * d[idx, 2]
            ok = (r > t_min) & (y >= -side.curb) & (y <= 0.0) & self._in_z(z)
            best = np.where(ok & (r < best), r, best)
        t[idx] = best
        return t

    def _wall(self, o, d, A, B, C, side, t_min):
        """Nearest hit of this side's wall segments: one solve, then a segment lookup per root."""
        first = [i for i, seg in enumerate(self.segments) if seg[0] == side.sign][0]
        segs = np.array([seg[1:4] for seg in self.segments if seg[0] == side.sign])
        z0, z1, height = segs[:, 0], segs[:, 1], segs[:, 2]
        c_ = C - side.sign * side.wall
        roots, quad = self._roots(A, B, c_)
        best = np.full(len(d), _INF)
        which = np.zeros(len(d), np.int8)
        for r in roots:
            y = o[:, 1] + r * d[:, 1]
            z = o[:, 2] + r * d[:, 2]
            k = np.clip(np.searchsorted(z0, z, side="right") - 1, 0, len(z0) - 1)
            ok = (r > t_min) & (z >= z0[k]) & (z <= z1[k]) & (y <= side.base) & (y >= side.base - height[k])
            closer = ok & (r < best)
            best[closer] = r[closer]
            which[closer] = 5 + first + k[closer]
        if quad:  # one Newton step on the chosen root only
            hit = np.nonzero(np.isfinite(best))[0]
            best[hit] = polish_roots(best[hit], A[hit], B[hit], c_[hit])
        return best, which

    # -------------------------------------------------------------- surface data

    def _target(self, part):
        """Lateral offset of the vertical surface of each (curb or wall) part."""
        half = self.layout.width / 2
        walls = np.array([sg * self.sides[0 if sg < 0 else 1].wall for sg, *_ in self.segments] or [0.0])
        return np.where(part == 3, -half, np.where(part == 4, half, walls[np.clip(part - 5, 0, len(walls) - 1)]))

    def normal(self, p, part):
        n = np.zeros((len(p), 3))
        n[:, 1] = -1.0
        vert = part >= 3
        if vert.any():
            slope = 2.0 * self.layout.a * p[vert, 2] + self.layout.b
            inv = 1.0 / np.sqrt(1.0 + slope * slope)
            n[vert] = np.stack([inv, np.zeros_like(inv), -slope * inv], axis=1)
        return n

    def residual(self, p, part):
        heights = np.array([0.0, self.sides[0].base, self.sides[1].base])
        res = np.abs(p[:, 1] - heights[np.clip(part, 0, 2)])
        vert = part >= 3
        slope = 2.0 * self.layout.a * p[:, 2] + self.layout.b
        lateral = np.abs(self.layout.lateral(p) - self._target(part)) / np.sqrt(1.0 + slope * slope)
        return np.where(vert, lateral, res)

    def materials(self, p, part):
        half = self.layout.width / 2
        s = self.layout.lateral(p)
        m = np.full(len(p), g.ROAD, np.int8)
        for j, side in enumerate(self.sides):
            off = side.sign * s - half  # how far beyond this edge
            ground = (part == 0) & (off >= 0)
            m[ground] = np.where(off[ground] < side.shoulder, g.GRAVEL, side.verge)
            top = part == 1 + j
            m[top] = np.where(off[top] < side.sidewalk, g.SIDEWALK, side.verge)
        m[(part == 3) | (part == 4)] = g.CURB
        m[part >= 5] = g.WALL
        return m

    def tints(self, p, part):
        tint = np.array([seg[4] for seg in self.segments] or [0], np.int64)
        return np.where(part >= 5, tint[np.clip(part - 5, 0, len(tint) - 1)], 0)
