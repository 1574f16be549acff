"""Dense depth: .bin scans, projection by hand, densification (C++ vs SciPy), disparity, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies

from sneroadseg import _core
from sneroadseg.calib import Calibration, write_calib
from sneroadseg.depth import (
    baseline_from_calib,
    densify,
    densify_stats,
    depth_from_velodyne,
    disparity_to_depth,
    project_points,
    read_velodyne,
    velo_to_rect,
    write_velodyne,
)
from sneroadseg.depth.reference import densify_reference, griddata_reference, reduce_points

# Camera 2 with a KITTI-like offset column, the Velodyne axes, a mount offset.
P2 = np.array([[700.0, 0.0, 600.0, 70.0], [0.0, 700.0, 180.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.1], [1.0, 0.0, 0.0, -0.2]])
SHAPE = (375, 1242)


def _calib(**extra):
    c = {"P2": P2, "R0_rect": np.eye(3), "Tr_velo_to_cam": TR}
    c.update(extra)
    return c


# --- projection -------------------------------------------------------------

def test_projection_by_hand():
    # velo (10, 1, -1) -> cam (-y, -z, x) + t = (-1, 1.1, 9.8);
    # P2: a = -700 + 600 * 9.8 + 70 = 5250, b = 770 + 180 * 9.8 = 2534, w = 9.8.
    pts = np.array([[10.0, 1.0, -1.0, 0.3],
                    [-10.0, 0.0, 0.0, 0.3],      # behind the camera
                    [10.0, -50.0, 0.0, 0.3]],    # in front, far right of the image
                   np.float32)
    p = project_points(pts, _calib(), SHAPE)
    assert p.index.tolist() == [0]
    assert p.u[0] == pytest.approx(5250 / 9.8, abs=1e-4)
    assert p.v[0] == pytest.approx(2534 / 9.8, abs=1e-4)
    assert p.z[0] == pytest.approx(9.8, abs=1e-5)
    assert (p.rows[0], p.cols[0]) == (259, 536)     # round(258.57), round(535.71)


def test_projection_applies_r0_rect():
    # R0_rect rotates the camera frame by 90 degrees about z: x_rect = (-1.1, -1, 9.8).
    r0 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p = project_points(np.array([[10.0, 1.0, -1.0]]), _calib(R0_rect=r0), SHAPE)
    assert p.u[0] == pytest.approx((-770 + 5880 + 70) / 9.8, abs=1e-4)
    assert p.v[0] == pytest.approx((-700 + 1764) / 9.8, abs=1e-4)


def test_projection_depth_is_camera_z_and_min_depth():
    pts = np.array([[5.0, 0.0, 0.1], [0.25, 0.0, 0.1]])   # cam z = 4.8 and 0.05, on the optical axis
    calib = _calib(P2=np.hstack([P2[:, :3], np.zeros((3, 1))]))
    p = project_points(pts, calib, SHAPE)
    assert p.z.tolist() == pytest.approx([4.8])
    assert (p.u[0], p.v[0]) == pytest.approx((600.0, 180.0))
    p = project_points(pts, calib, SHAPE, min_depth=0.01)
    assert len(p.z) == 2


def test_projection_drops_nan_with_warning():
    pts = np.array([[10.0, 1.0, -1.0, 0], [np.nan, 0, 0, 0], [10.0, np.inf, 0, 0]], np.float32)
    with pytest.warns(RuntimeWarning, match="2 scan points"):
        p = project_points(pts, _calib(), SHAPE)
    assert p.index.tolist() == [0] and p.dropped_nonfinite == 2


def test_projection_needs_tr_velo_to_cam(tmp_path):
    with pytest.raises(ValueError, match="Tr_velo_to_cam"):
        project_points(np.zeros((1, 4)), Calibration.from_entries({"P2": P2}, source="c.txt"), SHAPE)
    scan, calib = tmp_path / "s.bin", tmp_path / "c.txt"
    write_velodyne(scan, np.array([[10.0, 1.0, -1.0, 0.5]]))
    write_calib(calib, {"P2": P2, "R0_rect": np.eye(3)})
    with pytest.raises(ValueError, match=r"c\.txt.*missing key Tr_velo_to_cam"):
        depth_from_velodyne(scan, calib, SHAPE)


@pytest.mark.parametrize("bad", [np.zeros((3, 5)), np.zeros(4), np.array([["a"] * 4])])
def test_projection_rejects_bad_points(bad):
    with pytest.raises(ValueError, match="points"):
        project_points(bad, _calib(), SHAPE)


# --- .bin files --------------------------------------------------------------

def test_velodyne_roundtrip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    write_velodyne(tmp_path / "a.bin", pts)
    assert (tmp_path / "a.bin").stat().st_size == 1600
    np.testing.assert_array_equal(read_velodyne(tmp_path / "a.bin"), pts)


def test_velodyne_bad_files(tmp_path):
    (tmp_path / "odd.bin").write_bytes(b"\0" * 20)
    with pytest.raises(ValueError, match=r"odd\.bin.*not a multiple of 16"):
        read_velodyne(tmp_path / "odd.bin")
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.bin.*empty scan"):
        read_velodyne(tmp_path / "empty.bin")
    with pytest.raises(FileNotFoundError, match="missing.bin"):
        read_velodyne(tmp_path / "missing.bin")


def test_scan_with_no_point_in_view_is_an_error(tmp_path):
    scan, calib = tmp_path / "s.bin", tmp_path / "c.txt"
    write_velodyne(scan, np.array([[-10.0, 0.0, 0.0, 0.5]]))      # behind
    write_calib(calib, _calib())
    with pytest.raises(ValueError, match="no scan point projects"):
        depth_from_velodyne(scan, calib, SHAPE)


# --- densification -----------------------------------------------------------

def _smooth_points(rng, n, shape, vmin=0.0):
    """Scattered points on a smooth, slanted depth field (a road-like 1/v ramp plus waves)."""
    h, w = shape
    u = rng.uniform(-0.5, w - 0.5, n)
    v = rng.uniform(vmin, h - 0.5, n)
    z = 2000.0 / (v + 60.0) + 0.5 * np.sin(u / 17.0)
    return u, v, z


def test_plane_is_reproduced_exactly():
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-0.5, 99.4, 400), rng.uniform(-0.5, 59.4, 400)
    z = 20.0 + 0.05 * u - 0.1 * v
    d = densify(u, v, z, (60, 100), top_window=None)
    gy, gx = np.mgrid[0:60, 0:100]
    m = d > 0
    assert m.mean() > 0.8
    np.testing.assert_allclose(d[m], (20.0 + 0.05 * gx - 0.1 * gy)[m], atol=2e-4)


@pytest.mark.parametrize("method", ["linear", "nearest"])
def test_parity_with_scipy_reference(method):
    rng = np.random.default_rng(2)
    shape = (90, 300)
    u, v, z = _smooth_points(rng, 3500, shape)
    d = densify(u, v, z, shape, method, top_window=None)
    ref = densify_reference(u, v, z, shape, method)
    mc, mr = d > 0, ref > 0
    # Masks: only pixel centres on the hull boundary may differ.
    assert (mc != mr).sum() <= 0.0005 * mc.size
    both = mc & mr
    diff = np.abs(d[both] - ref[both])
    # Values: Delaunay ties and the 1/1024-pixel snapping may move a few pixels.
    assert np.mean(diff < 1e-3) > 0.995
    assert np.quantile(diff, 0.999) < 0.05
    # The reference is griddata itself when the filters are off.
    g = griddata_reference(u, v, z, shape, method)
    np.testing.assert_allclose(ref, g, atol=1e-4)


def test_parity_with_filters():
    rng = np.random.default_rng(3)
    shape = (100, 300)
    u, v, z = _smooth_points(rng, 1500, shape, vmin=20.0)
    u = np.r_[u, 150.0]; v = np.r_[v, 5.0]; z = np.r_[z, 40.0]        # a lone high point: long triangles
    for kw in ({"max_edge": 12.0}, {"top_window": 2}, {"max_edge": 8.0, "top_window": 0}):
        d = densify(u, v, z, shape, **kw)
        ref = densify_reference(u, v, z, shape, **kw)
        assert ((d > 0) != (ref > 0)).sum() <= 0.001 * d.size, kw
        both = (d > 0) & (ref > 0)
        assert np.mean(np.abs(d[both] - ref[both]) < 1e-3) > 0.99, kw


def test_top_clip_never_invents_depth_above_the_top_points():
    # A top "beam" that sags in the middle (like a scan's top beam seen by
    # the camera): the hull chord between its ends lies above the sag.
    w, h = 200, 80
    u = np.arange(0, w, 2.0)
    top_v = 10.0 + 15.0 * np.sin(np.pi * u / (w - 1))
    rows = [top_v + k * 5.0 for k in range(12)]
    uu = np.tile(u, len(rows)); vv = np.concatenate(rows)
    inside = vv < h - 0.5
    uu, vv = uu[inside], vv[inside]
    zz = 30.0 - 0.2 * vv
    top = np.interp(np.arange(w), u, top_v)
    rows_idx = np.arange(h)[:, None]
    off = densify(uu, vv, zz, (h, w), top_window=None)
    on = densify(uu, vv, zz, (h, w))
    above = rows_idx < np.floor(top + 0.5)[None, :] - 1      # clearly above the top points
    assert (off[above] > 0).sum() > 500                       # griddata's hull invents depth there
    assert (on[above] > 0).sum() == 0
    # Below the top points the clip changes nothing.
    below = rows_idx >= np.ceil(top + 0.5)[None, :] + 1
    np.testing.assert_array_equal(on[below], off[below])


def test_duplicates_keep_the_nearest_point():
    u = np.array([0.0, 10.0, 0.0, 10.0, 5.1, 5.0])
    v = np.array([0.0, 0.0, 10.0, 10.0, 5.0, 5.0])
    z = np.array([10.0, 10.0, 10.0, 10.0, 30.0, 2.0])       # two points in pixel (5, 5)
    d, st = densify_stats(u, v, z, (11, 11), top_window=None)
    assert st["points_unique"] == 5
    assert d[5, 5] == pytest.approx(2.0)


def test_outside_and_invalid_points_are_ignored():
    u = np.array([-0.5, 9.4999, 0.0, 9.5, np.nan, 3.0, 3.0])
    v = np.array([0.0, 0.0, 9.0, 0.0, 1.0, 3.0, 4.0])
    z = np.array([5.0, 5.0, 5.0, 5.0, 5.0, -1.0, np.inf])
    with pytest.warns(RuntimeWarning, match="3 points"):
        d, st = densify_stats(u, v, z, (10, 10), margin=0)
    assert st["points_outside"] == 1 and st["points_invalid"] == 3 and st["points_unique"] == 3
    assert d[0, 0] == pytest.approx(5.0) and d[0, 9] == pytest.approx(5.0)


def test_margin_points_cover_the_border():
    # Points on a 3-pixel lattice from -4 to 24: the image (20 x 20) border
    # lies between lattice lines that are partly outside the image.
    g = np.arange(-4.0, 25.0, 3.0)
    gu, gv = np.meshgrid(g, g)
    u, v = gu.ravel(), gv.ravel()
    z = 10.0 + 0.1 * u + 0.2 * v
    inner = densify(u, v, z, (20, 20), margin=0, top_window=None)
    full = densify(u, v, z, (20, 20), margin=16, top_window=None)
    assert not inner[:, 19].any() and not inner[19, :].any()     # beyond the last in-image points
    assert full.all()
    gy, gx = np.mgrid[0:20, 0:20]
    np.testing.assert_allclose(full, 10.0 + 0.1 * gx + 0.2 * gy, atol=1e-4)
    ref = densify_reference(u, v, z, (20, 20), margin=16)
    np.testing.assert_allclose(full, ref, atol=1e-4)
    _, st = densify_stats(u, v, z, (20, 20), margin=2)
    assert st["points_outside"] == u.size - np.sum((u >= -2.5) & (u < 21.5) & (v >= -2.5) & (v < 21.5))


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_points_give_an_empty_map(n):
    d = densify(np.arange(n, dtype=float), np.zeros(n), np.ones(n), (5, 5))
    assert d.shape == (5, 5) and not d.any()


def test_collinear_points_give_an_empty_map():
    t = np.linspace(0, 9, 10)
    d, st = densify_stats(t, t, np.full(10, 3.0), (10, 10))
    assert not d.any() and st["triangles"] == 0 and st["points_skipped"] == 10


def test_grid_of_cocircular_points_is_robust():
    # Every quad of an integer grid is cocircular: the worst case for Delaunay.
    gy, gx = np.mgrid[0:40, 0:60]
    z = 5.0 + 0.1 * gx + 0.05 * gy
    d, st = densify_stats(gx.ravel().astype(float), gy.ravel().astype(float), z.ravel(), (40, 60),
                          top_window=None)
    assert st["triangles"] == 2 * 39 * 59 and st["points_skipped"] == 0
    np.testing.assert_allclose(d, z, atol=1e-5)


@pytest.mark.parametrize("method", ["linear", "nearest"])
def test_thread_count_does_not_change_the_result(method):
    rng = np.random.default_rng(4)
    shape = (200, 500)
    u, v, z = _smooth_points(rng, 8000, shape)
    z = z + rng.normal(0, 0.3, z.size)
    a = densify(u, v, z, shape, method, num_threads=1)
    b = densify(u, v, z, shape, method, num_threads=2)
    c = densify(u, v, z, shape, method, num_threads=3)
    assert a.tobytes() == b.tobytes() == c.tobytes()


def test_concurrent_calls_give_the_serial_result():
    # Calls from several Python threads at once: one shares the helper
    # threads, the others run on their own thread; all must match.
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(6)
    shape = (150, 400)
    inputs = []
    for _ in range(6):
        u, v, z = _smooth_points(rng, 6000, shape)
        inputs.append((u, v, z + rng.normal(0, 0.2, z.size)))
    want = [densify(u, v, z, shape, num_threads=1) for u, v, z in inputs]
    with ThreadPoolExecutor(max_workers=3) as pool:
        got = list(pool.map(lambda a: densify(*a, shape, num_threads=2), inputs * 3))
    for k, g in enumerate(got):
        assert g.tobytes() == want[k % len(inputs)].tobytes()


def test_input_order_does_not_change_the_result():
    rng = np.random.default_rng(5)
    shape = (80, 200)
    u, v, z = _smooth_points(rng, 3000, shape)
    perm = rng.permutation(u.size)
    a = densify(u, v, z, shape)
    b = densify(u[perm], v[perm], z[perm], shape)
    assert a.tobytes() == b.tobytes()


def test_reduce_points_matches_kernel_count():
    rng = np.random.default_rng(6)
    u, v, z = _smooth_points(rng, 5000, (50, 100))
    _, st = densify_stats(u, v, z, (50, 100))
    assert st["points_unique"] == len(reduce_points(u, v, z, (50, 100))[0])


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "cubic"}, "method"),
    ({"max_edge": 0.0}, "max_edge"),
    ({"max_edge": float("nan")}, "max_edge"),
    ({"top_window": -2}, "top_window"),
    ({"margin": -1}, "margin"),
    ({"shape": (0, 5)}, "shape"),
    ({"shape": (5,)}, "shape"),
    ({"u": np.zeros((2, 2))}, "u must be 1-D"),
    ({"z": np.zeros(3)}, "same length"),
])
def test_densify_bad_arguments(kwargs, match):
    args = {"u": np.zeros(4), "v": np.zeros(4), "z": np.ones(4), "shape": (5, 5)}
    args.update(kwargs)
    shape = args.pop("shape")
    with pytest.raises(ValueError, match=match):
        densify(args.pop("u"), args.pop("v"), args.pop("z"), shape, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"u": np.zeros(3, complex)}, "u: expected a real"),
    ({"v": np.zeros(3, bool)}, "v: expected a real"),
    ({"z": "abc"}, "z: expected"),
    ({"u": np.zeros((3, 1))}, "u: expected a 1-D"),
    ({"v": np.zeros(4)}, "lengths differ"),
    ({"height": 0}, "height"),
    ({"width": 40000}, "width"),
    ({"method": "spline"}, "method"),
    ({"max_edge": -1.0}, "max_edge"),
    ({"top_window": -5}, "top_window"),
    ({"num_threads": -1}, "num_threads"),
    ({"margin": 2000}, "margin"),
    ({"width": 32760, "margin": 10}, "margin"),
])
def test_binding_validates_arguments(kwargs, match):
    args = dict(u=np.zeros(3), v=np.zeros(3), z=np.ones(3), height=4, width=4, method="linear",
                max_edge=np.inf, top_window=-1, num_threads=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        _core.densify_points(**args)


def test_binding_fuzz_never_crashes():
    rng = np.random.default_rng(7)
    specials = np.array([0.0, -0.5, np.nan, np.inf, -np.inf, 1e300, -1e300, 5e-7, 1e-6])
    for _ in range(150):
        n = int(rng.integers(0, 300))
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        cols = []
        for scale in (w, h, 50.0):
            a = rng.uniform(-5, scale + 5, n)
            if n and rng.random() < 0.5:
                a[rng.integers(0, n, 5)] = rng.choice(specials, 5)
            if rng.random() < 0.3:
                a = np.round(a)                      # exact duplicates and collinear runs
            with np.errstate(over="ignore", invalid="ignore"):
                cols.append(a.astype(rng.choice([np.float32, np.float64, np.int32])))
        method = rng.choice(["linear", "nearest"])
        d, st = _core.densify_points(*cols, width=w, height=h, method=method,
                                     max_edge=float(rng.choice([np.inf, 0.5, 3.0])), top_window=int(rng.integers(-1, 4)),
                                     margin=int(rng.integers(0, 8)), num_threads=int(rng.integers(0, 3)))
        assert d.shape == (h, w) and d.dtype == np.float32
        assert np.all(np.isfinite(d)) and np.all(d >= 0)
        assert st["points_in"] == n
        zs = np.asarray(cols[2], np.float64)
        ok = np.isfinite(zs) & (zs > 1e-6) & (zs < 1e6)
        if d.any():                                  # interpolated depth stays within the data
            assert d.max() <= zs[ok].max() * (1 + 1e-6) and d[d > 0].min() >= zs[ok].min() * (1 - 1e-6)


# --- disparity ---------------------------------------------------------------

def test_baseline_from_the_real_kitti_calib(kitti_root):
    path = kitti_root / "training" / "calib" / "um_000000.txt"
    fx, b = baseline_from_calib(Calibration.from_file(path))
    assert fx == pytest.approx(721.5377)
    assert b == pytest.approx((44.85728 + 339.5242) / 721.5377, rel=1e-6)
    assert 0.53 < b < 0.54                            # KITTI's stereo rig: 0.54 m between cameras 0 and 1


def test_disparity_to_depth():
    d = np.array([[0.0, 25.6, -3.0], [np.nan, np.inf, 256.0]])
    z = disparity_to_depth(d, 700.0, 0.5)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z, [[0, 700 * 0.5 / 25.6, 0], [0, 0, 700 * 0.5 / 256]], rtol=1e-6)


def test_disparity_png_roundtrip(tmp_path):
    from sneroadseg.depth import depth_from_disparity_file
    from sneroadseg.io import write_png

    raw = np.array([[0, 256 * 10, 256 * 40 + 128]], np.uint16)
    write_png(tmp_path / "d.png", raw)
    write_calib(tmp_path / "c.txt", {"P2": P2, "P3": P2 - np.array([[0, 0, 0, 350.0], [0] * 4, [0] * 4])})
    z = depth_from_disparity_file(tmp_path / "d.png", tmp_path / "c.txt")
    np.testing.assert_allclose(z, [[0, 700 * 0.5 / 10, 700 * 0.5 / 40.5]], rtol=1e-6)


def test_disparity_bad_input(tmp_path):
    with pytest.raises(ValueError, match="P3"):
        baseline_from_calib(Calibration.from_entries({"P2": P2}, source="c.txt"))
    with pytest.raises(ValueError, match="baseline"):
        baseline_from_calib({"P2": P2, "P3": P2 + np.array([[0, 0, 0, 350.0], [0] * 4, [0] * 4])})
    with pytest.raises(ValueError, match="disparity"):
        disparity_to_depth(np.zeros(5), 700.0, 0.5)
    with pytest.raises(ValueError, match="fx and baseline"):
        disparity_to_depth(np.zeros((2, 2)), 700.0, 0.0)


def test_projection_with_a_real_kitti_calib(kitti_root):
    """Points placed in camera 2's rectified frame, carried into the Velodyne frame with the
    inverse of the real R0_rect @ Tr_velo_to_cam, must project where P2 puts them."""
    path = kitti_root / "training" / "calib" / "umm_000010.txt"
    calib = Calibration.from_file(path)
    rng = np.random.default_rng(8)
    rect = np.column_stack([rng.uniform(-8, 8, 200), rng.uniform(-1, 1.7, 200), rng.uniform(4, 60, 200)])
    velo = (np.linalg.inv(velo_to_rect(calib)) @ np.c_[rect, np.ones(200)].T).T[:, :3]
    p = project_points(velo, calib, SHAPE, min_depth=0.1)
    hom = rect @ calib.P2[:, :3].T + calib.P2[:, 3]
    u, v = hom[:, 0] / hom[:, 2], hom[:, 1] / hom[:, 2]
    inside = (u >= -0.5) & (u < SHAPE[1] - 0.5) & (v >= -0.5) & (v < SHAPE[0] - 0.5)
    assert inside.sum() > 50 and p.index.tolist() == np.nonzero(inside)[0].tolist()
    np.testing.assert_allclose(p.u, u[inside], atol=1e-6)
    np.testing.assert_allclose(p.v, v[inside], atol=1e-6)
    np.testing.assert_allclose(p.z, hom[inside, 2], atol=1e-9)
    # The rectified z is the depth up to camera 2's small offset along z (P2[2, 3]).
    np.testing.assert_allclose(p.z, rect[inside, 2] + calib.P2[2, 3], atol=1e-9)


def test_densify_in_a_forked_child():
    # A child forked after the helper threads started has none of them: it
    # must still densify (on its own thread), not wait for them.
    import multiprocessing as mp

    rng = np.random.default_rng(8)
    shape = (100, 300)
    u, v, z = _smooth_points(rng, 5000, shape)
    want = densify(u, v, z, shape, num_threads=2)   # starts the helpers here
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        got = pool.apply_async(densify, (u, v, z, shape), {"num_threads": 2}).get(timeout=60)
    assert got.tobytes() == want.tobytes()


def _boundary_count(x, y):
    """Points on the convex hull's boundary, collinear ones included (exact, integer coordinates)."""
    from scipy.spatial import ConvexHull

    pts = np.c_[x, y].astype(np.int64)
    hull = ConvexHull(pts.astype(float))
    on = np.zeros(len(pts), bool)
    for a, b in hull.simplices:
        pa, pb = pts[a], pts[b]
        d = pb - pa
        cross = d[0] * (pts[:, 1] - pa[1]) - d[1] * (pts[:, 0] - pa[0])
        within = (np.minimum(pa, pb) <= pts).all(1) & (pts <= np.maximum(pa, pb)).all(1)
        on |= (cross == 0) & within
    return int(on.sum())


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=strategies.integers(0, 2**32 - 1),
       kind=strategies.sampled_from(["uniform", "grid", "lines", "clusters"]),
       n=strategies.integers(3, 400))
