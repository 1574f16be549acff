"""``sneroadseg depth``: single scans, disparity, the KITTI folder form, and its error messages."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg.calib import write_calib
from sneroadseg.cli import main
from sneroadseg.depth import write_velodyne
from sneroadseg.io import read_depth_u16, write_png

K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 15.0], [0.0, 0.0, 1.0]])
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
W, H = 80, 30


def _wall_scan(dist=12.0):
    """A wall facing the camera at x = dist (LiDAR frame): depth is dist everywhere."""
    y, z = np.meshgrid(np.linspace(-6, 6, 90), np.linspace(-3, 3, 40))
    return np.column_stack([np.full(y.size, dist), y.ravel(), z.ravel(), np.full(y.size, 0.4)])


@pytest.fixture()
def frame_files(tmp_path):
    scan, calib = tmp_path / "scan.bin", tmp_path / "calib.txt"
    write_velodyne(scan, _wall_scan())
    write_calib(calib, {"P2": np.hstack([K, np.zeros((3, 1))]), "R0_rect": np.eye(3), "Tr_velo_to_cam": TR,
                        "P3": np.hstack([K, [[-100.0 * 0.5], [0], [0]]])})
    return scan, calib


@pytest.mark.parametrize("method", ["linear", "nearest"])
def test_single_scan(frame_files, tmp_path, capsys, method):
    scan, calib = frame_files
    out = tmp_path / "d.png"
    rc = main(["depth", "--velodyne", str(scan), "--calib", str(calib), "-o", str(out),
               "--size", f"{W}x{H}", "--method", method])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    d = read_depth_u16(out)
    assert d.shape == (H, W) and d.min() == pytest.approx(12.0) and d.max() == pytest.approx(12.0)


def test_scan_size_from_the_sibling_image(tmp_path):
    root = tmp_path / "training"
    write_velodyne(root / "velodyne" / "um_000001.bin", _wall_scan())
    write_calib(root / "calib" / "um_000001.txt",
                {"P2": np.hstack([K, np.zeros((3, 1))]), "Tr_velo_to_cam": TR})
    write_png(root / "image_2" / "um_000001.png", np.zeros((H, W, 3), np.uint8))
    out = tmp_path / "d.png"
    assert main(["depth", "--velodyne", str(root / "velodyne" / "um_000001.bin"),
                 "--calib", str(root / "calib" / "um_000001.txt"), "-o", str(out)]) == 0
    assert read_depth_u16(out).shape == (H, W)


def test_far_depth_saturates(tmp_path, frame_files):
    scan, calib = frame_files
    write_velodyne(scan, _wall_scan(dist=90.0))
    out = tmp_path / "d.png"
    assert main(["depth", "--velodyne", str(scan), "--calib", str(calib), "-o", str(out),
                 "--size", f"{W}x{H}"]) == 0
    assert read_depth_u16(out).max() == pytest.approx(65.535)


def test_disparity(tmp_path, frame_files):
    _, calib = frame_files
    disp = tmp_path / "disp.png"
    write_png(disp, np.array([[0, 256 * 10], [256 * 25, 256 * 50]], np.uint16))
    out = tmp_path / "d.png"
    assert main(["depth", "--disparity", str(disp), "--calib", str(calib), "-o", str(out)]) == 0
    # fx * B = 100 * 0.5 = 50 m px.
    np.testing.assert_allclose(read_depth_u16(out), [[0, 5.0], [2.0, 1.0]], atol=1e-3)


def test_kitti_folder_on_a_synthetic_set(tmp_path, capsys):
    from sneroadseg.synth import SceneConfig, write_dataset

    names = write_dataset(tmp_path, 2, seed=5, config=SceneConfig(size=(310, 94)), lidar=True, progress=False)
    split = tmp_path / "training"
    exact = {n: read_depth_u16(split / "depth_u16" / f"{n}.png") for n in names}
    assert main(["depth", "--kitti", str(tmp_path), "--quiet"]) == 0
    assert "wrote 0, kept 2" in capsys.readouterr().out          # existing maps are kept
    assert main(["depth", "--kitti", str(tmp_path), "--overwrite", "--quiet"]) == 0
    assert "wrote 2" in capsys.readouterr().out
    for n in names:
        d = read_depth_u16(split / "depth_u16" / f"{n}.png")
        m = (d > 0) & (exact[n] > 0)
        assert m.mean() > 0.4
        assert np.median(np.abs(d[m] - exact[n][m]) / exact[n][m]) < 0.01


@pytest.mark.parametrize("case, match", [
    ("odd_size", "not a multiple of 16"),
    ("no_tr", "missing key Tr_velo_to_cam"),
    ("empty", "empty scan"),
    ("no_size", "image size unknown"),
    ("no_calib", "--calib is required"),
])
def test_errors_name_the_file(tmp_path, capsys, frame_files, case, match):
    scan, calib = frame_files
    args = ["depth", "--velodyne", str(scan), "--calib", str(calib), "-o", str(tmp_path / "d.png"),
            "--size", f"{W}x{H}"]
    if case == "odd_size":
        scan.write_bytes(b"\0" * 24)
    elif case == "no_tr":
        write_calib(calib, {"P2": np.hstack([K, np.zeros((3, 1))])})
    elif case == "empty":
        scan.write_bytes(b"")
    elif case == "no_size":
        args = args[:-2]
    elif case == "no_calib":
        args = ["depth", "--velodyne", str(scan), "-o", str(tmp_path / "d.png")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err
    if case in ("odd_size", "empty"):
        assert str(scan) in err
    if case == "no_tr":
        assert str(calib) in err
    assert not (tmp_path / "d.png").exists()


def test_kitti_folder_reports_bad_frames(tmp_path, capsys):
    split = tmp_path / "training"
    write_velodyne(split / "velodyne" / "um_000000.bin", _wall_scan())
    (split / "velodyne" / "um_000001.bin").write_bytes(b"\0" * 7)
    for n in ("um_000000", "um_000001"):
        write_calib(split / "calib" / f"{n}.txt", {"P2": np.hstack([K, np.zeros((3, 1))]), "Tr_velo_to_cam": TR})
        write_png(split / "image_2" / f"{n}.png", np.zeros((H, W, 3), np.uint8))
    assert main(["depth", "--kitti", str(tmp_path), "--quiet"]) == 1
    cap = capsys.readouterr()
    assert "wrote 1" in cap.out and "um_000001.bin" in cap.err
    assert (split / "depth_u16" / "um_000000.png").exists()
