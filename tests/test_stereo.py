"""Depth from a stereo pair: the synthetic right camera, SGBM + left-right check, the CLI and its errors."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from sneroadseg.calib import Calibration
from sneroadseg.cli import main
from sneroadseg.depth import StereoParams, depth_from_stereo, depth_from_stereo_files, lr_check, stereo_disparity
from sneroadseg.io import read_depth_u16, read_u16, write_png
from sneroadseg.synth import STEREO_BASELINE, SceneConfig, render, render_right, sample_scene, write_dataset

SIZE = (621, 188)   # half a KITTI frame: 64 disparities by default


@pytest.fixture(scope="module")
def pair():
    scene = sample_scene(3, SceneConfig(size=SIZE))
    frame = render(scene)
    return frame, render_right(scene)


def _plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least-squares plane: unit normal (y < 0: up) and distance of the camera from it."""
    c = points.mean(0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][2]
    n = -n if n[1] > 0 else n
    return n, float(abs(n @ c))


def _points(depth, K, sel):
    v, u = np.nonzero(sel)
    z = depth[sel].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)


def test_synthetic_rig_has_the_kitti_baseline(pair):
    frame, right = pair
    fx, b = Calibration.of(frame.calib).baseline
    assert b == pytest.approx(STEREO_BASELINE) and fx == pytest.approx(frame.K[0, 0])
    assert right.shape == frame.rgb.shape and right.dtype == np.uint8
    assert not np.array_equal(right, frame.rgb)


def test_stereo_recovers_the_road_plane(pair):
    """Tolerances: road pixels >= 90 % valid, median depth error < 2 %, plane within 0.5 deg and 3 cm."""
    frame, right = pair
    depth = depth_from_stereo(frame.rgb, right, frame.calib)
    road = frame.freespace & (frame.depth < 30)
    ok = road & (depth > 0)
    assert ok.sum() >= 0.9 * road.sum()
    rel = np.abs(depth[ok] - frame.depth[ok]) / frame.depth[ok]
    assert np.median(rel) < 0.02, np.median(rel)
    n_true, h_true = _plane(_points(frame.depth, frame.K, ok))
    n_st, h_st = _plane(_points(depth, frame.K, ok))
    angle = np.degrees(np.arccos(min(1.0, float(n_true @ n_st))))
    print(f"road plane: {angle:.3f} deg, camera height {h_st:.4f} m vs {h_true:.4f} m; median rel {np.median(rel):.4f}")
    assert angle < 0.5 and abs(h_st - h_true) < 0.03, (angle, h_st, h_true)
    # The sky has no depth in the truth; most of it (flat) gets none here either (10.5 % does).
    assert ((depth > 0) & ~frame.valid).sum() < 0.15 * (~frame.valid).sum()


def test_the_checks_remove_what_sgbm_alone_keeps(pair):
    frame, right = pair
    raw = StereoParams(lr_tolerance=1e9, texture_threshold=0.0)
    loose, strict = stereo_disparity(frame.rgb, right, raw), stereo_disparity(frame.rgb, right)
    assert ((strict > 0) & ~(loose > 0)).sum() == 0                        # the checks only remove
    sky_loose, sky_strict = ((loose > 0) & ~frame.valid).sum(), ((strict > 0) & ~frame.valid).sum()
    assert sky_strict < 0.5 * sky_loose, (sky_loose, sky_strict)


def test_lr_check_rejects_inconsistent_and_occluded_pixels():
    left = np.array([[0.0, 0.0, 2.0, 2.0, 2.0, 1.0]])
    right = np.array([[2.0, 4.0, 2.0, 0.0, 0.0, 0.0]])
    # x=2 -> xr=0 (2 vs 2: ok); x=3 -> xr=1 (2 vs 4: no); x=4 -> xr=2 (ok); x=5 -> xr=4 (no right disparity)
    assert lr_check(left, right).tolist() == [[False, False, True, False, True, False]]
    assert lr_check(left, right, tolerance=2.0)[0, 3]
    with pytest.raises(ValueError, match="one shape"):
        lr_check(left, right[:, :5])


def test_same_result_for_any_opencv_thread_count(pair):
    frame, right = pair
    before = cv2.getNumThreads()
    try:
        outs = []
        for n in (1, 3):
            cv2.setNumThreads(n)
            outs.append(stereo_disparity(frame.rgb, right))
    finally:
        cv2.setNumThreads(before)
    assert np.array_equal(outs[0], outs[1])


