"""The road plane: fitted to depth (RANSAC + least squares), smoothed over a stream, or from height and pitch."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sneroadseg import io as sio
from sneroadseg.calib import Calibration
from sneroadseg.kitti import Accumulator, decode_gt, to_bev
from sneroadseg.road_plane import PlaneSmoother, RoadPlane, back_project, fit_road_plane, with_plane

REAL_RGBD = ("uu_000000", "uu_000001", "um_000000")   # depth_u16, depth_u16, the Velodyne scan
K = np.array([[700.0, 0.0, 320.0], [0.0, 700.0, 240.0], [0.0, 0.0, 1.0]])


def _real_frame(root: Path, name: str):
    from sneroadseg.depth import depth_from_velodyne

    train = root / "training"
    cat, idx = name.split("_")
    gt = sio.read_rgb(train / "gt_image_2" / f"{cat}_road_{idx}.png")
    road, valid = (np.asarray(a, bool) for a in decode_gt(gt))
    calib = Calibration.from_file(train / "calib" / f"{name}.txt")
    depth_png = train / "depth_u16" / f"{name}.png"
    if depth_png.is_file():
        depth = sio.read_depth_u16(depth_png)
    else:
        depth = depth_from_velodyne(train / "velodyne" / f"{name}.bin", train / "calib" / f"{name}.txt",
                                    gt.shape[:2])
    return gt, road, valid, calib, depth


def _plane_depth(plane: RoadPlane, size=(640, 480), top: int = 260) -> np.ndarray:
    """The depth a camera with :data:`K` sees of ``plane`` below row ``top`` (0 above)."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1)
    with np.errstate(divide="ignore"):
        z = -plane.offset / (rays @ plane.normal)
    z[:top] = 0
    return np.where(z > 0, z, 0).astype(np.float32)


def test_fit_on_the_real_rgbd_frames_matches_kitti_tr_cam_to_road(kitti_root: Path):
    acc = {key: {"kitti": Accumulator(), "fitted": Accumulator()} for key in ("blurred", "geometric")}
    for name in REAL_RGBD:
        gt, road, valid, calib, depth = _real_frame(kitti_root, name)
        fit = fit_road_plane(depth, calib.K, road & valid, seed=0)
        kitti = RoadPlane.from_calibration(calib)
        assert fit.angle_to(kitti) < 2.0, name
        assert abs(fit.height - kitti.height) < 0.10, name
        assert 0 < fit.residual < 0.05 and fit.inliers > 0.8 * fit.points, name
        # Two fixed probability maps, each evaluated in the BEV of KITTI's plane and of the fitted one:
        # the ground truth blurred, and a geometric freespace map (depth within a soft 15 cm band of
        # the fitted plane; no network needed).
        blurred = cv2.GaussianBlur((road & valid).astype(np.float32), (0, 0), 8.0)
        height = np.zeros(depth.shape)
        height[depth > 0] = fit.distance(back_project(depth, calib.K))
        geometric = np.where(depth > 0, np.exp(-(height / 0.15) ** 2), 0.0)
        for key, prob in (("blurred", blurred), ("geometric", geometric)):
            conf = np.rint(255 * np.clip(prob, 0, 1)).astype(np.uint8)
            for which, c in (("kitti", calib), ("fitted", with_plane(calib, fit))):
                bev_road, bev_valid = decode_gt(to_bev(gt, c))
                acc[key][which].add(to_bev(conf, c), np.asarray(bev_road, bool), np.asarray(bev_valid, bool))
    for key, pair in acc.items():
        kitti_f, fitted_f = (100 * pair[w].result().maxf for w in ("kitti", "fitted"))
        assert abs(kitti_f - fitted_f) <= 1.5, (key, kitti_f, fitted_f)


def test_fit_is_deterministic_and_robust_to_outliers():
    truth = RoadPlane.from_height_pitch(1.5, 3.0)
    depth = _plane_depth(truth)
    rng = np.random.default_rng(1)
    noisy = depth * (1 + rng.normal(0, 0.002, depth.shape)).astype(np.float32)
    outliers = rng.random(depth.shape) < 0.3            # 30 % of the road pixels far off the plane
    noisy[outliers & (depth > 0)] *= rng.uniform(0.3, 0.8, int((outliers & (depth > 0)).sum())).astype(np.float32)
    fit = fit_road_plane(noisy, K, seed=3)
    assert fit.angle_to(truth) < 0.3 and abs(fit.height - 1.5) < 0.02
    again = fit_road_plane(noisy, K, seed=3)
    assert again.normal.tobytes() == fit.normal.tobytes() and again.offset == fit.offset
    assert 0.6 < fit.inliers / fit.points < 0.8


