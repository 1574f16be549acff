"""inverse_depth_fit: exact planes at every radius, the same bits as its NumPy
reference and for any thread count, robustness to noise, no smearing across
depth edges, sliding-sum restarts, and the real KITTI depth it is made for."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from helpers.normals_cases import (
    K_SMALL,
    facing,
    max_angle_deg,
    plane_depth,
    punch_holes,
    smooth_depth,
    unit,
    valid_mask,
)
from sneroadseg.normals import MAX_RADIUS, angular_error_map, estimate_normals, reference
from sneroadseg.normals.metrics import road_plane_deviation

METHOD = "inverse_depth_fit"
PLANES = [unit(n) for n in [(0, 0, -1), (0.3, -0.2, -1), (0, -1, -0.2), (0.9, 0.1, -0.3),
                            (-0.5, -0.5, -0.6), (0.05, -0.99, 0.1), (0.6, -0.6, 0.1)]]

# A road 1.65 m below a level camera and a wall (a car's back) standing on it at 8 m.
K_ROAD = (100.0, 100.0, 60.0, 20.0)
H_CAM, Z_WALL, WALL_COLS = 1.65, 8.0, (40, 70)


def road_scene(shape=(60, 120)):
    fx, fy, u0, v0 = K_ROAD
    v, u = np.indices(shape, dtype=np.float64)
    with np.errstate(divide="ignore"):
        road = np.where(v > v0 + 0.5, H_CAM * fy / (v - v0), 0.0)
    wall = (u >= WALL_COLS[0]) & (u < WALL_COLS[1]) & (v >= 5) & ((road == 0) | (road > Z_WALL))
    return np.where(wall, Z_WALL, road), wall


@pytest.mark.parametrize("radius", range(1, MAX_RADIUS + 1))
def test_exact_on_planes_at_every_radius(radius):
    shape = (40, 52)
    for n in PLANES:
        z = plane_depth(n, 2.0, shape)
        est = estimate_normals(z, K_SMALL, METHOD, radius=radius)
        away = np.zeros(shape, bool)
        away[radius:-radius, radius:-radius] = True
        mask = away & (z > 0)
        assert mask.sum() > 100
        assert valid_mask(est)[mask].all()
        err = max_angle_deg(est, facing(n, shape), mask)
        assert err <= 1e-3, (radius, n, err)


@pytest.mark.parametrize("radius", [1, 3, 10])
def test_same_bits_as_reference(radius):
    rng = np.random.default_rng(radius)
    cases = [punch_holes(smooth_depth(radius, (70, 150)), 1, 0.2),
             3.0 + rng.uniform(-1, 1, (66, 140)),                      # pure noise
             road_scene()[0],
             plane_depth((0.3, -0.8, -0.5), 3.0, (50, 131)).astype(np.float32),
             # Sparse noise: radius 1 decides most pixels, among windows of
             # three samples (rho^2 = +inf, ties) and of fewer (no fit).
             punch_holes(3.0 + rng.uniform(-1, 1, (64, 133)), radius, 0.6)]
    for z in cases:
        cpp = estimate_normals(z, K_SMALL, METHOD, radius=radius)
        ref = reference.estimate_normals(z, K_SMALL, METHOD, radius=radius)
        assert np.array_equal(cpp.view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("radius", [1, 2, 5, 10])
def test_empty_row_bands_give_the_same_bits_as_reference(radius):
    # Real depth leaves bands of rows without depth (above the LiDAR's top
    # beam, a third of the image or more), which the C++ skips: bands that
    # start and end inside a 64-row block, span a whole block, sit in the
    # middle, and one that is empty only in some column tiles.
    z = punch_holes(smooth_depth(radius, (220, 300)), 3, 0.1)
    z[:75] = 0.0            # the top band, past the first block's end
    z[140:150] = 0.0        # a middle band, inside the third block
    z[205:] = 0.0           # the bottom rows
    z[75:100, :150] = 0.0   # empty in the left column tiles only
    z[100, 7] = 2.5         # one lonely sample in an otherwise empty row
    z[100, 8:] = 0.0
    cpp = estimate_normals(z, K_SMALL, METHOD, radius=radius)
    ref = reference.estimate_normals(z, K_SMALL, METHOD, radius=radius)
    assert np.array_equal(cpp.view(np.uint32), ref.view(np.uint32))
    assert (np.abs(cpp[:75]) == 0).all() and (np.abs(cpp[150:205]).sum(-1) > 0).mean() > 0.8


@pytest.mark.parametrize("radius", [3, 10])
@pytest.mark.parametrize("threads", [1, 2])
def test_same_bits_whatever_the_call_before_left_behind(radius, threads):
    # The buffers stay with the calling thread between calls, and fits that
    # no pixel with depth looks at are not computed (radius 1: only in the
    # 16-column chunks that the pixels undecided at radius R reach): a call
    # must not depend on what the one before left there. A fresh thread has
    # fresh buffers; before the second call, an image whose every window has
    # a fit. One-pixel poles at the first column of a chunk need the chunk
    # before it, where no pixel is undecided.
    b = smooth_depth(radius, (150, 200))
    b[:60] = 0.0
    b[60:80, :100] = 0.0
    for c in (64, 128):
        b[90:140, c] -= 1.0
    full = 3.0 + np.random.default_rng(1).uniform(-1, 1, b.shape)
    fresh = {}
    worker = threading.Thread(target=lambda: fresh.update(
        n=estimate_normals(b, K_SMALL, METHOD, radius=radius, num_threads=threads)))
    worker.start()
    worker.join()
    estimate_normals(full, K_SMALL, METHOD, radius=radius, num_threads=threads)
    after = estimate_normals(b, K_SMALL, METHOD, radius=radius, num_threads=threads)
    assert np.array_equal(fresh["n"].view(np.uint32), after.view(np.uint32))
    ref = reference.estimate_normals(b, K_SMALL, METHOD, radius=radius)
    assert np.array_equal(after.view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("radius", [1, 10])
def test_same_bits_for_any_thread_count(radius):
    # Several row blocks (64 rows) and column tiles (128 columns).
    z = punch_holes(smooth_depth(5, (200, 300)), 2, 0.1)
    one = estimate_normals(z, K_SMALL, METHOD, radius=radius, num_threads=1)
    for t in (2, 3, 8):
        other = estimate_normals(z, K_SMALL, METHOD, radius=radius, num_threads=t)
        assert np.array_equal(one.view(np.uint32), other.view(np.uint32))


def test_robust_to_per_pixel_noise():
    z, wall = road_scene((120, 240))
    road = (z > 0) & ~wall
    rng = np.random.default_rng(0)
    noisy = z + rng.normal(0, 1e-3, z.shape) * z * z * (z > 0)   # sigma = 1e-3 z^2
    up = np.zeros(z.shape + (3,)); up[..., 1] = -1
    sne = np.nanmean(angular_error_map(estimate_normals(noisy, K_ROAD), up, mask=road))
    fit = np.nanmean(angular_error_map(estimate_normals(noisy, K_ROAD, METHOD, radius=5), up,
                                       mask=road))
    assert fit < sne / 3, (fit, sne)


def test_no_smearing_across_a_depth_edge():
    z, wall = road_scene()
    up = np.zeros(z.shape + (3,)); up[..., 1] = -1
    # Road pixels within 3 px of the wall's sides, away from where it stands on the road.
    beside = np.zeros_like(wall)
    for c in (WALL_COLS[0] - 3, WALL_COLS[0] - 1, WALL_COLS[1], WALL_COLS[1] + 2):
        beside[22:36, c] = True
    beside &= ~wall & (z > 0)
    assert beside.sum() > 40
    fit = angular_error_map(estimate_normals(z, K_ROAD, METHOD, radius=5), up, mask=beside)
    assert np.nanmax(fit) < 0.05
    # A window that ignores the edge bends them by far more (the test can fail).
    pca = angular_error_map(estimate_normals(z, K_ROAD, "plane_pca", radius=5), up, mask=beside)
    assert np.nanmax(pca) > 10
    # And the wall keeps its own normal next to the road.
    side = np.zeros_like(wall)
    side[10:36, WALL_COLS[0]:WALL_COLS[0] + 2] = True
    facing_cam = np.zeros(z.shape + (3,)); facing_cam[..., 2] = -1
    wall_err = angular_error_map(estimate_normals(z, K_ROAD, METHOD, radius=5), facing_cam,
                                 mask=side)
    assert np.nanmax(wall_err) < 0.05


def test_a_huge_sample_does_not_leave_residues_in_the_sums():
    # Depth 1e-100 m: w = 1e100, w^2 = 1e200. The sliding sums restart every
    # 64 columns and rows, so pixels far from it are exactly as without it.
    z = smooth_depth(3, (150, 260))
    spiked = z.copy()
    spiked[70, 10] = 1e-100
    a = estimate_normals(z, K_SMALL, METHOD, radius=3)
    b = estimate_normals(spiked, K_SMALL, METHOD, radius=3)
    assert np.array_equal(a[:, 80:], b[:, 80:])
    assert np.array_equal(a[140:], b[140:])


def test_out_of_range_depth_is_invalid():
    z = np.full((8, 9), 2.0)
    z[3, 3], z[4, 4], z[5, 5] = 1e-200, 1e200, 5e-324
    n = estimate_normals(z, K_SMALL, METHOD)
    for p in ((3, 3), (4, 4), (5, 5)):
        assert not n[p].any()
    assert n[2, 7].tolist() == [0.0, 0.0, -1.0]


def test_real_depth_road_plane_deviation(kitti_root):
    from sneroadseg.calib import intrinsics_from_calib
    from sneroadseg.depth.densify import depth_from_velodyne
    from sneroadseg.io import read_depth_u16, read_rgb
    from sneroadseg.kitti import read_gt

    train = kitti_root / "training"
    depths = {f: read_depth_u16(train / "depth_u16" / f"{f}.png") for f in ("uu_000000", "uu_000001")}
    shape = read_rgb(train / "image_2" / "um_000000.png").shape[:2]
    depths["um_000000"] = depth_from_velodyne(train / "velodyne" / "um_000000.bin",
                                              train / "calib" / "um_000000.txt", shape)
    fit, sne = {}, {}
    for frame, z in depths.items():
        K = intrinsics_from_calib(train / "calib" / f"{frame}.txt")
        cat, num = frame.split("_")
        road, _ = read_gt(train / "gt_image_2" / f"{cat}_road_{num}.png")
        est = estimate_normals(z, K, METHOD, radius=10)
        # Real depth takes every path of the window choice (about half of its
        # pixels need a shifted window or radius 1): the same bits there too.
        ref = reference.estimate_normals(z, K, METHOD, radius=10)
        assert np.array_equal(est.view(np.uint32), ref.view(np.uint32)), frame
        fit[frame] = road_plane_deviation(est, z, K, road)
        sne[frame] = road_plane_deviation(estimate_normals(z, K), z, K, road)
        assert fit[frame] < 0.7 * sne[frame], (frame, fit, sne)
    # The real scan densified by the project; the two depth_u16 maps on average.
    assert fit["um_000000"] <= 1.2, fit
    assert (fit["uu_000000"] + fit["uu_000001"]) / 2 <= 1.9, fit
