"""Type stubs for the compiled module sneroadseg._core.

Every kernel takes ``num_threads: int = 0`` (0 = OpenMP's default) and
releases the GIL while it computes. Arguments are validated in the binding.
"""
import numpy as np
import numpy.typing as npt

def max_threads() -> int: ...

# --- normals (cpp/bind_normals.cpp) ---

# --- kitti (cpp/bind_kitti.cpp) ---
# BEV grid: 800 rows (Z 46 -> 6 m) x 400 columns (X -10 -> 10 m), 0.05 m cells.
def kitti_bev_lookup(tr33: npt.ArrayLike, width: int, height: int, num_threads: int = 0) -> npt.NDArray[np.int64]:
    """800 x 400 flat source pixel (row * width + col) per BEV cell, -1 where none."""
def kitti_bev_gather(image: npt.ArrayLike, lookup: npt.NDArray[np.int64], num_threads: int = 0) -> np.ndarray:
    """uint8 / bool / float32 image (H x W or H x W x C) copied through a lookup: 800 x 400 (x C)."""
def kitti_decode_gt(rgb: npt.NDArray[np.uint8], num_threads: int = 0) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], int]:
    """(road = B > 0, valid = R > 0, flat index of the first non-KITTI colour or -1)."""
def kitti_frame_counts(confidence: npt.ArrayLike, road: npt.ArrayLike, valid: npt.ArrayLike | None = None, num_threads: int = 0) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int, int]:
    """(FN[256], FP[256], pos, neg) over valid pixels; confidence uint8 or float in [0, 1], any shape."""
def kitti_gt_counts(confidence: npt.ArrayLike, gt_rgb: npt.NDArray[np.uint8], lookup: npt.NDArray[np.int64] | None = None, tr33: npt.ArrayLike | None = None, num_threads: int = 0) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int, int, int]:
    """(FN[256], FP[256], pos, neg, first_bad_colour) straight from a KITTI GT RGB image.

    No lookup/tr33: per pixel. With a lookup (or tr33, projected on the fly): per BEV
    cell; the confidence is then H x W (sampled like the GT) or 800 x 400 (already BEV)."""
def kitti_reduce_counts(fn: npt.ArrayLike, fp: npt.ArrayLike, pos: npt.ArrayLike, neg: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int, int]:
    """Sum per-frame counts (F x 256, F) over frames."""
def kitti_metrics(fn: npt.ArrayLike, fp: npt.ArrayLike, pos: int, neg: int) -> dict:
    """maxf, ap, precision, recall, fpr, fnr, accuracy, threshold_index, precision/recall/f curves."""

# --- depth (cpp/bind_depth.cpp) ---
