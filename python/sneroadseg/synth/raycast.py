"""Nearest-hit ray casting over a list of primitives, with conservative culling.

Testing every ray against every object would cost most of the frame budget,
so rays are grouped into blocks of consecutive rays (a camera's rows, a
LiDAR's scan order, the shadow rays of neighbouring pixels are coherent).
Each block gets a bounding *cone*: every ray of the block starts inside a
sphere ``(co, Ro)`` and points within angle ``alpha`` of the axis ``dm``. A
convex cone contains every ray that starts inside it with a direction inside
it, so the cone with half-angle ``alpha`` whose apex is moved back by
``Ro / sin(alpha)`` (it then contains the origin sphere) contains all rays of
the block; for parallel rays the cone degenerates to a cylinder of radius
``Ro``. A primitive is intersected only with the rays of blocks whose cone
touches one of its bounding spheres (poles, trunks and cars get a chain of
small ones rather than one big one). Culling never changes a result, only
the cost; the test suite checks that against brute force.

>>> import numpy as np
>>> from sneroadseg.synth.geometry import Sphere
>>> d = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
>>> hits = cast_primitives([Sphere(7, (0.0, 0.0, 5.0), 1.0)], np.zeros(3), d)
>>> hits.t.tolist(), hits.prim.tolist()
([4.0, inf], [0, -1])
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

BLOCK = 64


class RayBlocks:
    """Bounding cones of blocks of ``BLOCK`` consecutive rays (see the module docstring)."""

    def __init__(self, o: np.ndarray, d: np.ndarray, block: int = BLOCK):
        n = len(d)
        self.n, self.block = n, block
        nb = -(-n // block)
        pad = nb * block - n
        if d.strides[0] == 0:  # one direction for all rays (shadow rays towards the sun)
            dm = np.repeat((d[0] / np.linalg.norm(d[0]))[None], nb, 0)
            cos_min = np.ones(nb)
        else:
            dn = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
            if pad:
                dn = np.concatenate([dn, np.repeat(dn[-1:], pad, 0)])
            D = dn.reshape(nb, block, 3)
            dm = D.sum(1)
            norm = np.linalg.norm(dm, axis=1, keepdims=True)
            dm = np.where(norm > 0, dm / np.where(norm > 0, norm, 1), [0.0, 0.0, 1.0])
            cos_min = np.einsum("bkj,bj->bk", D, dm).min(1)
        # Slightly widened so that rounding can only make the cone larger.
        self.alpha = np.arccos(np.clip(cos_min, -1.0, 1.0)) + 1e-7
        self.axis = dm
        if o.shape[0] == 1:
            self.co = np.repeat(o, nb, 0)
            self.ro = np.zeros(nb)
        else:
            origins = o if not pad else np.concatenate([o, np.repeat(o[-1:], pad, 0)])
            origins = origins.reshape(nb, block, 3)
            lo, hi = origins.min(1), origins.max(1)
            self.co = (lo + hi) / 2
            self.ro = np.linalg.norm(hi - lo, axis=1) / 2 * (1 + 1e-9) + 1e-9

        # Per-block constants of the cone test, shared by every primitive.
        self.sin_a, self.cos_a = np.sin(self.alpha), np.cos(self.alpha)
        self.wide = self.alpha >= np.pi / 2
        # How far the apex sits behind co; ro = back * sin(alpha) is used directly.
        self.back = self.ro / self.sin_a

    def touching(self, spheres: np.ndarray) -> np.ndarray:
        """For ``k x 4`` spheres ``(cx, cy, cz, r)``: ``k x nb`` bool, block's cone meets sphere.

        Computed from ``w = centre - co`` (not from the far-away apex) so that
        nearly parallel rays lose no precision: in the cone's half-plane the
        centre sits at axial ``l0 + back`` and radial ``perp = |w x axis|``.
        """
        wx, wy, wz = (spheres[:, j:j + 1] - self.co[:, j] for j in range(3))
        ax, ay, az = self.axis[:, 0], self.axis[:, 1], self.axis[:, 2]
        l0 = wx * ax + wy * ay + wz * az
        cx = wy * az - wz * ay
        cy = wz * ax - wx * az
        cz = wx * ay - wy * ax
        perp = np.sqrt(cx * cx + cy * cy + cz * cz)
        r = spheres[:, 3:4] * (1 + 1e-9) + 1e-9
        behind = (l0 + self.back) * self.cos_a + perp * self.sin_a < 0
        side = perp * self.cos_a - l0 * self.sin_a - self.ro
        dist = np.where(behind, np.hypot(l0 + self.back, perp), np.maximum(side, 0.0))
        # Rays only go forward: nothing wholly behind the origins' sphere is reachable.
        return self.wide | ((dist <= r) & (l0 >= -(r + self.ro)))

    def rays(self, blocks: np.ndarray) -> np.ndarray:
        """Indices of the rays of the given blocks (a bool mask over blocks)."""
        b = np.nonzero(blocks)[0]
        if b.size == 0:
            return b
        idx = (b[:, None] * self.block + np.arange(self.block)).ravel()
        return idx[idx < self.n]


@dataclass
class Hits:
    """Nearest hits of a batch of rays (arrays of length ``n``, float64 where real).

    ``t`` is the ray parameter (``point = origin + t * direction``; the
    distance when directions are unit; ``inf`` for a miss), ``point`` and
    ``normal`` (unit, facing the ray's origin; 0 for a miss) are in the
    frame the rays were given in (:func:`cast_primitives` leaves normals
    unoriented; :meth:`Scene.cast` orients them), ``material`` is a material id (0 = sky),
    ``freespace`` marks drivable road, ``prim``/``part`` name the primitive.
    """

    t: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    material: np.ndarray
    freespace: np.ndarray
    prim: np.ndarray
    part: np.ndarray
    tint: np.ndarray | None = None
    local_point: np.ndarray | None = None  # hit points in the primitives' frame (road)

    @property
    def hit(self) -> np.ndarray:
        return self.prim >= 0


def _take(a: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
    if idx is None or a.shape[0] == 1:
        return a
    return a[idx]


def cast_primitives(primitives, o: np.ndarray, d: np.ndarray, t_min: float = 1e-9,
                    road_material: int = 1, any_hit: bool = False) -> Hits:
    """Nearest hit of rays ``o + t d`` (``o``: 3 or n x 3, ``d``: n x 3) among ``primitives``.

    All in one frame (the primitives' own). See :class:`Hits` for the fields.
    With ``any_hit`` (shadow rays) a ray stops at the first primitive it
    meets, which need not be the nearest: only ``hit`` is meaningful then.
    """
    o = np.atleast_2d(np.asarray(o, np.float64))
    d = np.atleast_2d(np.asarray(d, np.float64))
    n = len(d)
    t = np.full(n, np.inf)
    prim = np.full(n, -1, np.int32)
    part = np.zeros(n, np.int8)
    if n == 0:
        return Hits(t=t, point=np.zeros((0, 3)), normal=np.zeros((0, 3)), material=np.zeros(0, np.int8),
                    freespace=np.zeros(0, bool), prim=prim, part=part, tint=np.zeros(0, np.int64))
    # All bounding spheres of all primitives against all blocks, in one pass.
    bounds = [p.bound for p in primitives]
    owner = np.concatenate([[k] * len(b) for k, b in enumerate(bounds) if b is not None] or [[]]).astype(int)
    touch = None
    if owner.size:
        blocks = RayBlocks(o, d)
        sph = np.concatenate([b for b in bounds if b is not None])
        touch = np.zeros((len(primitives), len(blocks.axis)), bool)
        np.logical_or.at(touch, owner, blocks.touching(sph))
    order: Sequence[int] = range(len(primitives))
    if any_hit:  # small, culled objects first: the big road surface then sees fewer open rays
        order = sorted(order, key=lambda k: bounds[k] is None)
    for k in order:
        p = primitives[k]
        idx = None
        if bounds[k] is not None:
            assert touch is not None  # a bounded primitive has spheres, so owner is not empty
            idx = blocks.rays(touch[k])
        if any_hit:
            idx = np.nonzero(prim < 0)[0] if idx is None else idx[prim[idx] < 0]
        if idx is not None and idx.size == 0:
            continue
        tk, pk = p.intersect(_take(o, idx), _take(d, idx), t_min)
        if idx is None:
            closer = tk < t
            t[closer], prim[closer], part[closer] = tk[closer], k, pk[closer]
        else:
            closer = tk < t[idx]
            sel = idx[closer]
            t[sel], prim[sel], part[sel] = tk[closer], k, pk[closer]
    normal = np.zeros((n, 3))
    material = np.zeros(n, np.int8)
    tint = np.zeros(n, np.int64)
    hit = np.nonzero(prim >= 0)[0]
    if any_hit:
        point = np.zeros((n, 3))
    else:  # dense (most rays hit): cheaper than a gather and a scatter
        point = o + np.where(prim >= 0, t, 0.0)[:, None] * d
        point[prim < 0] = 0.0
    if hit.size and not any_hit:
        # Group the hits by primitive with one sort (not one full scan per primitive).
        # (int16 keys let NumPy use its radix sort.)
        key = prim[hit].astype(np.int16 if len(primitives) < 32768 else np.int32)
        by_prim = hit[np.argsort(key, kind="stable")]
        counts = np.bincount(prim[hit], minlength=len(primitives))
        ends = np.cumsum(counts)
        for j in np.nonzero(counts)[0]:
            sel = by_prim[ends[j] - counts[j]:ends[j]]
            normal[sel] = primitives[j].normal(point[sel], part[sel])
            material[sel] = primitives[j].materials(point[sel], part[sel])
            tint[sel] = primitives[j].tints(point[sel], part[sel])
    return Hits(t=t, point=point, normal=normal, material=material,
                freespace=material == road_material, prim=prim, part=part, tint=tint)
