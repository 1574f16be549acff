"""Bird's-eye view: the lookup and gathers (C++ vs NumPy), hand-checked cells, real ground truth."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sneroadseg import _core
from sneroadseg.io import read_rgb
from sneroadseg.kitti import BevLookup, Calibration, KittiRoad, bev_lookup, decode_gt, to_bev
from sneroadseg.kitti import reference as ref


def _hand_tr33(calib_path):
    """Tr33 straight from the calib text, without the library's parser."""
    rows = {}
    for line in open(calib_path):
        key, _, vals = line.partition(":")
        if vals.strip():
            rows[key.strip()] = np.array([float(v) for v in vals.split()])
    p2 = rows["P2"].reshape(3, 4)
    r0 = np.eye(4)
    r0[:3, :3] = rows["R0_rect"].reshape(3, 3)
    road = np.eye(4)
    road[:3, :] = rows["Tr_cam_to_road"].reshape(3, 4)
    tr = p2 @ r0 @ np.linalg.inv(road)
    return tr[:, [0, 2, 3]]


@pytest.fixture(scope="module")
def frames(kitti_root):
    return KittiRoad(kitti_root).frames


def test_grid_centres():
    x, z = ref.bev_centres()
    assert x.dtype == np.float32 and x.shape == (400,) and z.shape == (800,)
    assert x[0] == np.float32(-9.975) and x[-1] == np.float32(9.975)
    assert z[0] == np.float32(45.975) and z[-1] == np.float32(6.025)
    # the same float32 values as numpy.arange, which the benchmark's own code uses
    np.testing.assert_array_equal(x, np.arange(-10 + 0.025, 10, 0.05).astype(np.float32))
    np.testing.assert_array_equal(z, np.arange(46 - 0.025, 6, -0.05).astype(np.float32))


def test_cells_by_hand(kitti_root):
    calib_path = kitti_root / "training/calib/um_000000.txt"
    w, h = 1242, 375
    tr = _hand_tr33(calib_path)
    np.testing.assert_allclose(Calibration.from_file(calib_path).road_to_image, tr, rtol=1e-12)
    image = np.arange(w * h, dtype=np.float32).reshape(h, w)   # each pixel holds its own index
    bev = to_bev(image, Calibration.from_file(calib_path))
    lookup = bev_lookup(Calibration.from_file(calib_path), (w, h))
    checked_inside = checked_outside = 0
    for row, col in [(0, 0), (0, 399), (100, 200), (400, 100), (650, 320), (700, 200),
                     (799, 0), (799, 399), (760, 5)]:
        x = float(np.float32(-10 + 0.025 + 0.05 * col))
        z = float(np.float32(46 - 0.025 - 0.05 * row))
        a, b, c = tr @ np.array([x, z, 1.0])
        u, v = a / c, b / c
        if 1 <= u <= w and 1 <= v <= h:
            expect = (int(np.floor(v)) - 1) * w + int(np.floor(u)) - 1
            assert bev[row, col] == expect, (row, col, u, v)
            assert lookup.index[row, col] == expect
            checked_inside += 1
        else:
            assert bev[row, col] == 0 and lookup.index[row, col] == -1, (row, col, u, v)
            checked_outside += 1
    assert checked_inside >= 4 and checked_outside >= 2


def test_lookup_parity_on_real_calibs(frames):
    for f in frames[::4]:   # a quarter of the calibs keeps the test fast; all three image sizes occur
        calib = Calibration.from_file(f.calib)
        with Image.open(f.gt) as im:   # header only: the size
            w, h = im.size
        got = _core.kitti_bev_lookup(calib.road_to_image, w, h, 2)
        want = ref.bev_lookup(calib.road_to_image, w, h)
        np.testing.assert_array_equal(got, want, err_msg=f.name)
        np.testing.assert_array_equal(_core.kitti_bev_lookup(calib.road_to_image, w, h, 1), got)


