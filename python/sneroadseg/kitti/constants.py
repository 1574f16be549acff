"""The KITTI road benchmark's fixed numbers, shared by the C++-backed modules and the NumPy reference.

The bird's-eye view has 0.05 m cells over X in [-10, 10) m (400 columns) and
Z in [6, 46) m (800 rows, row 0 far); metrics use 256 thresholds of the 8-bit
confidence.
"""
from __future__ import annotations

BEV_RES = 0.05
BEV_X_RANGE = (-10.0, 10.0)
BEV_Z_RANGE = (6.0, 46.0)
BEV_WIDTH = 400   # columns (X)
BEV_HEIGHT = 800  # rows (Z, row 0 is far)
NUM_THRESHOLDS = 256

__all__ = ["BEV_RES", "BEV_X_RANGE", "BEV_Z_RANGE", "BEV_WIDTH", "BEV_HEIGHT", "NUM_THRESHOLDS"]
