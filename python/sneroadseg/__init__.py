"""sneroadseg: SNE+ surface normals, KITTI road evaluation and RoadSeg+.

The compiled kernels live in :mod:`sneroadseg._core`; this package re-exports
the public Python API built on them. Heavy optional parts (PyTorch models,
the renderer) are subpackages imported on demand::

    from sneroadseg import sne_plus            # surface normals
    from sneroadseg import kitti               # KITTI road data and metrics
    from sneroadseg import synth               # synthetic RGB-D scenes
    from sneroadseg.model import RoadSegPlus   # needs torch
"""

# The one place of the version: pyproject.toml reads it from here (scikit-build-core's regex provider).
__version__ = "0.1.0"

# normals: SNE+ and every estimator, C++-backed.
from .normals import angular_error, estimate_normals, sne_plus  # noqa: E402,F401