def _near_integer_homographies():
    """Homographies that put many cell centres on or next to pixel edges and the
    image border, where the float32 fast pass must hand over to float64."""
    # u = 20 x + 209.5 = 10 + c (up to the float32 rounding of the centres),
    # v = 20 z - 100.5 = 819 - 20 r ... : every cell sits on an integer
    yield np.array([[20.0, 0, 209.5], [0, 20, -100.5], [0, 0, 1]]), 420, 820
    # the same scaled by a depth-like denominator: quotients near integers
    yield np.array([[20.0, 0, 209.5], [0, 20, -100.5], [0, 0, 1]]) * 3.7, 420, 820
    # the border exactly at a column of cell centres
    yield np.array([[20.0, 0, 200.5], [0, 1, 0], [0, 0, 1]]), 400, 60
    # a camera whose d changes sign inside the grid (and rows entirely behind it)
    yield np.array([[700.0, 600, 0], [0, 180, 500], [0.05, 1, -20]]), 1242, 375
    rng = np.random.default_rng(3)
    for _ in range(6):   # KITTI-like cameras, jittered
        tr = np.array([[721.5, 609.6, -120.9], [-11.1, 177.7, 1101.1], [-7e-5, 1.0, -0.29]])
        yield tr * (1 + 0.05 * rng.standard_normal((3, 3))), 1242, 375


@pytest.mark.parametrize("case", range(10))
def test_lookup_parity_where_float32_cannot_decide(case):
    tr, w, h = list(_near_integer_homographies())[case]
    want = ref.bev_lookup(tr, w, h)
    got = _core.kitti_bev_lookup(tr, w, h, 1)
    np.testing.assert_array_equal(got, want)
    if case < 3:
        assert (want >= 0).mean() > 0.05   # the cases do exercise valid cells
    # the fused counts sample exactly the lookup's cells
    rng = np.random.default_rng(case)
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = 255
    rgb[..., 2] = rng.integers(0, 2, (h, w)) * 255
    conf = rng.integers(0, 256, (h, w)).astype(np.uint8)
    fly = _core.kitti_gt_counts(conf, rgb, tr33=tr, num_threads=1)
    via = _core.kitti_gt_counts(conf, rgb, lookup=want, num_threads=1)
    for a, b in zip(fly, via):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("w,h", [(1, 1), (12, 1), (1, 12), (2, 2), (3, 5), (53, 37)])
def test_lookup_parity_on_tiny_images(w, h):
    # One pixel wide or high, every valid quotient is an integer: the float32
    # pass must leave all of them to float64.
    rng = np.random.default_rng(w * 100 + h)
    for _ in range(5):
        tr = np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]]) * (1 + 0.3 * rng.standard_normal((3, 3)))
        np.testing.assert_array_equal(_core.kitti_bev_lookup(tr, w, h, 1), ref.bev_lookup(tr, w, h))
    # cells landing exactly on the pixel of a 1 x 1 image
    tr = np.array([[0.0, 0, 1.0], [0, 0, 1.0], [0, 0, 1]])   # u = v = 1 exactly
    lk = _core.kitti_bev_lookup(tr, 1, 1, 1)
    np.testing.assert_array_equal(lk, ref.bev_lookup(tr, 1, 1))
    if (w, h) == (1, 1):
        assert (lk == 0).all()


@pytest.mark.parametrize("shape,dtype", [((37, 53), np.uint8), ((37, 53, 3), np.uint8),
                                         ((37, 53), np.float32), ((37, 53, 2), np.float32),
                                         ((37, 53), np.bool_)])
def test_gather_parity(shape, dtype):
    rng = np.random.default_rng(0)
    img = (rng.random(shape) * 255).astype(dtype)
    tr = np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]])   # a small synthetic camera
    lk = _core.kitti_bev_lookup(tr, shape[1], shape[0], 0)
    assert (lk >= 0).any() and (lk < 0).any()
    got = _core.kitti_bev_gather(img, lk, 0)
    assert got.dtype == img.dtype and got.shape == (800, 400) + shape[2:]
    np.testing.assert_array_equal(got, ref.bev_gather(img, lk))
    np.testing.assert_array_equal(_core.kitti_bev_gather(img, lk, 1), got)
    # non-contiguous input gives the same result
    np.testing.assert_array_equal(_core.kitti_bev_gather(np.asfortranarray(img), lk, 0), got)


