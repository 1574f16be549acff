"""Angular error between normal maps, e_A of the SNE-RoadSeg+ paper.

A pixel counts where both maps hold a finite, non-zero normal (and ``mask``
is true). ``folded=True`` compares directions up to sign, ``arccos |<n, m>|``,
for estimators and ground truths that do not orient their normals.

>>> import numpy as np
>>> a = np.zeros((1, 2, 3), np.float32); a[0, :, 2] = -1
>>> b = a.copy(); b[0, 1] = (0, 1, 0)
>>> angular_error(a, b)
45.0
>>> angular_error(a, -a, folded=True)
0.0
"""
from __future__ import annotations

import numpy as np


def _check(n, n_ref, mask):
    n = np.asarray(n, dtype=np.float64)
    m = np.asarray(n_ref, dtype=np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"n must be H x W x 3, got shape {n.shape}")
    if m.shape != n.shape:
        raise ValueError(f"n_ref must have the shape of n {n.shape}, got {m.shape}")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != n.shape[:2]:
            raise ValueError(f"mask must be H x W {n.shape[:2]}, got {mask.shape}")
        mask = mask.astype(bool)
    return n, m, mask


def angular_error_map(n, n_ref, *, folded: bool = False, mask=None) -> np.ndarray:
    """Per-pixel angle in degrees (float32), NaN where either map is invalid or masked out."""
    n, m, mask = _check(n, n_ref, mask)
    ln, lm = np.linalg.norm(n, axis=2), np.linalg.norm(m, axis=2)
    valid = np.isfinite(ln) & np.isfinite(lm) & (ln > 0) & (lm > 0)
    if mask is not None:
        valid &= mask
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.einsum("hwc,hwc->hw", n, m) / (ln * lm)
    if folded:
        cos = np.abs(cos)
    deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.where(valid, deg, np.nan).astype(np.float32)


def angular_error(n, n_ref, *, folded: bool = False, mask=None) -> float:
    """Mean angle in degrees over pixels valid in both maps (NaN if there are none)."""
    n, m, mask = _check(n, n_ref, mask)
    ln, lm = np.linalg.norm(n, axis=2), np.linalg.norm(m, axis=2)
    valid = np.isfinite(ln) & np.isfinite(lm) & (ln > 0) & (lm > 0)
    if mask is not None:
        valid &= mask
    if not valid.any():
        return float("nan")
    cos = np.einsum("kc,kc->k", n[valid], m[valid]) / (ln[valid] * lm[valid])
    if folded:
        cos = np.abs(cos)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


def road_plane_deviation(n, depth, K, mask, *, max_depth: float = 40.0, keep: float = 0.8) -> float:
    """Mean angle (degrees) between normals and the plane fitted to the masked 3-D points.

    A measure for real depth, which has no ground-truth normals: the road is
    close to one plane, so the angle between each estimated normal on the
    road (``mask``, depth below ``max_depth`` metres) and the least-squares
    plane of those pixels' points says how well an estimator recovers it.
    The plane is the total least-squares fit, refitted once on the ``keep``
    fraction of points closest to the first fit (kerbs and ground-truth
    slop out). The road's own camber and grade keep the value above zero.
    Raises ``ValueError`` when fewer than 100 road pixels have depth.

    >>> import numpy as np
    >>> v, u = np.indices((60, 80), dtype=np.float64)
    >>> z = np.where(v > 31, 1.65 * 100 / np.maximum(v - 30, 1), 0)    # road, level camera
    >>> up = np.zeros((60, 80, 3), np.float32); up[..., 1] = -1
    >>> round(road_plane_deviation(up, z, (100.0, 100.0, 40.0, 30.0), z > 0), 6)
    0.0
    """
    from ._inputs import as_intrinsics

    fx, fy, u0, v0 = as_intrinsics(K)
    z = np.asarray(depth, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {z.shape}")
    n, _, mask = _check(n, n, mask)
    if n.shape[:2] != z.shape:
        raise ValueError(f"n must be {z.shape} x 3 like depth, got {n.shape}")
    if mask is None:
        raise ValueError("mask (the road pixels) is required")
    sel = mask & np.isfinite(z) & (z > 0) & (z < max_depth)
    if sel.sum() < 100:
        raise ValueError(f"only {int(sel.sum())} masked pixels with depth below {max_depth} m (need 100)")
    v, u = np.nonzero(sel)
    zz = z[sel]
    pts = np.stack([(u - u0) * zz / fx, (v - v0) * zz / fy, zz], 1)

    def fit(p):
        c = p.mean(0)
        return c, np.linalg.svd(p - c, full_matrices=False)[2][2]

    c, normal = fit(pts)
    dist = np.abs((pts - c) @ normal)
    c, normal = fit(pts[dist <= np.quantile(dist, keep)])
    if normal @ c > 0:                        # face the camera, like the estimates
        normal = -normal
    est = n[sel]
    ln = np.linalg.norm(est, axis=1)
    good = np.isfinite(ln) & (ln > 0)
    if not good.any():
        return float("nan")
    cos = (est[good] @ normal) / ln[good]
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
