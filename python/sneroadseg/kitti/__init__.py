"""KITTI road benchmark: calibration, dataset index, ground truth, BEV and metrics.

>>> from sneroadseg import kitti
>>> sorted(kitti.CATEGORIES)
['um_road', 'umm_road', 'urban_road', 'uu_road']
"""
from ..calib import Calibration
from .bev import BEV_HEIGHT, BEV_WIDTH, BevLookup, bev_lookup, to_bev
from .dataset import Frame, KittiRoad
from .evaluate import evaluate_dir, evaluate_frames
from .groundtruth import decode_gt, encode_gt, read_confidence, read_gt, write_confidence
from .metrics import CATEGORIES, Accumulator, Metrics, compute_metrics, format_table

__all__ = [
    "BEV_HEIGHT", "BEV_WIDTH", "BevLookup", "bev_lookup", "to_bev", "Calibration", "Frame",
    "KittiRoad", "evaluate_dir", "evaluate_frames", "decode_gt", "encode_gt", "read_confidence",
    "read_gt", "write_confidence", "CATEGORIES", "Accumulator", "Metrics", "compute_metrics",
    "format_table",
]
