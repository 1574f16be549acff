"""NumPy/SciPy references of the densification kernel, written for clarity.

``densify_reference`` follows the C++ kernel step by step with SciPy's
Qhull Delaunay triangulation: one point per pixel (smallest depth), the
triangle holding each pixel centre (``Delaunay.find_simplex``), barycentric
weights, then the same optional filters (long triangles, top clip). With
both filters off it is ``scipy.interpolate.griddata`` on the reduced points
(``griddata_reference`` calls that directly; the benchmark times it).

Needs SciPy (a test/benchmark dependency, not a runtime one).

>>> import numpy as np
>>> u = np.array([0.0, 9.0, 0.0, 9.0]); v = np.array([0.0, 0.0, 9.0, 9.0])
>>> d = densify_reference(u, v, 10.0 + u, (10, 10))
>>> float(d[4, 4])
14.0
"""
from __future__ import annotations

import numpy as np


def reduce_points(u, v, z, shape, margin=0):
    """Points in the image (grown by ``margin``) with valid depth, one per pixel (the smallest z;
    ties: the first given), in row-major pixel order."""
    h, w = shape
    gh, gw = h + 2 * margin, w + 2 * margin
    u, v, z = (np.asarray(a, np.float64) for a in (u, v, z))
    ok = np.isfinite(u) & np.isfinite(v) & np.isfinite(z) & (z > 1e-6) & (z < 1e6)
    tu, tv = u + (0.5 + margin), v + (0.5 + margin)
    ok &= (tu >= 0) & (tu < gw) & (tv >= 0) & (tv < gh)
    idx = np.nonzero(ok)[0]
    pix = np.floor(tv[idx]).astype(np.int64) * gw + np.floor(tu[idx]).astype(np.int64)
    order = np.lexsort((idx, z[idx], pix))          # by pixel, then depth, then input order
    first = np.r_[True, pix[order][1:] != pix[order][:-1]]
    keep = idx[order][first]                        # ascending pixel = row-major order
    return u[keep], v[keep], z[keep]


def top_rows(u, v, shape, window, margin=0):
    """Per image column: the smallest pixel row holding a point within +-window columns
    (rows and columns of the grown grid count; H + margin if none)."""
    h, w = shape
    gw = w + 2 * margin
    rows = np.floor(np.asarray(v) + 0.5).astype(np.int64)
    cols = np.floor(np.asarray(u) + 0.5).astype(np.int64) + margin
    col_top = np.full(gw, h + margin, np.int64)
    np.minimum.at(col_top, cols, rows)
    top = col_top.copy()
    for d in range(1, window + 1):
        top[d:] = np.minimum(top[d:], col_top[:-d])
        top[:-d] = np.minimum(top[:-d], col_top[d:])
    return top[margin:margin + w]


def densify_reference(u, v, z, shape, method="linear", *, max_edge=None, top_window=None, margin=0):
    """Dense float32 depth (0 = none) like :func:`sneroadseg.depth.densify`, with SciPy."""
    from scipy.spatial import Delaunay, cKDTree

    h, w = shape
    pu, pv, pz = reduce_points(u, v, z, shape, margin)
    out = np.zeros((h, w), np.float32)
    pts = np.column_stack([pu, pv])
    if len(pts) < 3 or np.linalg.matrix_rank(pts - pts[0]) < 2:
        return out                                   # no triangle
    tri = Delaunay(pts)
    gy, gx = np.mgrid[0:h, 0:w]
    pix = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64)
    simplex = tri.find_simplex(pix)
    inside = simplex >= 0
    if max_edge is not None:
        corners = pts[tri.simplices]                 # ntri x 3 x 2
        edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
        short = edges.max(axis=1) <= max_edge
        inside &= short[np.maximum(simplex, 0)]
    if top_window is not None:
        top = top_rows(pu, pv, shape, top_window, margin)
        inside &= (gy.ravel() >= top[gx.ravel()])
    sel = np.nonzero(inside)[0]
    if method == "linear":
        s = simplex[sel]
        t = tri.transform[s]                          # barycentric transform per simplex
        b = np.einsum("nij,nj->ni", t[:, :2], pix[sel] - t[:, 2])
        bary = np.column_stack([b, 1.0 - b.sum(axis=1)])
        vals = np.einsum("ni,ni->n", bary, pz[tri.simplices[s]])
    elif method == "nearest":
        vals = pz[cKDTree(pts).query(pix[sel])[1]]
    else:
        raise ValueError(f"method must be 'linear' or 'nearest', got {method!r}")
    out.ravel()[sel] = vals.astype(np.float32)
    return out


def griddata_reference(u, v, z, shape, method="linear", margin=0):
    """``scipy.interpolate.griddata`` on the reduced points at every pixel centre (NaN -> 0).

    For ``"nearest"`` griddata fills everything; like the kernel, the result
    is kept only inside the points' convex hull (where linear is defined).
    """
    from scipy.interpolate import griddata

    h, w = shape
    pu, pv, pz = reduce_points(u, v, z, shape, margin)
    gy, gx = np.mgrid[0:h, 0:w]
    lin = griddata((pu, pv), pz, (gx, gy), method="linear")
    if method == "nearest":
        near = griddata((pu, pv), pz, (gx, gy), method="nearest")
        lin = np.where(np.isfinite(lin), near, np.nan)
    elif method != "linear":
        raise ValueError(f"method must be 'linear' or 'nearest', got {method!r}")
    return np.nan_to_num(lin, nan=0.0).astype(np.float32)


__all__ = ["reduce_points", "top_rows", "densify_reference", "griddata_reference"]
