"""predict --images on a video: flat memory over 300 frames, the overlay video; pipelined = one frame at a time."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import synth_root
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint

W, H = 128, 64

#: Runs ``sneroadseg.cli.main(argv)`` in a fresh process and samples its memory (VmRSS, VmHWM in kB
#: from /proc/self/status) when the 50th and the 300th confidence map have been written.
SAMPLER = r"""
import json, sys
import sneroadseg.kitti as kitti
real, count, samples = kitti.write_confidence, [0], {}
def counted(path, conf):
    real(path, conf)
    count[0] += 1
    if count[0] in (50, 300):
        lines = open("/proc/self/status").read().splitlines()
        samples[count[0]] = {l.split(":")[0]: int(l.split()[1]) for l in lines if l.startswith(("VmRSS", "VmHWM"))}
kitti.write_confidence = counted
from sneroadseg.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "frames": count[0], "samples": samples}))
"""


def _write_video(path: Path, frames: int) -> None:
    import cv2

    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 25.0, (W, H))
    assert vw.isOpened()
    yy, xx = np.mgrid[0:H, 0:W]
    for i in range(frames):
        img = np.stack([(xx * 2 + i) % 256, (yy * 4) % 256, np.full_like(xx, (i * 3) % 256)], -1).astype(np.uint8)
        img[H // 2:] = (90, 90, 90)  # a grey "road" half
        vw.write(img)
    vw.release()


def _count_frames(path: Path) -> tuple[int, tuple[int, int]]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n, size = 0, (0, 0)
    while True:
        ok, img = cap.read()
        if not ok:
            break
        n, size = n + 1, (img.shape[1], img.shape[0])
    cap.release()
    return n, size


@pytest.fixture(scope="module")
def video_setup(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("video")
    _write_video(base / "drive.mp4", 300)
    (base / "camera.txt").write_text("100 100 64 32\n")
    torch.manual_seed(0)
    save_checkpoint(base / "ck.pt", RoadSegPlus("resnet18", levels=2), extra={"input_size": [W, H]})
    return {"base": base, "video": base / "drive.mp4", "camera": base / "camera.txt", "ck": base / "ck.pt"}


def test_a_300_frame_video_runs_with_flat_memory_and_writes_its_overlay_video(video_setup, tmp_path) -> None:
    out, video_out = tmp_path / "pred", tmp_path / "overlay.mp4"
    argv = ["predict", "--checkpoint", str(video_setup["ck"]), "--images", str(video_setup["video"]),
            "--camera", str(video_setup["camera"]), "--levels", "1", "--engine", "torch", "--out", str(out),
            "--camera-height", "1.6", "--no-overlays", "--video-out", str(video_out), "--quiet"]
    # a fresh process: the peak RSS is this run's alone
    proc = subprocess.run([sys.executable, "-c", SAMPLER, *argv], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})  # the same sneroadseg as this run
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["rc"] == 0 and res["frames"] == 300
    s50, s300 = res["samples"]["50"], res["samples"]["300"]
    assert s300["VmHWM"] <= 1.10 * s50["VmHWM"], res["samples"]  # peak RSS at frame 300 within 10 % of frame 50
    assert s300["VmRSS"] <= 1.10 * s50["VmRSS"], res["samples"]
    assert len(list(out.glob("drive_*.png"))) == 300 and (out / "drive_000299.png").is_file()
    assert len(list((out / "grid").glob("*.npz"))) == 300  # a grid per frame (the given plane)
    assert _count_frames(video_out) == (300, (W, H))


def test_video_out_that_cannot_be_written_is_one_line_before_any_work(video_setup, tmp_path, capsys) -> None:
    base = ["predict", "--checkpoint", str(video_setup["ck"]), "--images", str(video_setup["video"]),
            "--camera", str(video_setup["camera"]), "--levels", "1", "--quiet"]
    for bad, why in ((tmp_path / "overlay.txt", "must be one of .mp4"),
                     (tmp_path, "is a folder")):
        out = tmp_path / "pred"
        assert main(base + ["--out", str(out), "--video-out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert why in err and err.count("\n") == 1 and "Traceback" not in err
        assert not out.exists()
    (tmp_path / "file").write_text("not a folder")
    assert main(base + ["--out", str(tmp_path / "pred"), "--video-out", str(tmp_path / "file" / "v.mp4")]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and err.count("\n") == 1
    from sneroadseg.workflows.camera_predict import VideoOut

    with pytest.raises(ValueError, match="cannot make its folder"):
        VideoOut(tmp_path / "file" / "sub" / "v.mp4", 10)
    assert main(base + ["--out", str(tmp_path / "x"), "--video-out", str(tmp_path / "v.mp4"),
                        "--data", str(tmp_path)]) == 2  # the mode check first: --data with --images


def test_images_pipelined_write_the_same_files_as_one_frame_at_a_time(tmp_path) -> None:
    root = synth_root(tmp_path / "data", 4, 3, (100, 40))
    calib = sorted((root / "training/calib").glob("*.txt"))[0]
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "ck.pt", RoadSegPlus("resnet18", levels=2), extra={"input_size": [96, 32]})
    trees = []
    for prefetch in ("0", "2", "5"):
        out = tmp_path / f"p{prefetch}"
        assert main(["predict", "--checkpoint", str(tmp_path / "ck.pt"), "--images", str(root / "training/image_2"),
                     "--depth", str(root / "training/depth_u16"), "--camera", str(calib), "--levels", "1",
                     "--engine", "torch", "--out", str(out), "--prefetch", prefetch,
                     "--video-out", str(out / "overlay.mp4"), "--quiet"]) == 0
        trees.append({str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
                      if p.is_file() and p.suffix != ".mp4"})
        assert _count_frames(out / "overlay.mp4") == (4, (100, 40))
    assert len(trees[0]) >= 12 and trees[1] == trees[0] and trees[2] == trees[0]
