"""Stereo disparity to depth: ``z = fx * B / d``.

The baseline ``B`` comes from the rectified projections of the calib file:
``P2 = K [I | t2]`` and ``P3 = K [I | t3]`` with ``P[0, 3] = fx * t_x``, so
``B = (P2[0, 3] - P3[0, 3]) / fx`` (camera 3 sits to the right of camera 2;
0.532 m for KITTI's road calib files). KITTI stores disparity as 16-bit PNGs
with ``d = value / 256`` and 0 for "no disparity". Zero, negative and
non-finite disparities give depth 0 (invalid).

>>> import numpy as np
>>> disparity_to_depth(np.array([[0.0, 10.0, -1.0]]), fx=700.0, baseline=0.5).tolist()
[[0.0, 35.0, 0.0]]
"""
from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from ..calib import Calibration
from ..io import read_u16

#: KITTI's 16-bit disparity PNGs hold ``256 * d``.
DISPARITY_U16_SCALE = 256.0


def baseline_from_calib(calib: Calibration | Mapping[str, np.ndarray] | str | os.PathLike) -> tuple[float, float]:
    """``(fx, B)`` of the rectified stereo pair (camera 2, camera 3): :attr:`Calibration.baseline`."""
    return Calibration.of(calib).baseline


def disparity_to_depth(disparity: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """Depth (float32 metres, 0 = invalid) from a disparity map in pixels."""
    d = np.asarray(disparity)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"disparity must be a non-empty H x W array, got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.number) or np.iscomplexobj(d):
        raise ValueError(f"disparity must be real numbers, got dtype {d.dtype}")
    if not (np.isfinite(fx) and fx > 0 and np.isfinite(baseline) and baseline > 0):
        raise ValueError(f"fx and baseline must be positive, got fx={fx}, baseline={baseline}")
    d = d.astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    z = np.zeros(d.shape, np.float64)
    z[ok] = fx * baseline / d[ok]
    return z.astype(np.float32)


def read_disparity_u16(path: str | os.PathLike) -> np.ndarray:
    """A KITTI 16-bit disparity PNG as float32 pixels (``value / 256``; 0 = none)."""
    return (read_u16(path).astype(np.float64) / DISPARITY_U16_SCALE).astype(np.float32)


def depth_from_disparity_file(disparity: str | os.PathLike, calib: str | os.PathLike) -> np.ndarray:
    """Depth from a KITTI disparity PNG and the calib file's ``P2``/``P3``."""
    fx, b = Calibration.from_file(calib).baseline
    return disparity_to_depth(read_disparity_u16(disparity), fx, b)


__all__ = ["baseline_from_calib", "disparity_to_depth", "read_disparity_u16", "depth_from_disparity_file",
           "DISPARITY_U16_SCALE"]
