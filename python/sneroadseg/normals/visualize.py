"""The usual colour picture of a normal map: RGB = 255 (1 + n) / 2."""
from __future__ import annotations

import numpy as np


def normals_to_rgb(n: np.ndarray) -> np.ndarray:
    """``H x W x 3`` uint8 picture of unit normals; black where ``n == (0, 0, 0)``.

    >>> import numpy as np
    >>> normals_to_rgb(np.array([[[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]])).tolist()
    [[[128, 128, 0], [0, 0, 0]]]
    """
    n = np.asarray(n)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"n must be H x W x 3, got shape {n.shape}")
    if n.dtype.kind != "f":
        raise ValueError(f"n must be a float array, got dtype {n.dtype}")
    n = n.astype(np.float64)
    valid = np.all(np.isfinite(n), axis=2) & np.any(n != 0, axis=2)
    rgb = np.rint(255.0 * (1.0 + np.clip(np.where(valid[..., None], n, 0.0), -1, 1)) / 2.0)
    return np.where(valid[..., None], rgb, 0).astype(np.uint8)
