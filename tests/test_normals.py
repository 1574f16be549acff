"""Normals: exactness on planes, orientation, thread independence, bad input,
GIL release, metrics, colour picture, ground-truth reader, real data."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from helpers.normals_cases import (
    K_SMALL,
    facing,
    max_angle_deg,
    plane_depth,
    punch_holes,
    smooth_depth,
    sphere_depth,
    unit,
    valid_mask,
)
from sneroadseg import _core
from sneroadseg.normals import (
    KERNELS,
    METHODS,
    angular_error,
    angular_error_map,
    estimate_normals,
    normals_to_rgb,
    read_normal_gt,
    sne_plus,
)
from sneroadseg.normals.normal_gt import read_png_rgb16
from sneroadseg.normals.reference import estimate_normals as reference_estimate

ORIENTATIONS = [unit(n) for n in [(0, 0, -1), (0.3, -0.2, -1), (0, -1, -0.2), (0.9, 0.1, -0.3),
                                  (-0.5, -0.5, -0.6), (0.05, -0.99, 0.1), (-0.7, 0.2, -0.3),
                                  (0.2, 0.7, -0.5), (0.0, 0.98, -0.2), (0.6, -0.6, 0.1)]]


def interior(z: np.ndarray, r: int) -> np.ndarray:
    """Pixels whose whole (2r+1)^2 window (and gradient taps) is valid and inside the image."""
    ok = np.isfinite(z) & (z > 0)
    h, w = z.shape
    p = max(r, 1)
    inside = np.zeros_like(ok)
    inside[p:h - p, p:w - p] = True
    full = np.ones_like(ok)
    padded = np.pad(ok, p)
    for dv in range(-p, p + 1):
        for du in range(-p, p + 1):
            full &= padded[p + dv:p + dv + h, p + du:p + du + w]
    return inside & full


# --- exactness and orientation ---------------------------------------------

@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("radius", [1, 2])
def test_sne_plus_exact_on_planes(kernel, radius):
    shape = (40, 50)
    K = (80.0, 70.0, 24.5, 19.5)
    for n in ORIENTATIONS:
        for d in (0.7, 3.0, 25.0):
            z = plane_depth(n, d, shape, K)
            m = interior(z, radius)
            assert m.sum() > 100
            est = sne_plus(z, K, kernel=kernel, radius=radius)
            assert valid_mask(est)[m].all()
            err = max_angle_deg(est, facing(n, shape, K), m)
            assert err <= 1e-3, (n, d, err)


def test_float32_depth_plane_error_is_rounding_only():
    # float32 depth is not exactly planar; the error stays at the level of its rounding.
    shape = (40, 50)
    for n in ORIENTATIONS:
        z = plane_depth(n, 3.0, shape).astype(np.float32)
        err = max_angle_deg(sne_plus(z, K_SMALL), facing(n, shape), interior(z, 1))
        assert err <= 0.02, (n, err)


def test_sphere_normals():
    c, r = np.array([0.3, -0.2, 6.0]), 2.0
    shape = (40, 40)
    K = (60.0, 60.0, 19.5, 19.5)
    z = sphere_depth(c, r, shape, K)
    v, u = np.indices(shape, dtype=np.float64)
    q = np.stack([(u - K[2]) * z / K[0], (v - K[3]) * z / K[1], z], -1)
    truth = (q - c) / r  # outward normal faces the camera on the near side
    n = sne_plus(z, K)
    m = interior(z, 1)
    err = angular_error_map(n, truth, mask=m)
    # Curvature breaks the local-plane assumption of every candidate; SNE+ is
    # hurt most where neighbours on the iso-depth line (dz ~ 0) vote for the
    # z axis, so only the mean and median are tight.
    assert np.nanmean(err) < 0.5
    assert np.nanmedian(err) < 0.1
    pca = angular_error_map(estimate_normals(z, K, "plane_pca"), truth, mask=m)
    assert np.nanmedian(pca) < 0.2


# --- what every estimator must do: one class, one subclass per estimator -----------

class EstimatorContract:
    """The tests every normal estimator passes; a new estimator subclasses this with its ``method``."""

    method: str

    def test_exact_on_planes(self):
        method = self.method
        shape = (30, 40)
        for n in ORIENTATIONS:
            z = plane_depth(n, 2.0, shape)
            m = interior(z, 1)
            err = max_angle_deg(estimate_normals(z, K_SMALL, method), facing(n, shape), m)
            assert err <= 1e-3, (method, n, err)

    def test_orientation_faces_camera(self):
        method = self.method
        for seed in range(3):
            z = punch_holes(smooth_depth(seed, (25, 30), amplitude=0.6), seed, 0.15)
            n = estimate_normals(z, K_SMALL, method).astype(np.float64)
            m = valid_mask(n)
            assert m.sum() > 200
            fx, fy, u0, v0 = K_SMALL
            v, u = np.indices(z.shape, dtype=np.float64)
            s = n[..., 0] * (u - u0) / fx + n[..., 1] * (v - v0) / fy + n[..., 2]
            assert np.all(s[m] <= 0)
            assert np.allclose(np.linalg.norm(n[m], axis=1), 1, atol=1e-6)
            assert not n[~m].any()

    def test_fronto_parallel_wall_is_minus_z(self):
        n = estimate_normals(np.full((6, 7), 3.5, np.float32), K_SMALL, self.method)
        assert np.array_equal(n[1:-1, 1:-1], np.broadcast_to([0, 0, -1], (4, 5, 3)).astype(np.float32))

    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_input_left_untouched(self, dtype):
        # Depth already of the estimator's type goes to C++ without a copy: it must only be read.
        z = punch_holes(smooth_depth(2, (20, 24)), 4, 0.2).astype(dtype)
        z[3, 5], z[7, 2], z[9, 9] = np.nan, -1.0, np.inf
        before = z.copy()
        for estimate in (estimate_normals, reference_estimate):
            estimate(z, K_SMALL, self.method, radius=2)
            assert np.array_equal(z, before, equal_nan=True)

    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_bit_identical_across_thread_counts(self, dtype):
        method = self.method
        z = punch_holes(smooth_depth(3, (97, 61)), 9, 0.1).astype(dtype)
        one = estimate_normals(z, K_SMALL, method, "sobel", 2, num_threads=1)
        for t in (2, 3, 0):
            assert np.array_equal(one.view(np.uint32), estimate_normals(z, K_SMALL, method, "sobel", 2,
                                                                        num_threads=t).view(np.uint32))


class TestSnePlus(EstimatorContract):
    method = "sne_plus"


class TestSne(EstimatorContract):
    method = "sne"


class TestThreeF2nMean(EstimatorContract):
    method = "three_f2n_mean"


class TestThreeF2nMedian(EstimatorContract):
    method = "three_f2n_median"


class TestPlanePca(EstimatorContract):
    method = "plane_pca"


class TestInverseDepthFit(EstimatorContract):
    method = "inverse_depth_fit"


def test_every_estimator_has_its_contract_tests():
    assert {c.method for c in EstimatorContract.__subclasses__()} == set(METHODS)


# --- threads, layouts ------------------------------------------------------

# --- bad input -------------------------------------------------------------

GOOD_Z = np.full((5, 5), 2.0, np.float32)


@pytest.mark.parametrize("kwargs,word", [
    (dict(depth=np.ones(5)), "depth"),
    (dict(depth=np.ones((2, 3, 4))), "depth"),
    (dict(depth=np.ones((0, 4))), "depth"),
    (dict(depth=np.ones((3, 0))), "depth"),
    (dict(depth=np.array([["a", "b"]])), "depth"),
    (dict(depth=np.ones((3, 3), bool)), "depth"),
    (dict(depth=np.ones((3, 3), complex)), "depth"),
    (dict(depth=np.ones((3, 3), np.uint16)), "depth_scale"),
    (dict(depth=np.ones((3, 3), np.uint16), depth_scale=0), "depth_scale"),
    (dict(depth=np.ones((3, 3), np.uint16), depth_scale=float("nan")), "depth_scale"),
    (dict(K=np.eye(4)), "K"),
    (dict(K=(1.0, 2.0, 3.0)), "K"),
    (dict(K=(0.0, 1.0, 1.0, 1.0)), "fx"),
    (dict(K=(-5.0, 1.0, 1.0, 1.0)), "fx"),
    (dict(K=(5.0, float("nan"), 1.0, 1.0)), "fy"),
    (dict(K=(5.0, float("inf"), 1.0, 1.0)), "fy"),
    (dict(K=(5.0, 5.0, float("nan"), 1.0)), "u0"),
    (dict(K=np.array([[5.0, 0.1, 2], [0, 5, 2], [0, 0, 1]])), "K"),
    (dict(K="abc"), "K"),
    (dict(method="sne++"), "method"),
    (dict(kernel="prewitt"), "kernel"),
    (dict(radius=-1), "radius"),
    (dict(radius=0), "radius"),
    (dict(radius=11), "radius"),
    (dict(radius=1.5), "radius"),
    (dict(num_threads=-1), "num_threads"),
])
def test_bad_input_raises_value_error_naming_argument(kwargs, word):
    args = dict(depth=GOOD_Z, K=(5.0, 5.0, 2.0, 2.0))
    args.update(kwargs)
    with pytest.raises(ValueError, match=word):
        estimate_normals(**args)


@pytest.mark.parametrize("args,word", [
    ((np.ones(4, np.float32), (5.0, 5.0, 2.0, 2.0)), "depth"),
    ((np.ones((3, 3), np.int32), (5.0, 5.0, 2.0, 2.0)), "depth"),
    ((np.ones((0, 3), np.float32), (5.0, 5.0, 2.0, 2.0)), "depth"),
    (([[1.0, 2.0]], (5.0, 5.0, 2.0, 2.0)), "depth"),
    ((GOOD_Z, (5.0, -1.0, 2.0, 2.0)), "fy"),
    ((GOOD_Z, np.zeros((2, 2))), "K"),
    ((GOOD_Z, (5.0, 5.0, 2.0, 2.0), "x"), "method"),
    ((GOOD_Z, (5.0, 5.0, 2.0, 2.0), "sne", "y"), "kernel"),
    ((GOOD_Z, (5.0, 5.0, 2.0, 2.0), "sne", "sobel", 0), "radius"),
    ((GOOD_Z, (5.0, 5.0, 2.0, 2.0), "sne", "sobel", 1, -3), "num_threads"),
])
def test_binding_validates_too(args, word):
    with pytest.raises(ValueError, match=word):
        _core.estimate_normals(*args)


def test_sne_plus_rejects_method():
    with pytest.raises(ValueError, match="method"):
        sne_plus(GOOD_Z, (5.0, 5.0, 2.0, 2.0), method="sne")


# --- GIL -------------------------------------------------------------------

GIL_Z = smooth_depth(0, (1000, 1500)).astype(np.float32)
GIL_K = (700.0, 700.0, 750.0, 500.0)


def _call(out=None):
    n = sne_plus(GIL_Z, GIL_K, num_threads=1)
    if out is not None:
        out.append(n)


def test_python_runs_while_sne_plus_computes():
    """While one thread is inside the C++ kernel, another keeps running Python.

    With the GIL held the main loop would stall for the whole call; it may
    only stall for scheduler slices on this shared machine."""
    for _ in range(3):
        worker = threading.Thread(target=_call)
        t0 = time.perf_counter()
        worker.start()
        last, gap, ticks = t0, 0.0, 0
        while worker.is_alive():
            now = time.perf_counter()
            gap, last, ticks = max(gap, now - last), now, ticks + 1
        duration = time.perf_counter() - t0
        if gap < 0.5 * duration and ticks > 100:
            return
    pytest.fail(f"main thread stalled {gap:.3f} s of a {duration:.3f} s call ({ticks} ticks)")


def _timed_pair():
    """Two threads call sne_plus behind a barrier; returns their (start, end) times."""
    barrier = threading.Barrier(2)
    spans = []

    def work():
        barrier.wait()
        t0 = time.perf_counter()
        _call()
        spans.append((t0, time.perf_counter()))

    workers = [threading.Thread(target=work) for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return spans


def test_two_threads_run_at_the_same_time():
    """The two calls overlap in time: with a held GIL one could not even begin
    before the other returned. Whether they overlap does not depend on how
    loaded the machine is, only on the scheduler starting the second thread
    within the first call, hence three tries. The wall-clock gain this buys
    is measured by ``bench/threads_under_load.py --part python-threads``."""
    for _ in range(3):
        (a0, a1), (b0, b1) = _timed_pair()
        if min(a1, b1) - max(a0, b0) > 0.5 * min(a1 - a0, b1 - b0):
            return
    pytest.fail(f"the calls did not overlap: {((a0, a1), (b0, b1))}")


# --- metrics and picture ---------------------------------------------------

def test_angular_error_directed_and_folded():
    a = np.zeros((2, 2, 3)); a[..., 2] = -1
    b = a.copy(); b[0, 0] = (0, -1, 0); b[0, 1] = (0, 0, 1); b[1, 1] = 0  # invalid pixel
    assert angular_error(a, b) == pytest.approx((90 + 180 + 0) / 3)
    assert angular_error(a, b, folded=True) == pytest.approx(30.0)
    m = angular_error_map(a, b)
    assert m.dtype == np.float32 and np.isnan(m[1, 1]) and m[0, 1] == pytest.approx(180)
    mask = np.array([[True, False], [True, True]])
    assert angular_error(a, b, mask=mask) == pytest.approx(45.0)
    assert np.isnan(angular_error(a, np.zeros_like(a)))
    with pytest.raises(ValueError, match="n_ref"):
        angular_error(a, b[:1])
    with pytest.raises(ValueError, match="mask"):
        angular_error(a, b, mask=np.ones(3))


def test_normals_to_rgb():
    n = np.array([[[1, 0, 0], [0, -1, 0]], [[0, 0, 0], [np.nan, 0, 0]]], np.float32)
    rgb = normals_to_rgb(n)
    assert rgb.dtype == np.uint8
    assert rgb[0, 0].tolist() == [255, 128, 128]
    assert rgb[0, 1].tolist() == [128, 0, 128]
    assert rgb[1].tolist() == [[0, 0, 0], [0, 0, 0]]
    with pytest.raises(ValueError, match="n must"):
        normals_to_rgb(np.zeros((2, 2)))


# --- real data -------------------------------------------------------------

def test_png16_decoder_matches_pillow(normal_gt_dir):
    from PIL import Image

    path = normal_gt_dir / "easy_android_3f2nrepo" / "normal.png"
    rgb16 = read_png_rgb16(path)
    rgb8 = np.asarray(Image.open(path).convert("RGB"))
    assert rgb16.shape == rgb8.shape == (480, 640, 3)
    assert np.array_equal((rgb16 >> 8).astype(np.uint8), rgb8)


def test_normal_gt_accuracy_is_sane(normal_gt_dir):
    folders = sorted(p for p in normal_gt_dir.iterdir() if p.is_dir())
    assert len(folders) == 3
    for folder in folders:
        depth, K, gt = read_normal_gt(folder)
        assert depth.shape == (480, 640) and gt.shape == (480, 640, 3)
        assert 0.1 < (depth > 0).mean() < 0.9
        assert np.array_equal(depth > 0, valid_mask(gt))
        errs = {m: angular_error(estimate_normals(depth, K, m), gt, folded=True) for m in METHODS}
        # Clean synthetic depth: a few degrees, SNE+ ahead of SNE and the 3F2N mean.
        assert 0.5 < errs["sne_plus"] < 4.0, errs
        assert errs["sne_plus"] < errs["sne"] < errs["three_f2n_mean"], errs
        # The ground truth faces the camera as ours do: directed ~ folded.
        directed = angular_error(sne_plus(depth, K), gt)
        assert directed < errs["sne_plus"] + 0.2


def test_kitti_road_normals_point_up(kitti_root):
    from sneroadseg.calib import intrinsics_from_calib
    from sneroadseg.io import read_depth_u16

    z = read_depth_u16(kitti_root / "testing" / "depth_u16" / "um_000000.png")
    K = intrinsics_from_calib(kitti_root / "testing" / "calib" / "um_000000.txt")
    n = sne_plus(z, K)
    road = n[300:, 450:800]
    m = valid_mask(road)
    assert m.mean() > 0.9
    assert (road[m][:, 1] < -0.9).mean() > 0.9  # up is -y in the camera frame


def test_docs_examples_run():
    """The Python examples of docs/normals.md run as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "normals.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 2
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/normals.md block {i}", "exec"), {})


def test_num_threads_is_the_only_thread_keyword():
    z = np.full((6, 7), 2.0, np.float32)
    with pytest.raises(TypeError, match="'threads'"):
        estimate_normals(z, K_SMALL, threads=1)
    with pytest.raises(TypeError, match="radiuss"):
        estimate_normals(z, K_SMALL, radiuss=2)