def test_triangle_count_is_that_of_a_triangulation(seed, kind, n):
    # Any triangulation of P points with B of them on the hull boundary has
    # 2 P - 2 - B triangles: a check of the divide and conquer on random,
    # cocircular (grid), collinear (lines) and clustered sets, at any size.
    rng = np.random.default_rng(seed)
    w, h = 64, 48
    if kind == "uniform":
        q = rng.integers(0, w * 1024, (n, 2))
    elif kind == "grid":
        q = rng.integers(0, 16, (n, 2)) * 3 * 1024 + 512
    elif kind == "lines":
        t = rng.integers(0, w * 1024, n)
        q = np.c_[t, (t // 3 + rng.integers(0, 3, n) * 9000) % (h * 1024)]
    else:
        c = rng.integers(0, 40 * 1024, (4, 2))
        q = c[rng.integers(0, 4, n)] + rng.integers(0, 3 * 1024, (n, 2))
    q[:, 1] %= h * 1024
    # Exactly on the kernel's 1/1024-pixel grid (pixel centres at integers).
    u, v = q[:, 0] / 1024 - 0.5, q[:, 1] / 1024 - 0.5
    z = rng.uniform(1, 50, n)
    _, st_ = densify_stats(u, v, z, (h, w), top_window=None, margin=0)
    # One point per pixel (the kernel keeps the nearest).
    pix = (q[:, 1] // 1024) * w + q[:, 0] // 1024
    order = np.lexsort((np.arange(n), z, pix))
    keep = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    x, y = q[keep, 0], q[keep, 1]
    p = len(keep)
    assert st_["points_unique"] == p
    d = np.c_[x - x[0], y - y[0]]
    k = d[1]   # points are distinct: a nonzero direction
    collinear = p < 3 or not np.any(k[0] * d[:, 1] - k[1] * d[:, 0])
    if collinear:
        assert st_["triangles"] == 0
    else:
        assert st_["triangles"] == 2 * p - 2 - _boundary_count(x, y)
