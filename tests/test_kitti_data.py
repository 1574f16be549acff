"""Calibration files, the dataset index, ground-truth colours and confidence PNGs."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg.io import read_rgb, write_png
from sneroadseg.kitti import Calibration, KittiRoad, decode_gt, encode_gt, read_confidence, read_gt, write_confidence
from sneroadseg.kitti import reference as ref


def test_real_calibration(kitti_root):
    path = kitti_root / "training/calib/um_000000.txt"
    c = Calibration.from_file(path)
    assert c.P2.shape == (3, 4) and c.R0_rect.shape == (3, 3) and c.Tr_cam_to_road.shape == (3, 4)
    assert c.intrinsics == (721.5377, 721.5377, 609.5593, 172.854)
    np.testing.assert_array_equal(c.K, c.P2[:, :3])
    assert list(c.extra) == ["P0", "P1", "P3", "Tr_velo_to_cam", "Tr_imu_to_velo"]
    # a point on the road 10 m ahead lands below the principal point, near the centre column
    a, b, w = c.road_to_image @ np.array([0.0, 10.0, 1.0])
    assert 550 < a / w < 670 and 280 < b / w < 320


def test_calibration_round_trip(tmp_path, kitti_root):
    c = Calibration.from_file(kitti_root / "training/calib/uu_000065.txt")
    out = tmp_path / "sub/calib.txt"
    c.write(out)
    back = Calibration.from_file(out)
    for key, m in c.matrices().items():
        np.testing.assert_array_equal(back.matrices()[key], m)
    assert list(back.matrices()) == list(c.matrices())
    # synthetic scenes write their own set, extras included
    s = Calibration(P2=np.eye(3, 4), Tr_cam_to_road=np.eye(3, 4),
                    extra={"Tr_velo_to_cam": np.eye(3, 4), "P3": np.eye(3, 4)})
    text = s.to_text()
    assert [ln.split(":")[0] for ln in text.splitlines()] == ["P2", "R0_rect", "Tr_cam_to_road",
                                                              "Tr_velo_to_cam", "P3"]


def test_calibration_errors(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect 1 0 0\n")
    with pytest.raises(ValueError, match=f"{p}:2: malformed line"):
        Calibration.from_file(p)
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=f"{p}:1: P2 needs 12 values, got 11"):
        Calibration.from_file(p)
    p.write_text("R0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(ValueError, match=f"{p}: missing key P2"):
        Calibration.from_file(p)
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 x\n")
    with pytest.raises(ValueError, match=f"{p}:1: non-numeric value in P2"):
        Calibration.from_file(p)
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    c = Calibration.from_file(p)
    assert c.Tr_cam_to_road is None
    with pytest.raises(ValueError, match=f"{p}: calibration has no Tr_cam_to_road"):
        c.road_to_image
    with pytest.raises(FileNotFoundError):
        Calibration.from_file(tmp_path / "nope.txt")
    with pytest.raises(ValueError, match="P2 must have shape"):
        Calibration(P2=np.eye(3))


def test_dataset_index(kitti_root):
    ds = KittiRoad(kitti_root)
    assert len(ds) == 127
    assert {k: len(v) for k, v in ds.categories().items()} == {"um": 44, "umm": 48, "uu": 35}
    assert ds.missing("gt") == [] and ds.missing("calib") == [] and ds.missing("image") == []
    assert set(ds.missing("depth")) == {f.name for f in ds} - {"uu_000000", "uu_000001"}
    f = ds["um_road_000000"]
    assert f.name == "um_000000" and f.gt.name == "um_road_000000.png" and f.depth is None
    assert f.gt_name == "um_road_000000"
    test = KittiRoad(kitti_root, "testing")
    assert [x.name for x in test] == ["um_000000"] and test.missing("gt") == ["um_000000"]
    with pytest.raises(FileNotFoundError, match="gt_image_2/um_road_000000.png"):
        test.require("gt")
    with pytest.raises(FileNotFoundError, match="no 'validation' split"):
        KittiRoad(kitti_root, "validation")


def test_dataset_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such KITTI road root"):
        KittiRoad(tmp_path / "none")
    (tmp_path / "training/image_2").mkdir(parents=True)
    (tmp_path / "training/image_2/notes.txt").write_text("x")
    with pytest.raises(ValueError, match="no KITTI road frames"):
        KittiRoad(tmp_path)
    for i in range(7):
        (tmp_path / f"training/image_2/uu_{i:06d}.png").touch()
    ds = KittiRoad(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"7 file\(s\) missing: calib/uu_000000.txt.* \.\.\."):
        ds.require("calib")
    with pytest.raises(ValueError, match="kind must be one of"):
        ds.missing("lidar")


def test_ground_truth_colours(kitti_root):
    rgb = read_rgb(kitti_root / "training/gt_image_2/um_road_000000.png")
    road, valid = decode_gt(rgb)
    r, v, bad = ref.decode_gt(rgb)
    assert bad == -1
    np.testing.assert_array_equal(road, r)
    np.testing.assert_array_equal(valid, v)
    excluded = road & ~valid
    again = encode_gt(road & valid, valid, excluded)
    np.testing.assert_array_equal(again, rgb)   # the four colours survive a round trip
    bad_rgb = rgb.copy()
    bad_rgb[10, 20] = (255, 0, 128)
    with pytest.raises(ValueError, match=r"pixel \(row 10, col 20\) has colour \(255, 0, 128\)"):
        decode_gt(bad_rgb)
    with pytest.raises(ValueError, match="must be H x W x 3"):
        decode_gt(rgb[..., :2])
    with pytest.raises(ValueError, match="must be uint8"):
        decode_gt(rgb.astype(np.float32))


def test_read_gt_names_the_file(tmp_path):
    p = tmp_path / "um_road_000001.png"
    write_png(p, np.full((4, 5, 3), 7, np.uint8))
    with pytest.raises(ValueError, match="um_road_000001.png: pixel"):
        read_gt(p)


def test_confidence_files(tmp_path):
    p = tmp_path / "c.png"
    prob = np.array([[0.0, 0.5, 1.0], [0.002, 0.998, 0.25]])
    write_confidence(p, prob)
    got = read_confidence(p)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, np.rint(prob * 255).astype(np.uint8))
    write_confidence(p, got)          # uint8 passes through
    np.testing.assert_array_equal(read_confidence(p), got)
    for bad in (np.array([[1.5]]), np.array([[np.nan]]), np.array([[1]], np.int32)):
        with pytest.raises(ValueError):
            write_confidence(tmp_path / "bad.png", bad)
    assert not (tmp_path / "bad.png").exists()
    write_png(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="expected an 8-bit grey PNG"):
        read_confidence(tmp_path / "rgb.png")
