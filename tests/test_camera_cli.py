"""``sneroadseg predict --images ... --camera ...``: outputs and refusals (one line, exit 2)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from sneroadseg import io as sio
from sneroadseg.cli import main


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint
    from sneroadseg.synth import SceneConfig, render, sample_scene

    base = tmp_path_factory.mktemp("camcli")
    torch.manual_seed(0)
    ck = base / "best.pt"
    save_checkpoint(ck, RoadSegPlus("resnet18", levels=1), extra={"input_size": [64, 32]})
    images, depth = base / "images", base / "depth"
    for i in range(2):
        f = render(sample_scene(10 + i, SceneConfig(size=(128, 64))))
        sio.write_png(images / f"frame_{i}.png", f.rgb)
        if i == 0:
            sio.write_depth_u16(depth / f"frame_{i}.png", np.where(f.depth < 60, f.depth, 0))
    k = f.K
    cam = base / "camera.txt"
    cam.write_text(" ".join(repr(float(v)) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])) + " -0.02\n")
    return {"base": base, "ck": ck, "images": images, "depth": depth, "camera": cam}


def _argv(w, out, *extra) -> list[str]:
    return ["predict", "--checkpoint", str(w["ck"]), "--images", str(w["images"]), "--camera", str(w["camera"]),
            "--levels", "1", "--out", str(out), "--quiet", "--engine", "torch", *extra]


def test_predict_images_writes_maps_grids_and_planes(world, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(_argv(world, out, "--depth", str(world["depth"]), "--grid-cell", "0.2", "--grid-z", "4,30")) == 0
    text = capsys.readouterr().out
    assert "wrote 2 confidence maps" in text and "from RGB alone" in text and "frame_1" in text
    for name in ("frame_0", "frame_1"):
        assert sio.read_gray8(out / f"{name}.png").shape == (64, 128)
        assert (out / "overlay" / f"{name}.png").is_file() and (out / "plane" / f"{name}.json").is_file()
    grid = np.load(out / "grid" / "frame_0.npz")
    assert float(grid["cell_size"]) == 0.2 and grid["probability"].shape == (130, 100)


def test_predict_images_with_height_and_pitch(world, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(_argv(world, out, "--camera-height", "1.6", "--camera-pitch", "0.5", "--no-overlays",
                      "--grid-x=-5,5")) == 0
    assert "2 given" in capsys.readouterr().out
    assert sio.read_gray8(out / "grid" / "frame_1.png").shape == (800, 200)
    assert not (out / "overlay").exists()


@pytest.mark.parametrize("extra, drop, needle", [
    ([], "--camera", "--images needs --camera FILE"),
    (["--data", "somewhere"], None, "--data and --images are two ways in"),
    (["--bev"], None, "--bev is for --data"),
    (["--frames", "a"], None, "--frames is for --data"),
    (["--camera-pitch", "2"], None, "--camera-pitch needs --camera-height"),
    (["--depth-scale", "0.001"], None, "--depth-scale needs --depth DIR"),
    (["--grid-cell", "-1"], None, "grid cell must be a positive number"),
    (["--camera-height", "-1"], None, "camera height must be a positive number"),
])
def test_refusals(world, tmp_path, capsys, extra, drop, needle):
    argv = _argv(world, tmp_path / "out", *extra)
    if drop:
        i = argv.index(drop)
        del argv[i:i + 2]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, needle", [
    (["--depth-scale", "0"], "--depth-scale: must be positive"),
    (["--depth-scale", "mm"], "expected metres per stored unit"),
    (["--grid-x", "5,-5"], "expected MIN,MAX with MIN < MAX"),
    (["--camera-pitch", "nan"], "expected a finite number"),
])
def test_bad_option_values(world, tmp_path, capsys, extra, needle):
    with pytest.raises(SystemExit) as info:
        main(_argv(world, tmp_path / "out", *extra))
    assert info.value.code == 2
    assert needle in capsys.readouterr().err


def test_depth_scale_fraction():
    from sneroadseg.cli._camera_args import parse_scale

    assert parse_scale("1/256") == 1 / 256 and parse_scale("0.001") == 0.001


def test_bad_camera_file_and_inputs(world, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 128\nimage_height: 64\ndistortion_model: plumb_bob\n")
    argv = _argv(world, tmp_path / "out")
    argv[argv.index("--camera") + 1] = str(bad)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: missing camera_matrix" in err and len(err.strip().splitlines()) == 1
    argv = _argv(world, tmp_path / "out")
    argv[argv.index("--images") + 1] = str(tmp_path / "nothing" / "*.png")
    assert main(argv) == 2
    assert "the pattern matches no images" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["predict", "--checkpoint", str(world["ck"]), "--out", str(tmp_path / "o")]) == 2
    assert "give --data ROOT" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(world["ck"]), "--data", "x", "--camera", "c",
                 "--out", str(tmp_path / "o")]) == 2
    assert "--camera needs --images" in capsys.readouterr().err


def test_a_kitti_frame_through_a_ros_file_on_the_command_line(world, kitti_root, tmp_path, capsys):
    import os

    from sneroadseg.calib import Calibration
    from sneroadseg.camera import write_ros_yaml

    train = kitti_root / "training"
    calib = Calibration.from_file(train / "calib" / "uu_000000.txt")
    images, depth = tmp_path / "images", tmp_path / "depth"
    images.mkdir()
    depth.mkdir()
    os.symlink(train / "image_2" / "uu_000000.png", images / "uu_000000.png")
    os.symlink(train / "depth_u16" / "uu_000000.png", depth / "uu_000000.png")
    write_ros_yaml(tmp_path / "camera.yaml", calib.K, (1242, 375), P=calib.P2)
    common = ["--checkpoint", str(world["ck"]), "--levels", "1", "--quiet", "--engine", "torch", "--no-overlays"]
    assert main(["predict", "--data", str(kitti_root), "--frames", "uu_000000", "--out", str(tmp_path / "a"),
                 *common]) == 0
    assert main(["predict", "--images", str(images), "--camera", str(tmp_path / "camera.yaml"), "--depth",
                 str(depth), "--out", str(tmp_path / "b"), *common]) == 0
    capsys.readouterr()
    assert np.array_equal(sio.read_gray8(tmp_path / "a" / "uu_road_000000.png"),
                          sio.read_gray8(tmp_path / "b" / "uu_000000.png"))


def test_predict_images_with_velodyne_scans(world, kitti_root, tmp_path, capsys):
    """A real scan through --velodyne: the same depth as the KITTI tools densify, and a fitted road plane."""
    import json
    import shutil

    from sneroadseg.camera import read_camera
    from sneroadseg.depth import depth_from_velodyne
    from sneroadseg.workflows.camera_predict import depth_from_scan

    calib = kitti_root / "training/calib/um_000000.txt"
    scan = kitti_root / "training/velodyne/um_000000.bin"
    rgb = sio.read_rgb(kitti_root / "training/image_2/um_000000.png")
    assert np.array_equal(depth_from_scan(scan, read_camera(calib), rgb.shape[:2]),
                          depth_from_velodyne(scan, calib, rgb.shape[:2]))
    images, scans = tmp_path / "images", tmp_path / "scans"
    images.mkdir(), scans.mkdir()
    shutil.copy(kitti_root / "training/image_2/um_000000.png", images / "um_000000.png")
    shutil.copy(kitti_root / "training/image_2/um_000052.png", images / "um_000052.png")
    shutil.copy(scan, scans / "um_000000.bin")
    out = tmp_path / "out"
    argv = ["predict", "--checkpoint", str(world["ck"]), "--images", str(images), "--camera", str(calib),
            "--velodyne", str(scans), "--levels", "1", "--out", str(out), "--quiet", "--engine", "torch",
            "--no-overlays"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "wrote 2 confidence maps" in text and "from RGB alone" in text and "um_000052" in text
    plane = json.loads((out / "plane" / "um_000000.json").read_text())
    assert plane["plane"] is not None or plane["source"] == "calibration"
    # A camera file without the LiDAR transform, or depth given twice: one line, exit 2.
    plain = [str(world["camera"]) if a == str(calib) else str(tmp_path / "o2") if a == str(out) else a for a in argv]
    assert main(plain) == 2
    assert "Tr_velo_to_cam" in capsys.readouterr().err
    assert main([*argv, "--depth", str(world["depth"])]) == 2
    assert "two sources of depth" in capsys.readouterr().err
