"""Prediction on plain inputs with one camera file: the same maps as the KITTI root, video, depth pairing."""
from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from sneroadseg import io as sio
from sneroadseg.calib import Calibration
from sneroadseg.camera import write_opencv_yaml, write_ros_yaml
from sneroadseg.workflows.camera_predict import CameraPredictor, predict_images, read_depth_file

FRAMES = ("uu_000000", "uu_000001", "um_000052")   # two with real depth, one without


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    ck = tmp_path_factory.mktemp("ck") / "best.pt"
    save_checkpoint(ck, RoadSegPlus("resnet18", levels=1), extra={"input_size": [64, 32]})
    return ck


def _link_inputs(kitti_root: Path, tmp: Path) -> tuple[Path, Path]:
    images, depth = tmp / "images", tmp / "depth"
    images.mkdir()
    depth.mkdir()
    train = kitti_root / "training"
    for name in FRAMES:
        os.symlink(train / "image_2" / f"{name}.png", images / f"{name}.png")
        if (train / "depth_u16" / f"{name}.png").is_file():
            os.symlink(train / "depth_u16" / f"{name}.png", depth / f"{name}.png")
    return images, depth


def test_ros_and_opencv_camera_files_give_the_kitti_roots_maps_bit_for_bit(kitti_root, checkpoint, tmp_path):
    from sneroadseg.workflows.predict import predict_dir

    train = kitti_root / "training"
    calibs = [Calibration.from_file(train / "calib" / f"{n}.txt") for n in FRAMES]
    assert len({c.intrinsics for c in calibs}) == 1   # one camera: one camera file serves them all
    images, depth = _link_inputs(kitti_root, tmp_path)
    size = (1242, 375)
    assert sio.png_size(images / "uu_000000.png") == (375, 1242)
    write_ros_yaml(tmp_path / "ros.yaml", calibs[0].K, size, P=calibs[0].P2)
    write_opencv_yaml(tmp_path / "opencv.yaml", calibs[0].K, size)
    predict_dir(checkpoint, kitti_root, tmp_path / "kitti", levels=1, frames=list(FRAMES), missing_depth="rgb",
                overlays=False, progress=False, engine="torch")
    for cam in ("ros.yaml", "opencv.yaml"):
        out = tmp_path / f"out_{cam}"
        info: list[str] = []
        written = predict_images(checkpoint, images, tmp_path / cam, out, depth_dir=depth, levels=1,
                                 progress=False, engine="torch", info=info)
        assert [p.name for p in written] == [f"{n}.png" for n in sorted(FRAMES)]
        for name in FRAMES:
            cat, idx = name.split("_")
            ref = sio.read_gray8(tmp_path / "kitti" / f"{cat}_road_{idx}.png")
            got = sio.read_gray8(out / f"{name}.png")
            assert np.array_equal(ref, got), (cam, name)
            assert (out / "overlay" / f"{name}.png").is_file()
        assert any("from RGB alone" in line and "um_000052" in line for line in info), info
        # Depth frames get a fitted road plane (and its grid); the one without depth the last one.
        rec = json.loads((out / "plane" / "uu_000000.json").read_text())
        assert rec["source"] == "fitted" and rec["plane"]["residual_m"] >= 0
        assert (out / "grid" / "uu_000000.npz").is_file() and (out / "grid" / "uu_000000.png").is_file()


def test_distortion_is_removed_and_the_plane_given(checkpoint, tmp_path):
    from sneroadseg.synth import SceneConfig, render, sample_scene

    f = render(sample_scene(2, SceneConfig(size=(128, 64))))
    k = f.K
    cam = tmp_path / "cam.txt"
    cam.write_text(" ".join(repr(float(v)) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])) + " -0.1 0.01\n")
    images = tmp_path / "im"
    sio.write_png(images / "a.png", f.rgb)
    sio.write_png(images / "b.png", f.rgb[:, ::-1].copy())
    predictor = CameraPredictor(checkpoint, cam, levels=1, engine="torch")
    res = predictor.predict(f.rgb, f.depth)
    assert res.plane_source == "fitted" and res.grid is not None
    assert not np.array_equal(res.rgb, f.rgb)                  # undistorted
    assert res.confidence.shape == (64, 128) and res.mask.dtype == bool
    out = tmp_path / "out"
    predict_images(checkpoint, str(images / "*.png"), cam, out, camera_height=1.6, camera_pitch=1.0, levels=1,
                   progress=False, engine="torch")
    rec = json.loads((out / "plane" / "b.json").read_text())
    assert rec["source"] == "given" and rec["plane"]["height_m"] == pytest.approx(1.6)
    assert rec["plane"]["pitch_deg"] == pytest.approx(1.0)
    assert sio.read_gray8(out / "grid" / "a.png").shape == (800, 400)


