"""Type stubs for the compiled module sneroadseg._core.

Every kernel takes ``num_threads: int = 0`` (0 = the default, ``max_threads()``; at most
1024) and releases the GIL while it computes. Arguments are validated in the binding: an
integer out of range, or a value that is not an integer, is a ValueError naming it.
"""
import numpy as np
import numpy.typing as npt

def max_threads() -> int: ...

# --- normals (cpp/bind_normals.cpp) ---
def estimate_normals(depth: npt.NDArray[np.float32] | npt.NDArray[np.float64],
                     K: npt.ArrayLike, method: str = "sne_plus", kernel: str = "central",
                     radius: int = 1, num_threads: int = 0) -> npt.NDArray[np.float32]:
    """H x W x 3 unit normals facing the camera, (0, 0, 0) where invalid.

    depth: H x W float32 or float64 metres (computed in that precision; any
    layout). K: 3x3 (no skew) or (fx, fy, u0, v0). method: sne_plus, sne,
    three_f2n_mean, three_f2n_median, plane_pca, inverse_depth_fit (always in
    float64; its cost does not depend on the radius). kernel: central, sobel,
    scharr (the inverse-depth fit and PlanePCA ignore it). 1 <= radius <= 10.
    Use sneroadseg.normals.estimate_normals."""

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

def densify_points(u: npt.ArrayLike, v: npt.ArrayLike, z: npt.ArrayLike, *, width: int, height: int,
                   method: str = "linear", max_edge: float = ..., top_window: int = -1, margin: int = 0,
                   num_threads: int = 0) -> tuple[npt.NDArray[np.float32], dict[str, int]]:
    """Dense depth (height x width float32, 0 = invalid) from image points (u, v, z).

    u, v: 1-D pixel coordinates (0-based, centres at integers); z: metres.
    One point per pixel (smallest z) over the image grown by ``margin``
    pixels, Delaunay-triangulated with exact predicates; ``method`` "linear"
    (barycentric, as griddata) or "nearest". 0 outside the hull, in triangles
    with an edge > ``max_edge`` px (inf = keep all) and, with top_window >= 0,
    above the topmost point within +-top_window columns. Non-finite points and
    z outside (1e-6, 1e6) are dropped and counted. Returns (depth, stats) with
    stats points_in/points_invalid/points_outside/points_unique/points_skipped/
    triangles/triangles_kept. Bit-identical for any num_threads.
    """
