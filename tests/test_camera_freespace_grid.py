"""The metric freespace grid: geometry, agreement with KITTI's BEV, the PNG + .npz files."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sneroadseg import io as sio
from sneroadseg.calib import Calibration
from sneroadseg.freespace_grid import GRID_FORMAT, GridSpec, camera_to_road, freespace_grid, read_grid, write_grid
from sneroadseg.kitti import decode_gt, to_bev
from sneroadseg.road_plane import RoadPlane, back_project

K = np.array([[700.0, 0.0, 320.0], [0.0, 700.0, 240.0], [0.0, 0.0, 1.0]])
PINHOLE = Calibration(P2=np.hstack([K, np.zeros((3, 1))]))


def test_a_lane_lands_where_it_is_in_metres():
    plane = RoadPlane.from_height_pitch(1.5, 4.0)
    h, w = 480, 640
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - 320) / 700, (v - 240) / 700, np.ones(u.shape)], axis=-1)
    with np.errstate(divide="ignore"):
        depth = -plane.offset / (rays @ plane.normal)
    depth = np.where(depth > 0, depth, 0)
    pts = back_project(depth, K)
    road = np.full(depth.shape, np.nan)
    road[depth > 0] = (pts @ plane.cam_to_road()[:, :3].T + plane.cam_to_road()[:, 3])[:, 0]   # road X
    lane = (np.abs(road) < 1.0).astype(np.float32)                          # |X| < 1 m is free
    spec = GridSpec(cell=0.25, x_range=(-3, 3), z_range=(5, 25))
    grid = freespace_grid(lane, PINHOLE, spec, plane=plane)
    assert grid.probability.shape == spec.shape == (80, 24)
    x, z = spec.centres()
    assert x[0] == -2.875 and z[0] == 24.875 and z[-1] == 5.125
    known = grid.known
    assert known[:, 8:16].all()                                            # straight ahead is in view
    inside = np.abs(x) < 0.9
    outside = np.abs(x) > 1.1
    assert np.all(grid.probability[:, inside][known[:, inside]] > 0.99)
    assert np.all(grid.probability[:, outside][known[:, outside]] < 0.01)
    assert np.allclose(grid.camera_to_road @ [0, 0, 0, 1], [0, -1.5, 0, 1])


def test_default_grid_agrees_with_kitti_bev(kitti_root: Path):
    train = kitti_root / "training"
    gt = sio.read_rgb(train / "gt_image_2" / "um_road_000000.png")
    calib = Calibration.from_file(train / "calib" / "um_000000.txt")
    road, valid = (np.asarray(a, bool) for a in decode_gt(gt))
    prob = cv2.GaussianBlur((road & valid).astype(np.float32), (0, 0), 4.0)
    grid = freespace_grid(prob, calib)
    assert grid.spec.shape == (800, 400)
    bev = to_bev(np.rint(255 * prob).astype(np.uint8), calib).astype(np.float32) / 255
    bev_seen = to_bev(np.ones(prob.shape, np.uint8), calib) > 0
    assert (grid.known == bev_seen).mean() > 0.99
    both = grid.known & bev_seen
    assert np.abs(grid.probability[both] - bev[both]).mean() < 0.015
    # What is left is the benchmark's one-based pixel rounding: with the map moved by that pixel,
    # the grid samples what the BEV copies, up to bilinear against nearest.
    moved = np.zeros_like(prob)
    moved[1:, 1:] = prob[:-1, :-1]
    assert np.abs(freespace_grid(moved, calib).probability[both] - bev[both]).mean() < 0.005
    # The pose: camera 2's centre in road coordinates, about 1.6 m above the road.
    centre = camera_to_road(calib) @ [0, 0, 0, 1]
    assert -1.75 < centre[1] < -1.5 and abs(centre[0]) < 0.2


def test_write_and_read_back(tmp_path: Path):
    plane = RoadPlane.from_height_pitch(1.6, 0.0)
    prob = np.zeros((480, 640), np.uint8)
    prob[300:, 200:440] = 255
    grid = freespace_grid(prob, PINHOLE, GridSpec(cell=0.1, x_range=(-5, 5), z_range=(6, 30)), plane=plane)
    png, npz = write_grid(tmp_path / "frame_000.png", grid)
    assert png.name == "frame_000.png" and npz.name == "frame_000.npz"
    img = sio.read_gray8(png)
    assert img.shape == grid.spec.shape == (240, 100)
    assert np.array_equal(img, grid.to_u8()) and img[~grid.known].max() == 0 and img.max() == 255
    with np.load(npz) as z:
        assert str(z["format"]) == GRID_FORMAT
        assert float(z["cell_size"]) == 0.1 and z["x_range"].tolist() == [-5, 5] and z["z_range"].tolist() == [6, 30]
        assert np.array_equal(z["known"], grid.known)
    back = read_grid(png)
    assert back.spec == grid.spec
    assert np.array_equal(back.probability, grid.probability, equal_nan=True)
    assert np.array_equal(back.camera_to_road, grid.camera_to_road)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz: not a readable freespace grid"):
        read_grid(tmp_path / "junk.npz")


@pytest.mark.parametrize("kwargs, message", [
    ({"cell": 0.0}, "grid cell must be a positive"),
    ({"x_range": (5, -5)}, "x_range must be"),
    ({"z_range": (0, float("inf"))}, "z_range must be"),
    ({"cell": 0.001}, "need 1 to"),
])
def test_bad_grid_specs(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GridSpec(**kwargs)


def test_bad_inputs():
    plane = RoadPlane.from_height_pitch(1.6, 0.0)
    with pytest.raises(ValueError, match="probability must be H x W"):
        freespace_grid(np.zeros((4, 4, 3), np.float32), PINHOLE, plane=plane)
    with pytest.raises(ValueError, match=r"finite and in \[0, 1\]"):
        freespace_grid(np.full((4, 4), 2.0), PINHOLE, plane=plane)
    with pytest.raises(ValueError, match="no Tr_cam_to_road"):
        freespace_grid(np.zeros((4, 4)), PINHOLE)
