"""Argument checking shared by the C++-backed API and the NumPy reference.

Both implementations see exactly the same float32 depth and intrinsics, so
parity tests compare the estimators and nothing else.
"""
from __future__ import annotations

import numbers

import numpy as np

METHODS: tuple[str, ...] = (
    "sne_plus", "sne", "three_f2n_mean", "three_f2n_median", "plane_pca", "inverse_depth_fit")
KERNELS: tuple[str, ...] = ("central", "sobel", "scharr")
#: Largest window radius (the C++ 3F2N median keeps a window's candidates on the stack).
MAX_RADIUS = 10


def as_depth(depth, depth_scale: float | None = None) -> np.ndarray:
    """``depth`` as a C-contiguous ``H x W`` array in metres, float32 or float64.

    The estimators compute in this precision: float64 stays float64 (exact
    planes stay exact), every other float becomes float32 (the fast path).
    Integer depth (e.g. KITTI ``depth_u16`` millimetres) needs ``depth_scale``:
    metres = float32(value) / depth_scale.
    """
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise ValueError(f"depth must be a 2-D array (H x W), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"depth must not be empty, got shape {arr.shape}")
    if depth_scale is not None:
        if isinstance(depth_scale, bool) or not isinstance(depth_scale, numbers.Real):
            raise ValueError(f"depth_scale must be a number, got {depth_scale!r}")
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"depth_scale must be finite and > 0, got {depth_scale!r}")
    kind = arr.dtype.kind
    if kind in "iu":
        if depth_scale is None:
            raise ValueError(
                f"depth is {arr.dtype}: pass depth_scale (e.g. 1000 for millimetres) to convert it")
    elif kind != "f":
        raise ValueError(f"depth must be a float or integer array, got dtype {arr.dtype}")
    dtype = np.float64 if arr.dtype.kind == "f" and arr.dtype.itemsize >= 8 else np.float32
    with np.errstate(over="ignore", invalid="ignore"):
        # No copy where the input already is the estimator's type: it is only read.
        z = arr.astype(dtype, copy=False)
        if depth_scale is not None:
            z = z / dtype(depth_scale)
    return np.ascontiguousarray(z, dtype=dtype)


def as_intrinsics(K) -> tuple[float, float, float, float]:
    """``(fx, fy, u0, v0)`` from a 3x3 camera matrix (no skew) or four numbers."""
    try:
        k = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"K must be a 3x3 camera matrix or (fx, fy, u0, v0), got {K!r}") from None
    if k.shape == (3, 3):
        if not np.all(np.isfinite(k)):
            raise ValueError("K must be finite")
        if k[0, 1] != 0 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
            raise ValueError("K must be [[fx, 0, u0], [0, fy, v0], [0, 0, 1]] (no skew)")
        fx, fy, u0, v0 = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    elif k.shape == (4,):
        fx, fy, u0, v0 = k
    else:
        raise ValueError(f"K must have shape (3, 3) or (4,), got {k.shape}")
    if not (np.isfinite(fx) and fx > 0):
        raise ValueError(f"K: fx must be finite and > 0, got {fx}")
    if not (np.isfinite(fy) and fy > 0):
        raise ValueError(f"K: fy must be finite and > 0, got {fy}")
    if not (np.isfinite(u0) and np.isfinite(v0)):
        raise ValueError(f"K: u0 and v0 must be finite, got {u0}, {v0}")
    return float(fx), float(fy), float(u0), float(v0)


def check_options(method: str, kernel: str, radius: int, threads: int | None) -> int:
    """Validates the estimator options; returns the thread count for C++ (0 = default)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}; got {kernel!r}")
    if isinstance(radius, bool) or not isinstance(radius, numbers.Integral):
        raise ValueError(f"radius must be an integer, got {radius!r}")
    if not 1 <= radius <= MAX_RADIUS:
        raise ValueError(f"radius must be between 1 and {MAX_RADIUS}, got {radius}")
    if threads is None:
        return 0
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 0:
        raise ValueError(f"num_threads must be None or an integer >= 0, got {threads!r}")
    from .._checks import check_threads

    return check_threads(threads, "num_threads")
