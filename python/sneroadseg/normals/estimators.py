"""The estimator functions: validated arguments in, the C++ kernel (``sneroadseg._core``) out."""
from __future__ import annotations

import numpy as np

from ._inputs import as_depth, as_intrinsics, check_options


def estimate_normals(depth, K, method: str = "sne_plus", kernel: str = "central", radius: int = 1,
                     *, depth_scale: float | None = None, num_threads: int | None = None) -> np.ndarray:
    """Unit surface normals of a depth image, ``H x W x 3`` float32.

    Args:
        depth: ``H x W`` depth along the optical axis, metres (float), or an
            integer image with ``depth_scale`` (metres = value / depth_scale).
            ``<= 0``, NaN and inf mean "no depth".
        K: 3x3 camera matrix or ``(fx, fy, u0, v0)`` (pixels, zero-based).
        method: one of :data:`METHODS`.
        kernel: inverse-depth gradient kernel, one of :data:`KERNELS`.
        radius: neighbour window radius (1 = the paper's 8 neighbours).
        num_threads: threads (None or 0 = the default).

    Returns:
        Normals facing the camera (``n . q <= 0``), ``(0, 0, 0)`` where invalid.

    >>> import numpy as np
    >>> z = np.full((4, 4), 1000, np.uint16)          # 1 m wall, millimetres
    >>> estimate_normals(z, (100.0, 100.0, 2.0, 2.0), depth_scale=1000)[1, 1].tolist()
    [0.0, 0.0, -1.0]
    """
    from .. import _core

    num_threads = check_options(method, kernel, radius, num_threads)
    z = as_depth(depth, depth_scale)
    fx, fy, u0, v0 = as_intrinsics(K)
    return _core.estimate_normals(z, (fx, fy, u0, v0), method, kernel, int(radius), num_threads)


def sne_plus(depth, K, **kwargs) -> np.ndarray:
    """SNE+ normals: ``estimate_normals(depth, K, method="sne_plus", **kwargs)``.

    >>> import numpy as np
    >>> sne_plus(np.full((3, 3), 2.0, np.float32), (100.0, 100.0, 1.0, 1.0))[1, 1].tolist()
    [0.0, 0.0, -1.0]
    """
    if "method" in kwargs:
        raise ValueError("sne_plus() takes no method argument; use estimate_normals()")
    return estimate_normals(depth, K, method="sne_plus", **kwargs)
