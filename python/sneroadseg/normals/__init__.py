"""Surface normals from depth: SNE+ (Wang et al., IROS 2021) and its baselines.

Every estimator runs in C++ (``sneroadseg._core``, multi-threaded, GIL released);
:mod:`sneroadseg.normals.reference` is the NumPy twin the tests compare with.
``docs/normals.md`` states the maths and conventions and is the user guide.

>>> import numpy as np
>>> from sneroadseg.normals import sne_plus, normals_to_rgb
>>> v, u = np.indices((40, 60))
>>> K = (500.0, 500.0, 30.0, 20.0)                    # fx, fy, u0, v0
>>> z = (1.5 * 500.0 / (v - 20 + 100.0)).astype(np.float32)   # a tilted plane
>>> n = sne_plus(z, K)
>>> n.shape, n.dtype
((40, 60, 3), dtype('float32'))
>>> bool(n[20, 30, 1] < 0)                           # faces the camera
True
>>> normals_to_rgb(n).dtype
dtype('uint8')
"""
from __future__ import annotations

from ._inputs import KERNELS, MAX_RADIUS, METHODS
from .choice import NormalChoice
from .estimators import estimate_normals, sne_plus
from .metrics import angular_error, angular_error_map
from .normal_gt import read_normal_gt
from .visualize import normals_to_rgb

__all__ = [
    "METHODS", "KERNELS", "MAX_RADIUS", "estimate_normals", "sne_plus", "angular_error",
    "angular_error_map", "normals_to_rgb", "read_normal_gt", "NormalChoice",
]