def test_ground_truth_in_bev(frames):
    centre_road = 0
    for i, f in enumerate(frames):
        rgb = read_rgb(f.gt)
        lk = bev_lookup(Calibration.from_file(f.calib), (rgb.shape[1], rgb.shape[0]), num_threads=1)
        bev = to_bev(rgb, lk, num_threads=1)
        road, valid = decode_gt(bev, num_threads=1)
        # cells without an image pixel are 0: invalid, not road
        assert not valid[~lk.valid].any() and not road[~lk.valid].any()
        if i % 8 == 0:  # every valid BEV cell carries its source pixel's class
            img_road, img_valid = decode_gt(rgb, num_threads=1)
            src = lk.index[lk.valid]
            np.testing.assert_array_equal(road[lk.valid], img_road.ravel()[src])
            np.testing.assert_array_equal(valid[lk.valid], img_valid.ravel()[src])
        assert (road & valid).sum() > 10000, f.name       # road stays in the grid
        centre_road += bool((road & valid)[690:710, 195:205].all())   # ~11 m straight ahead
        # the near rows fall below the image bottom for most frames; the far corners are seen
        assert lk.valid[0, 0] and lk.valid[0, 399]
    assert centre_road >= 0.9 * len(frames)


def test_bad_inputs():
    tr = np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]])
    lk = bev_lookup(tr, (53, 37))
    with pytest.raises(ValueError, match="lookup was made for images of 53 x 37"):
        to_bev(np.zeros((40, 53), np.uint8), lk)
    with pytest.raises(ValueError, match="outside an image"):
        _core.kitti_bev_gather(np.zeros((3, 3), np.uint8), lk.index, 0)
    with pytest.raises(ValueError, match="image must be uint8, bool or float32"):
        to_bev(np.zeros((37, 53), np.float64), lk)
    with pytest.raises(ValueError, match="image must be H x W"):
        to_bev(np.zeros(5, np.uint8), lk)
    with pytest.raises(ValueError, match="tr33 must be finite"):
        _core.kitti_bev_lookup(np.full((3, 3), np.nan), 10, 10, 0)
    with pytest.raises(ValueError, match="width and height"):
        _core.kitti_bev_lookup(tr, 0, 10, 0)
    with pytest.raises(ValueError, match="lookup must have shape"):
        _core.kitti_bev_gather(np.zeros((3, 3), np.uint8), np.zeros((4, 4), np.int64), 0)
    with pytest.raises(ValueError, match="lookup must be an int64"):
        _core.kitti_bev_gather(np.zeros((3, 3), np.uint8), np.zeros((800, 400)), 0)
    with pytest.raises(ValueError, match="no Tr_cam_to_road"):
        to_bev(np.zeros((4, 4), np.uint8), Calibration(P2=np.eye(3, 4)))
    assert isinstance(lk, BevLookup) and not lk.index.flags.writeable


def test_points_behind_the_camera_are_invalid():
    # a camera looking backwards: the whole grid is behind it
    tr = np.array([[20.0, -26, 0], [0, -15, 20], [0, -1, 0]])
    assert (_core.kitti_bev_lookup(tr, 53, 37, 0) == -1).all()
    assert (ref.bev_lookup(tr, 53, 37) == -1).all()


