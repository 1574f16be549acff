"""Measured-depth models: what a sensor would report instead of the exact z.

* ``none``: the exact depth.
* ``stereo``: Gaussian noise with ``sigma = c * z^2`` (the error of depth
  from disparity: ``sigma_z = z^2 sigma_d / (f b)``; c = 0.0026 is a 0.54 m
  baseline at f = 721 px with 1 px disparity noise).
* ``dropout``: blob-shaped holes covering ``hole_fraction`` of the image
  (specular, textureless or occluded spots) and no depth beyond ``max_range``.
* ``stereo+dropout``: both.

Invalid pixels are 0, as in KITTI's ``depth_u16``.

>>> import numpy as np
>>> z = np.full((4, 6), 10.0, np.float32)
>>> bool(np.all(apply_depth_noise(z, "none", np.random.default_rng(0)) == z))
True
>>> noisy = apply_depth_noise(z, "stereo", np.random.default_rng(0), coeff=0.001)
>>> bool(0 < np.abs(noisy - z).max() < 1.0)
True
"""
from __future__ import annotations

import numpy as np

from .textures import value_noise

MODELS = ("none", "stereo", "dropout", "stereo+dropout")


def apply_depth_noise(depth: np.ndarray, model: str = "none", rng: np.random.Generator | None = None, *,
                      coeff: float = 0.0026, hole_fraction: float = 0.03,
                      max_range: float = 60.0) -> np.ndarray:
    """``depth`` (H x W metres, 0 = none) as measured under ``model``; float32, a new array."""
    z = np.asarray(depth)
    if z.ndim != 2 or z.size == 0:
        raise ValueError(f"depth must be a non-empty H x W array, got shape {z.shape}")
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if not (np.isfinite(coeff) and coeff >= 0):
        raise ValueError(f"coeff must be finite and >= 0, got {coeff!r}")
    if not (0 <= hole_fraction < 1):
        raise ValueError(f"hole_fraction must be in [0, 1), got {hole_fraction!r}")
    if not (np.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range must be finite and > 0, got {max_range!r}")
    z = np.where(np.isfinite(z) & (z > 0), z, 0).astype(np.float64)
    if model == "none":
        return z.astype(np.float32)
    if rng is None:
        raise ValueError(f"rng is needed for the {model!r} model")
    valid = z > 0
    if "stereo" in model:
        z = z + rng.standard_normal(z.shape) * (coeff * z * z)
        z = np.where(valid & (z > 0), z, 0.0)
    if "dropout" in model:
        h, w = z.shape
        v, u = np.mgrid[0:h, 0:w]
        field = value_noise(u / 9.0, v / 9.0, int(rng.integers(0, 1 << 30)))
        if hole_fraction > 0:
            z[field >= np.quantile(field, 1.0 - hole_fraction)] = 0.0
        z[z > max_range] = 0.0
    return z.astype(np.float32)
