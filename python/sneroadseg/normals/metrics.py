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