def _ref_counts(conf, rgb, lookup):
    """The reference path: gather (if BEV), decode the colours, count."""
    if lookup is not None:
        rgb = ref.bev_gather(rgb, lookup)
        if conf.shape != (800, 400):
            conf = ref.bev_gather(conf, lookup)
    road, valid, _ = ref.decode_gt(rgb)
    return ref.frame_counts(conf, road, valid)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_fused_counts_match_the_reference_path(frames, dtype):
    rng = np.random.default_rng(7)
    for f in frames[::40]:
        rgb = read_rgb(f.gt)
        h, w = rgb.shape[:2]
        conf = rng.random((h, w))
        conf = (conf * 255).astype(np.uint8) if dtype == np.uint8 else conf.astype(dtype)
        calib = Calibration.from_file(f.calib)
        lk = bev_lookup(calib, (w, h)).index
        for lookup, c in ((None, conf), (lk, conf), (lk, ref.bev_gather(conf, lk))):
            got = _core.kitti_gt_counts(c, rgb, lookup, num_threads=0)
            want = _ref_counts(c, rgb, lookup)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            assert got[2:4] == want[2:4] and got[4] == -1
            one = _core.kitti_gt_counts(c, rgb, lookup, num_threads=1)
            np.testing.assert_array_equal(one[0], got[0])
            if lookup is not None:   # projected on the fly: the same samples
                fly = _core.kitti_gt_counts(c, rgb, tr33=calib.road_to_image, num_threads=2)
                for a, b in zip(fly, got):
                    np.testing.assert_array_equal(a, b)


def test_fused_counts_find_the_first_bad_colour():
    rng = np.random.default_rng(2)
    colours = np.array([(255, 0, 255), (255, 0, 0), (0, 0, 0), (0, 0, 255)], np.uint8)
    tr = np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]])
    for trial in range(40):
        h, w = rng.integers(1, 40, 2)
        rgb = colours[rng.integers(0, 4, (h, w))]
        for _ in range(rng.integers(0, 3)):       # a few off-colour pixels, or none
            rgb[rng.integers(0, h), rng.integers(0, w)] = rng.integers(0, 256, 3)
        _, _, first = ref.decode_gt(rgb)
        conf = np.zeros((h, w), np.uint8)
        threads = 1 + trial % 2
        assert _core.kitti_gt_counts(conf, rgb, None, num_threads=threads)[4] == first
        assert _core.kitti_decode_gt(rgb, threads)[2] == first
        lk = _core.kitti_bev_lookup(tr, w, h, 1)
        assert _core.kitti_gt_counts(conf, rgb, lk, num_threads=threads)[4] == first
        assert _core.kitti_gt_counts(conf, rgb, tr33=tr, num_threads=threads)[4] == first


def test_fused_counts_bad_inputs():
    rgb = np.zeros((37, 53, 3), np.uint8)
    lk = _core.kitti_bev_lookup(np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]]), 53, 37, num_threads=0)
    with pytest.raises(ValueError, match="confidence is 52 x 37, ground truth is 53 x 37"):
        _core.kitti_gt_counts(np.zeros((37, 52), np.uint8), rgb, None, num_threads=0)
    with pytest.raises(ValueError, match="or 400 x 800 in BEV"):
        _core.kitti_gt_counts(np.zeros((37, 52), np.uint8), rgb, lk, num_threads=0)
    with pytest.raises(ValueError, match="lookup does not fit"):
        _core.kitti_gt_counts(np.zeros((10, 10), np.uint8), rgb[:10, :10], lk, num_threads=0)
    with pytest.raises(ValueError, match="gt_rgb must be an H x W x 3 uint8"):
        _core.kitti_gt_counts(np.zeros((37, 53), np.uint8), rgb[..., 0], None, num_threads=0)
    with pytest.raises(ValueError, match="finite and in"):
        _core.kitti_gt_counts(np.full((37, 53), np.nan, np.float32), rgb, None, num_threads=0)
    # the whole map is checked, also where no BEV cell samples it
    conf = np.zeros((37, 53), np.float32)
    conf[0, 0] = 2.0
    tr = np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]])
    assert _core.kitti_bev_lookup(tr, 53, 37, 1)[lk >= 0].min() > 0   # pixel 0 is not sampled
    with pytest.raises(ValueError, match="element 0 is not"):
        _core.kitti_gt_counts(conf, rgb, tr33=tr)
    with pytest.raises(ValueError, match="element 0 is not"):
        _core.kitti_gt_counts(conf, rgb, lk)
    with pytest.raises(ValueError, match="not both"):
        _core.kitti_gt_counts(conf, rgb, lk, tr33=tr)