def test_a_wall_is_not_taken_for_the_road():
    depth = _plane_depth(RoadPlane.from_height_pitch(1.6, 0.0), top=400)   # a strip of road
    v, u = np.mgrid[0:480, 0:640]
    wall = u < 300                                                         # a large wall x = -2 m on the left
    depth[wall & (v < 400)] = (-2.0 / ((u[wall & (v < 400)] - 320) / 700)).astype(np.float32)
    assert (wall & (v < 400)).sum() > 2 * (depth[~wall] > 0).sum()        # more wall than road
    fit = fit_road_plane(depth, K)
    assert fit.angle_to(RoadPlane.from_height_pitch(1.6, 0.0)) < 0.5
    assert fit_road_plane(depth, K, max_tilt=90).angle_to(fit) > 80       # unconstrained, RANSAC takes the wall


def test_height_and_pitch_and_the_road_transform():
    plane = RoadPlane.from_height_pitch(1.65, -0.5)
    assert plane.height == pytest.approx(1.65) and plane.pitch == pytest.approx(-0.5)
    tr = plane.tr_cam_to_road()
    assert np.allclose(tr[:, :3] @ tr[:, :3].T, np.eye(3))
    assert np.allclose(tr @ [0, 0, 0, 1], [0, -1.65, 0])                   # the camera 1.65 m above the road
    road_point = np.array([1.0, 0.0, 20.0])                                 # 20 m ahead, 1 m right, on the road
    cam = tr[:, :3].T @ (road_point - tr[:, 3])
    assert plane.distance(cam[None])[0] == pytest.approx(0.0, abs=1e-12)
    # The calibration round trip: KITTI's plane, put back into its calibration, has KITTI's road plane.
    p2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    a = np.radians(0.6)
    r0 = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    calib = Calibration(P2=p2, R0_rect=r0, Tr_cam_to_road=np.hstack([np.eye(3), [[0.05], [-1.66], [0.28]]]))
    back = with_plane(calib, RoadPlane.from_calibration(calib))
    assert np.allclose(back.Tr_cam_to_road[1], calib.Tr_cam_to_road[1], atol=1e-12)
    for bad in ((0.0, 1.0), (-1.0, 1.0), (1.6, 95.0), (float("nan"), 0.0)):
        with pytest.raises(ValueError, match="camera (height|pitch)"):
            RoadPlane.from_height_pitch(*bad)


def test_smoother_averages_and_ignores_jumps_and_gaps():
    s = PlaneSmoother(alpha=0.5, max_jump=5.0)
    assert s.update(None) is None
    first = s.update(RoadPlane.from_height_pitch(1.6, 0.0))
    assert s.update(None) is first
    mid = s.update(RoadPlane.from_height_pitch(1.6, 2.0))
    assert mid.pitch == pytest.approx(1.0, abs=1e-6)
    assert s.update(RoadPlane.from_height_pitch(1.6, 40.0)) is mid        # a bad fit: ignored
    with pytest.raises(ValueError, match="alpha"):
        PlaneSmoother(alpha=0.0)


def test_fit_refusals():
    with pytest.raises(ValueError, match="only 0 road pixels with depth"):
        fit_road_plane(np.zeros((10, 10), np.float32), K)
    with pytest.raises(ValueError, match="mask has shape"):
        fit_road_plane(np.ones((10, 10), np.float32), K, np.ones((5, 5), bool))
    with pytest.raises(ValueError, match="depth must be H x W"):
        fit_road_plane(np.ones((10, 10, 3), np.float32), K)
    with pytest.raises(ValueError, match="positive focal lengths"):
        fit_road_plane(np.ones((10, 10), np.float32), np.zeros((3, 3)))
    wall = np.full((100, 100), 5.0, np.float32)                              # a fronto-parallel wall only
    with pytest.raises(ValueError, match="no road plane within 30 degrees"):
        fit_road_plane(wall, K)
