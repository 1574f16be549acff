"""Type stubs for the compiled module sneroadseg._core.

Every kernel takes ``num_threads: int = 0`` (0 = OpenMP's default) and
releases the GIL while it computes. Arguments are validated in the binding.
"""
import numpy as np
import numpy.typing as npt

def max_threads() -> int: ...

# --- normals (cpp/bind_normals.cpp) ---

# --- kitti (cpp/bind_kitti.cpp) ---

# --- depth (cpp/bind_depth.cpp) ---