def test_video_input(checkpoint, tmp_path):
    from sneroadseg.synth import SceneConfig, render, sample_scene

    f = render(sample_scene(3, SceneConfig(size=(96, 32))))
    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 32))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.ascontiguousarray(np.roll(f.rgb, i, axis=1)[..., ::-1]))
    writer.release()
    cam = tmp_path / "cam.txt"
    cam.write_text(" ".join(repr(float(v)) for v in (f.K[0, 0], f.K[1, 1], f.K[0, 2], f.K[1, 2])))
    written = predict_images(checkpoint, video, cam, tmp_path / "out", levels=1, progress=False, engine="torch",
                             overlays=False)
    assert [p.name for p in written] == [f"drive_{i:06d}.png" for i in range(5)]
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(ValueError, match=r"broken\.mp4: not a readable video"):
        predict_images(checkpoint, bad, cam, tmp_path / "out2", levels=1, progress=False, engine="torch")
    assert not (tmp_path / "out2").exists()


def test_depth_pairing_and_units(checkpoint, tmp_path):
    images, depth = tmp_path / "im", tmp_path / "depth"
    rgb = np.zeros((32, 64, 3), np.uint8)
    for n in ("a", "b"):
        sio.write_png(images / f"{n}.png", rgb)
    cam = tmp_path / "cam.txt"
    cam.write_text("60 60 31.5 15.5")
    depth.mkdir()
    sio.write_png(depth / "x.png", np.full((32, 64), 5, np.uint16))
    with pytest.raises(ValueError, match="none of its depth files pairs with an image"):
        predict_images(checkpoint, images, cam, tmp_path / "o", depth_dir=depth, levels=1, progress=False)
    sio.write_png(depth / "a.png", np.full((32, 64), 5, np.uint16))        # 5 m stored as whole metres
    with pytest.raises(ValueError, match=r"a\.png: median depth 0\.005 m looks like the wrong unit; --depth-scale"):
        predict_images(checkpoint, images, cam, tmp_path / "o", depth_dir=depth, levels=1, progress=False)
    assert not (tmp_path / "o").exists()
    info: list[str] = []
    predict_images(checkpoint, images, cam, tmp_path / "o", depth_dir=depth, depth_scale=1.0, levels=1,
                   progress=False, info=info, engine="torch")
    assert any("1 depth file(s)" in line and "x" in line for line in info), info
    np.save(depth / "m.npy", np.full((4, 4), 2.5, np.float32))
    assert read_depth_file(depth / "m.npy").tolist() == np.full((4, 4), 2.5).tolist()
    assert read_depth_file(depth / "a.png", 1 / 256).max() == np.float32(5 / 256)
    with pytest.raises(ValueError, match="needs the camera height"):
        predict_images(checkpoint, images, cam, tmp_path / "o", camera_pitch=2.0, levels=1, progress=False)


def test_an_image_of_another_aspect_ratio_fails_before_any_output(checkpoint, tmp_path):
    images = tmp_path / "im"
    sio.write_png(images / "a.png", np.zeros((32, 64, 3), np.uint8))
    sio.write_png(images / "b.png", np.zeros((40, 64, 3), np.uint8))
    cam = tmp_path / "cam.yaml"
    write_ros_yaml(cam, np.array([[60.0, 0, 31.5], [0, 60, 15.5], [0, 0, 1]]), (128, 64))
    with pytest.raises(ValueError, match=r"b\.png: .*cam\.yaml: the image is 64 x 40 but the camera file is for 128 x 64"):
        predict_images(checkpoint, images, cam, tmp_path / "out", levels=1, progress=False, engine="torch")
    assert not (tmp_path / "out").exists()
    written = predict_images(checkpoint, images / "a.png", cam, tmp_path / "out", levels=1, progress=False,
                             engine="torch")                       # half the size: intrinsics scaled
    assert [p.name for p in written] == ["a.png"]
