"""Dense depth for SNE+ and RoadSeg+: from KITTI Velodyne scans or stereo disparity.

    from sneroadseg.depth import depth_from_velodyne
    z = depth_from_velodyne("velodyne/um_000000.bin", "calib/um_000000.txt", (375, 1242))

(tested examples are in the modules' docstrings).

See docs/depth.md. ``sneroadseg.depth.reference`` holds the SciPy references.
"""
from .densify import MARGIN, METHODS, TOP_WINDOW, densify, densify_projection, densify_stats, depth_from_velodyne
from .disparity import baseline_from_calib, depth_from_disparity_file, disparity_to_depth, read_disparity_u16
from .velodyne import Projection, project_file, project_points, read_velodyne, velo_to_rect, write_velodyne

__all__ = ["densify", "densify_stats", "densify_projection", "depth_from_velodyne", "METHODS", "TOP_WINDOW",
           "MARGIN",
           "baseline_from_calib", "disparity_to_depth", "read_disparity_u16", "depth_from_disparity_file",
           "Projection", "project_points", "project_file", "read_velodyne", "write_velodyne", "velo_to_rect"]