def test_bad_inputs_are_clear_errors(pair, tmp_path):
    frame, right = pair
    with pytest.raises(ValueError, match="differ in size"):
        stereo_disparity(frame.rgb, right[:, :-1])
    with pytest.raises(ValueError, match="uint8"):
        stereo_disparity(frame.rgb.astype(np.float32), right)
    with pytest.raises(ValueError, match="too small"):
        stereo_disparity(frame.rgb[:, :16], right[:, :16])
    with pytest.raises(ValueError, match="multiple of 16"):
        StereoParams(num_disparities=20)
    with pytest.raises(ValueError, match="block_size"):
        StereoParams(block_size=4)
    with pytest.raises(ValueError, match="missing key P3"):
        depth_from_stereo(frame.rgb, right, {"P2": frame.calib["P2"]})
    lp, rp, txt = tmp_path / "l.png", tmp_path / "r.png", tmp_path / "c.txt"
    write_png(lp, frame.rgb)
    write_png(rp, right[:-2])
    Calibration.from_entries(frame.calib).write(txt)
    with pytest.raises(ValueError, match=f"{rp}.*left image"):
        depth_from_stereo_files(lp, rp, txt)
    (tmp_path / "n.png").write_text("not an image")
    with pytest.raises(ValueError, match="not a PNG"):
        depth_from_stereo_files(lp, tmp_path / "n.png", txt)


@pytest.fixture(scope="module")
def stereo_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("stereo")
    names = write_dataset(out, 1, seed=5, config=SceneConfig(size=(416, 128)), stereo=True, progress=False)
    return out / "training", names[0]


def test_synth_writes_the_right_camera(stereo_set):
    split, name = stereo_set
    assert (split / "image_3" / f"{name}.png").is_file()
    cal = Calibration.from_file(split / "calib" / f"{name}.txt")
    assert cal.baseline[1] == pytest.approx(STEREO_BASELINE)
    scene = sample_scene((5, 0), SceneConfig(size=(416, 128)))
    from sneroadseg.io import read_rgb

    assert np.array_equal(read_rgb(split / "image_3" / f"{name}.png"), render_right(scene))


def _one_line(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


def test_cli_depth_from_a_stereo_pair(stereo_set, tmp_path, capsys):
    split, name = stereo_set
    left, right = split / "image_2" / f"{name}.png", split / "image_3" / f"{name}.png"
    calib, out = split / "calib" / f"{name}.txt", tmp_path / "d.png"
    rc = main(["depth", "--stereo", str(left), str(right), "--calib", str(calib), "-o", str(out)])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    got = read_depth_u16(out)
    want_mm = np.rint(np.minimum(depth_from_stereo_files(left, right, calib).astype(np.float64), 65.535) * 1000)
    assert np.array_equal(read_u16(out), want_mm.astype(np.uint16))
    truth = read_depth_u16(split / "depth_u16" / f"{name}.png")             # exact depth, 1 mm steps
    ok = (got > 0) & (truth > 0) & (truth < 20)
    assert ok.sum() > 1000 and np.median(np.abs(got[ok] - truth[ok]) / truth[ok]) < 0.02

    rc = main(["depth", "--stereo", str(left), str(right), "--calib", str(calib), "-o", str(out),
               "--num-disparities", "24"])
    _one_line(capsys, rc, "--num-disparities", "multiple of 16")
    short = tmp_path / "short.png"
    write_png(short, np.zeros((100, 416, 3), np.uint8))
    rc = main(["depth", "--stereo", str(left), str(short), "--calib", str(calib), "-o", str(out)])
    _one_line(capsys, rc, str(short), "416 x 100")
    no_p3 = tmp_path / "c.txt"
    no_p3.write_text("\n".join(ln for ln in calib.read_text().splitlines() if not ln.startswith("P3")) + "\n")
    rc = main(["depth", "--stereo", str(left), str(right), "--calib", str(no_p3), "-o", str(out)])
    _one_line(capsys, rc, str(no_p3), "P3")
    rc = main(["depth", "--stereo", str(calib), str(right), "--calib", str(calib), "-o", str(out)])
    _one_line(capsys, rc, str(calib), "not a PNG")
    rc = main(["depth", "--stereo", str(left), str(right), "--calib", str(calib), "-o", str(tmp_path / "d.tif")])
    _one_line(capsys, rc, ".png")


def test_cli_synth_stereo_writes_image_3(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--count", "1", "--size", "64x32", "--stereo", "--quiet"]) == 0
    split = tmp_path / "training"
    (left,) = sorted((split / "image_2").glob("*.png"))
    right = split / "image_3" / left.name
    assert right.is_file()
    assert main(["synth", "--out", str(tmp_path / "mono"), "--count", "1", "--size", "64x32", "--quiet"]) == 0
    assert not (tmp_path / "mono" / "training" / "image_3").exists()
