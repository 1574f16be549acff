"""Data is never lost, results are never silently wrong, small inputs cannot exhaust resources.

Each test drives one failure a hostile user found: it failed before the fix.
"""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.reliability import full_filesystem, make_dataset, png_bytes, temp_files, tree_digest, write_predictions
from sneroadseg.cli import main


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three 64 x 32 frames with ground truth, calib (Tr_cam_to_road) and LiDAR scans."""
    return make_dataset(tmp_path_factory.mktemp("rel") / "data", 3, lidar=True)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ck") / "best.pt"
    save_checkpoint(path, RoadSegPlus("resnet18", levels=1), extra={"input_size": [64, 32]})
    return path


def _one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


# --------------------------------------------------------------------------- data lost


def test_demo_never_deletes_a_folder_it_did_not_create(tmp_path, capsys):
    keep = tmp_path / "v" / "data" / "x" / "f.txt"
    keep.parent.mkdir(parents=True)
    keep.write_text("keep")
    rc = main(["demo", "--quick", "--quiet", "--out", str(tmp_path / "v")])
    _one_line_error(capsys, rc, "not a previous demo output")
    assert keep.read_text() == "keep"
    # --overwrite lets the demo add its files, but it still never deletes the user's data/
    rc = main(["demo", "--quick", "--quiet", "--overwrite", "--out", str(tmp_path / "v")])
    _one_line_error(capsys, rc, "data/")
    assert keep.read_text() == "keep"


def test_demo_folder_rules(tmp_path):
    from sneroadseg.workflows.demo import MARKER, prepare_out

    assert (prepare_out(tmp_path / "new") / MARKER).is_file()          # new folder: marked
    own = tmp_path / "new"
    (own / "data").mkdir()
    prepare_out(own)                                                    # its own folder: accepted
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a previous demo output"):
        prepare_out(foreign)
    prepare_out(foreign, overwrite=True)                                # no data/ or model/: fine
    assert (foreign / "notes.txt").read_text() == "mine"
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        prepare_out(tmp_path / "afile")


def test_outputs_never_overwrite_inputs(data, checkpoint, tmp_path, capsys):
    split = data / "training"
    before = tree_digest(data)
    pred = write_predictions(data, tmp_path / "pred")
    pred_before = tree_digest(pred)
    gt = sorted((split / "gt_image_2").glob("*.png"))[0]
    calib = sorted((split / "calib").glob("*.txt"))[0]
    depth = sorted((split / "depth_u16").glob("*.png"))[0]
    depth_npy = tmp_path / "depth.npy"
    np.save(depth_npy, np.full((32, 64), 5.0, np.float32))
    cases = [
        (["evaluate", "--pred", str(pred), "--kitti", str(data), "--json", str(pred / gt.name)], "--json"),
        (["evaluate", "--pred", str(pred), "--kitti", str(data), "--json", str(calib)], "--json"),
        (["evaluate", "--pred", str(pred), "--kitti", str(data), "--plot", str(gt)], "--plot"),
        (["bev", "--pred", str(pred), "--kitti", str(data), "--out", str(split / "gt_image_2")], "--out"),
        (["bev", "--pred", str(pred / gt.name), "--calib", str(calib), "--out", str(pred / gt.name)], "--out"),
        (["predict", "--checkpoint", str(checkpoint), "--data", str(data), "--levels", "1",
          "--out", str(split / "gt_image_2")], "--out"),
        (["export", "--checkpoint", str(checkpoint), "--torchscript", str(checkpoint)], "--torchscript"),
        (["normals", str(depth), "--calib", str(calib), "-o", str(depth)], "-o"),
        (["normals", str(depth_npy), "--calib", str(calib), "-o", str(tmp_path / "n.png"), "--npy",
          str(depth_npy)], "--npy"),
        (["train", "--data", str(data), "--out", str(data), "--epochs", "1"], "--out"),
    ]
    ck_bytes = checkpoint.read_bytes()
    for argv, flag in cases:
        err = _one_line_error(capsys, main(argv), flag)
        assert "input" in err, err
    npy_bytes = depth_npy.read_bytes()
    # -o and --npy can never name one file (each has its own suffix), and two outputs are never one file
    rc = main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / "same.png"),
               "--npy", str(tmp_path / "same.png")])
    _one_line_error(capsys, rc, "--npy")
    assert not (tmp_path / "same.png").exists() and depth_npy.read_bytes() == npy_bytes
    from sneroadseg.cli import CLIError
    from sneroadseg.cli._paths import check_distinct

    with pytest.raises(CLIError, match="also the -o output"):
        check_distinct([("-o", tmp_path / "a.x"), ("--npy", tmp_path / "." / "a.x")])
    assert tree_digest(data) == before and tree_digest(pred) == pred_before
    assert checkpoint.read_bytes() == ck_bytes


def test_concurrent_trains_into_one_folder_are_refused(data, tmp_path):
    from sneroadseg.workflows.train import LOCK_NAME, TrainConfig, lock_run_dir, train

    out = tmp_path / "run"
    with lock_run_dir(out):   # another run holds the folder
        with pytest.raises(ValueError, match="another training run"):
            train(TrainConfig(data=str(data), out=str(out), epochs=1, size=(64, 32), levels=1, device="cpu",
                              progress=False))
        with pytest.raises(ValueError, match="another training run"):
            with lock_run_dir(out):
                pass
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]   # nothing of the refused run
    assert not (out / LOCK_NAME).exists()                             # removed when released
    with lock_run_dir(out):  # released when the holder ends
        pass


def test_synth_set_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    from sneroadseg.synth import SceneConfig, write_dataset, writer

    cfg = SceneConfig(size=(64, 32))
    write_dataset(tmp_path, 4, 0, cfg, progress=False)
    split = tmp_path / "training"
    with pytest.raises(ValueError, match="--overwrite"):
        write_dataset(tmp_path, 2, 1, cfg, progress=False)
    assert len(list((split / "image_2").glob("*.png"))) == 4
    write_dataset(tmp_path, 2, 1, cfg, progress=False, overwrite=True)
    assert len(list((split / "image_2").glob("*.png"))) == 2          # no stale frames of the larger set
    assert len(json.loads((split / "scenes.json").read_text())["frames"]) == 2
    before = tree_digest(split)

    real = writer.write_frame

    def dies_on_second(split_dir, index, *a, **k):
        if index == 1:
            raise OSError(28, "No space left on device")
        return real(split_dir, index, *a, **k)

    monkeypatch.setattr(writer, "write_frame", dies_on_second)
    with pytest.raises(OSError, match="disk full"):
        write_dataset(tmp_path, 3, 2, cfg, progress=False, overwrite=True)
    assert tree_digest(split) == before                                # the previous set, untouched
    assert temp_files(tmp_path) == []
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "training").mkdir()
    (tmp_path / "other" / "training" / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="not a synth set"):
        write_dataset(tmp_path / "other", 1, 0, cfg, progress=False, overwrite=True)


def test_training_data_must_match_scenes_json(tmp_path):
    from sneroadseg.workflows.data import list_frames

    root = make_dataset(tmp_path / "d", 2)
    split = root / "training"
    list_frames(root)
    img = sorted((split / "image_2").glob("*.png"))[0]
    for sub, src in (("image_2", img), ("depth_u16", split / "depth_u16" / img.name),
                     ("calib", split / "calib" / (img.stem + ".txt"))):
        dst = split / sub / src.name.replace(img.stem, "uu_000099")
        dst.write_bytes(src.read_bytes())
    with pytest.raises(ValueError, match="scenes.json"):
        list_frames(root)


# --------------------------------------------------------------------------- silent wrong results


@pytest.mark.slow
def test_diverged_training_stops_with_a_clear_message(data, tmp_path):
    from sneroadseg.workflows.train import TrainConfig, TrainingDiverged, train

    out = tmp_path / "run"
    cfg = TrainConfig(data=str(data), out=str(out), epochs=4, size=(64, 32), levels=1, device="cpu",
                      lr=1e6, progress=False, patience=None)
    with pytest.raises(TrainingDiverged, match="lower --lr"):
        train(cfg)
    from sneroadseg.model.checkpoint import load_checkpoint

    for name in ("best.pt", "last.pt"):  # what was saved before it diverged is finite (loads)
        if (out / name).exists():
            hist = load_checkpoint(out / name)["extra"]["history"]
            assert all(np.isfinite(r["loss"]) for r in hist)
    for lr in (float("inf"), float("nan")):
        with pytest.raises(ValueError, match="lr must be a finite number"):
            train(TrainConfig(data=str(data), out=str(tmp_path / "r2"), lr=lr, device="cpu"))


def _nan_model(levels=1):
    from sneroadseg.model import RoadSegPlus

    m = RoadSegPlus("resnet18", levels=levels)
    with torch.no_grad():
        next(m.heads.parameters()).fill_(float("nan"))
    return m


def test_export_checks_are_nan_safe(tmp_path):
    from sneroadseg.model.export import export_onnx, export_torchscript

    model = _nan_model()
    with pytest.raises(RuntimeError, match="differs from PyTorch by nan"):
        export_torchscript(model, tmp_path / "m.pt", size=(64, 64))
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    with pytest.raises(RuntimeError, match="differs from PyTorch by nan"):
        export_onnx(model, tmp_path / "m.onnx", size=(64, 64))


@pytest.mark.parametrize("depth,colour,reader", [(16, 0, "read_u16"), (8, 2, "read_rgb"), (8, 0, "read_gray8")])
def test_truncated_png_is_an_error(tmp_path, depth, colour, reader):
    from sneroadseg import io as sio

    full, half = tmp_path / "full.png", tmp_path / "half.png"
    full.write_bytes(png_bytes(8, 10, depth, colour))
    half.write_bytes(png_bytes(8, 10, depth, colour, rows=5))
    getattr(sio, reader)(full)
    with pytest.raises(ValueError, match=r"truncated PNG.*\(5 of 10 rows\)"):
        getattr(sio, reader)(half)


def test_truncated_ground_truth_fails_evaluation(data, tmp_path, capsys):
    import shutil

    root = tmp_path / "k"
    shutil.copytree(data, root)
    pred = write_predictions(root, tmp_path / "pred")
    gt = sorted((root / "training" / "gt_image_2").glob("*.png"))[0]
    from sneroadseg.io import read_rgb

    h, w = read_rgb(gt).shape[:2]
    gt.write_bytes(png_bytes(w, h, 8, 2, rows=h // 2))
    rc = main(["evaluate", "--pred", str(pred), "--kitti", str(root), "--quiet"])
    _one_line_error(capsys, rc, "truncated PNG", gt.name)


def test_save_checkpoint_validates_extra(tmp_path):
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import load_checkpoint, save_checkpoint

    m = RoadSegPlus("resnet18", levels=1)
    for bad in ({"x": np.float64(1)}, {"x": [np.int64(3)]}, {"x": {"y": np.array([1.0])}}):
        with pytest.raises(ValueError, match=r"extra\['x'\]"):
            save_checkpoint(tmp_path / "c.pt", m, extra=bad)
    assert not (tmp_path / "c.pt").exists()
    save_checkpoint(tmp_path / "c.pt", m, extra={"x": 1.0, "y": [1, "a"], "z": torch.ones(2)})
    assert load_checkpoint(tmp_path / "c.pt")["extra"]["x"] == 1.0


def test_velodyne_rejects_non_positive_focal_length(data, tmp_path, capsys):
    from sneroadseg.depth.velodyne import project_points

    calib = {"P2": np.array([[-100.0, 0, 50, 0], [0, 100, 20, 0], [0, 0, 1, 0]]), "R0_rect": np.eye(3),
             "Tr_velo_to_cam": np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])}
    pts = np.array([[10.0, 0.0, 0.0, 0.5]], np.float32)
    with pytest.raises(ValueError, match="focal"):
        project_points(pts, calib, (40, 100))
    split = data / "training"
    scan = sorted((split / "velodyne").glob("*.bin"))[0]
    text = (split / "calib" / (scan.stem + ".txt")).read_text().splitlines()
    bad = tmp_path / "bad.txt"
    p2 = [line for line in text if line.startswith("P2:")][0].split()
    p2[1] = "0"
    bad.write_text("\n".join([" ".join(p2)] + [line for line in text if not line.startswith("P2:")]) + "\n")
    rc = main(["depth", "--velodyne", str(scan), "--calib", str(bad), "--size", "64x32",
               "-o", str(tmp_path / "d.png")])
    _one_line_error(capsys, rc, str(bad), "focal")
    rc = main(["normals", str(split / "depth_u16" / (scan.stem + ".png")), "--calib", str(bad),
               "-o", str(tmp_path / "n.png")])
    _one_line_error(capsys, rc, str(bad), "focal")   # the calib file, not the depth file


def test_frame_counts_validates_space(data):
    from sneroadseg.kitti import KittiRoad
    from sneroadseg.kitti.evaluate import frame_counts

    frame = KittiRoad(data).frames[0]
    with pytest.raises(ValueError, match="space"):
        frame_counts(frame, np.zeros((32, 64), np.uint8), space="xyz")


def test_fractional_sizes_are_rejected_not_truncated():
    from sneroadseg.depth import densify
    from sneroadseg.workflows.data import check_size

    with pytest.raises(ValueError, match="whole numbers"):
        check_size((64.5, 32))
    assert check_size((np.int64(64), 32.0)) == (64, 32)
    with pytest.raises(ValueError, match="whole numbers"):
        densify(np.zeros(3), np.zeros(3), np.ones(3), (1.5, 2.7))


def _flip_tensor_byte(path: Path) -> None:
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    with open(path, "r+b") as fh:
        fh.seek(info.header_offset + 26)
        n, m = np.frombuffer(fh.read(4), "<u2")
        pos = info.header_offset + 30 + int(n) + int(m) + info.file_size // 2
        fh.seek(pos)
        b = fh.read(1)
        fh.seek(pos)
        fh.write(bytes([b[0] ^ 0x10]))


def test_checkpoint_content_hash(tmp_path):
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import HASH_KEY, load_checkpoint, save_checkpoint

    path = tmp_path / "c.pt"
    save_checkpoint(path, RoadSegPlus("resnet18", levels=1))
    assert len(load_checkpoint(path)[HASH_KEY]) == 64
    _flip_tensor_byte(path)
    torch.load(path, weights_only=True)                 # still unpickles: only the hash can tell
    with pytest.raises(ValueError, match="hash"):
        load_checkpoint(path)
    # a checkpoint of an older version (no hash) still loads
    save_checkpoint(path, RoadSegPlus("resnet18", levels=1))
    ck = torch.load(path, weights_only=True)
    del ck[HASH_KEY]
    torch.save(ck, tmp_path / "old.pt")
    assert HASH_KEY not in load_checkpoint(tmp_path / "old.pt")


# --------------------------------------------------------------------------- resources


def test_read_normal_gt_checks_the_header_first(tmp_path):
    import time

    from sneroadseg.normals.normal_gt import read_normal_gt, read_png_rgb16

    folder = tmp_path / "gt"
    folder.mkdir()
    np.ones(480 * 640, "<f4").tofile(folder / "depth.bin")
    (folder / "params.txt").write_text("500 500 320 240\n")
    # 4000 x 4000 Paeth rows: refused from the header, before any decoding
    big = png_bytes(4000, 4000, 16, 2, raw=b"\x04" + b"\x00" * (4000 * 6))
    (folder / "normal.png").write_bytes(big)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="expected 640 x 480"):
        read_normal_gt(folder)
    assert time.perf_counter() - t0 < 5
    # a short IHDR is a clear error, not a struct.error
    (folder / "normal.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0dIHDR\x00\x00")
    with pytest.raises(ValueError, match="IHDR"):
        read_normal_gt(folder)
    # a bomb with the right header: inflated only as far as a complete image goes
    bomb = png_bytes(640, 480, 16, 2, raw=b"\x00" * (200 * 1024 * 1024))
    (folder / "normal.png").write_bytes(bomb)
    assert len(bomb) < 1024 * 1024
    rgb = read_png_rgb16(folder / "normal.png", (480, 640))
    assert rgb.shape == (480, 640, 3)


def test_image_size_limits(tmp_path, checkpoint, data, capsys):
    from sneroadseg.io import MAX_IMAGE_PIXELS, read_u16
    from sneroadseg.workflows.data import check_size

    huge = tmp_path / "huge.png"
    huge.write_bytes(png_bytes(12000, 12000, 16, 0, raw=b"\x00" * 100))
    with pytest.raises(ValueError, match="limit"):
        read_u16(huge)
    calib = sorted((data / "training" / "calib").glob("*.txt"))[0]
    rc = main(["normals", str(huge), "--calib", str(calib), "-o", str(tmp_path / "n.png")])
    _one_line_error(capsys, rc, "limit", str(huge))
    assert 12000 * 12000 > MAX_IMAGE_PIXELS
    with pytest.raises(ValueError, match="limit"):
        check_size((8192, 8192), "--size")
    rc = main(["train", "--data", str(data), "--size", "8192x8192", "--out", str(tmp_path / "r"), "--device", "cpu"])
    _one_line_error(capsys, rc, "limit")
    # a checkpoint claiming a huge input size
    from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint

    big = tmp_path / "big.pt"
    save_checkpoint(big, model_from_checkpoint(load_checkpoint(checkpoint)), extra={"input_size": [100000, 100000]})
    rc = main(["predict", "--checkpoint", str(big), "--data", str(data), "--levels", "1", "--out", str(tmp_path / "p")])
    _one_line_error(capsys, rc, "limit")
    rc = main(["export", "--checkpoint", str(big), "--torchscript", str(tmp_path / "m.pt")])
    _one_line_error(capsys, rc, "limit")


# --------------------------------------------------------------------------- one line, exit 2


def test_disk_full_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    from sneroadseg.io import DiskFullError, write_png
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint
    from sneroadseg.model.export import export_torchscript

    with full_filesystem(tmp_path / "full", monkeypatch) as full:
        with pytest.raises(DiskFullError, match="disk full") as info:
            write_png(full / "a.png", np.zeros((64, 64), np.uint8))
        assert info.value.filename == str(full / "a.png")
        model = RoadSegPlus("resnet18", levels=1)
        with pytest.raises(DiskFullError, match="c.pt"):
            save_checkpoint(full / "c.pt", model)
        with pytest.raises(DiskFullError, match="m.pt"):
            export_torchscript(model, full / "m.pt", size=(64, 64))
        assert temp_files(full) == [] and not (full / "a.png").exists() and not (full / "c.pt").exists()


def test_export_torchscript_on_a_full_disk_does_not_abort(tmp_path, checkpoint, monkeypatch):
    import subprocess
    import sys

    with full_filesystem(tmp_path / "full", monkeypatch) as full:
        if not os.path.ismount(full):
            pytest.skip("needs a tmpfs for a child process (the in-process case is tested above)")
        import sneroadseg

        env = dict(os.environ, PYTHONPATH=str(Path(sneroadseg.__file__).resolve().parents[1]))
        r = subprocess.run([sys.executable, "-m", "sneroadseg", "export", "--checkpoint", str(checkpoint),
                            "--torchscript", str(full / "m.pt"), "--size", "64x64"],
                           capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 2, r.stderr
        assert "disk full" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert temp_files(full) == []


def _bad_checkpoints(tmp_path: Path, good: Path) -> dict[str, Path]:
    from sneroadseg.model.checkpoint import HASH_KEY

    out = {}
    data = good.read_bytes()
    (tmp_path / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "text.pt").write_text("hello, this is not a checkpoint\n")

    torch.save(torch.nn.Linear(2, 2), tmp_path / "legacy.pt")     # a whole pickled module
    ck = torch.load(good, weights_only=True)
    ck.pop(HASH_KEY, None)
    half = dict(ck, state_dict={k: (v.half() if v.is_floating_point() else v) for k, v in ck["state_dict"].items()})
    torch.save(half, tmp_path / "fp16.pt")
    nan = dict(ck, state_dict={k: (torch.full_like(v, float("nan")) if v.is_floating_point() else v)
                               for k, v in ck["state_dict"].items()})
    torch.save(nan, tmp_path / "nan.pt")
    for name in ("truncated", "empty", "text", "legacy", "fp16", "nan"):
        out[name] = tmp_path / f"{name}.pt"
    return out


def test_bad_checkpoints_give_one_line(tmp_path, checkpoint, data, capsys):
    bad = _bad_checkpoints(tmp_path, checkpoint)
    for name, path in bad.items():
        for argv in (["predict", "--checkpoint", str(path), "--data", str(data), "--levels", "1",
                      "--out", str(tmp_path / "p")],
                     ["export", "--checkpoint", str(path), "--torchscript", str(tmp_path / "m.pt")]):
            err = _one_line_error(capsys, main(argv), str(path))
            assert "weights_only=False" not in err and "weights_only" not in err, err
    # --resume from a best.pt (no optimizer state): one line instead of KeyError: 'optimizer'
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(checkpoint.read_bytes())
    rc = main(["train", "--data", str(data), "--out", str(run), "--resume", "--levels", "1",
               "--size", "64x32", "--device", "cpu", "--quiet"])
    _one_line_error(capsys, rc, "no training state")
    # --pretrained with a bad file
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "run2"), "--pretrained", str(bad["text"]),
               "--levels", "1", "--size", "64x32", "--device", "cpu", "--quiet"])
    err = _one_line_error(capsys, rc)
    assert "weights_only=False" not in err


def test_integer_overflow_arguments(data, tmp_path, capsys):
    from sneroadseg.depth import densify
    from sneroadseg.normals import estimate_normals

    z = np.ones((8, 8), np.float32)
    with pytest.raises(ValueError, match="radius"):
        estimate_normals(z, (10, 10, 4, 4), radius=2 ** 40)
    with pytest.raises(ValueError, match="threads"):
        estimate_normals(z, (10, 10, 4, 4), num_threads=2 ** 31)
    u = v = np.arange(3.0)
    with pytest.raises(ValueError, match="num_threads"):
        densify(u, v, np.ones(3), (8, 8), num_threads=2 ** 31)
    with pytest.raises(ValueError, match="top_window"):
        densify(u, v, np.ones(3), (8, 8), top_window=2 ** 40)
    split = data / "training"
    depth = sorted((split / "depth_u16").glob("*.png"))[0]
    calib = split / "calib" / (depth.stem + ".txt")
    for opt, val in (("--threads", "2147483648"), ("--radius", str(2 ** 40))):
        rc = main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / "n.png"), opt, val])
        err = _one_line_error(capsys, rc, opt)
        assert str(depth) not in err
    scan = sorted((split / "velodyne").glob("*.bin"))[0]
    rc = main(["depth", "--velodyne", str(scan), "--calib", str(calib), "--size", "64x32", "-o",
               str(tmp_path / "d.png"), "--threads", "2147483648"])
    _one_line_error(capsys, rc, "--threads")


def test_densify_edge_inputs():
    from sneroadseg.depth import densify
    from sneroadseg.depth.velodyne import project_points

    out = densify(np.array([-100.0, -200, -300]), np.array([5.0, 6, 7]), np.ones(3), (10, 10))
    assert out.shape == (10, 10) and not out.any()                     # every point outside: no depth
    a = densify(np.array([0.0, 9, 0]), np.array([0.0, 0, 9]), np.ones(3), (10, 10), num_threads=None)
    b = densify(np.array([0.0, 9, 0]), np.array([0.0, 0, 9]), np.ones(3), (10, 10), num_threads=0)
    assert np.array_equal(a, b)
    p2 = [100.0, 0, 50, 0, 0, 100, 20, 0, 0, 0, 1, 0]
    tr = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])
    pts = np.array([[10.0, 0.0, 0.0, 0.5]], np.float32)
    flat = project_points(pts, {"P2": p2, "Tr_velo_to_cam": tr}, (40, 100))
    full = project_points(pts, {"P2": np.reshape(p2, (3, 4)), "Tr_velo_to_cam": tr}, (40, 100))
    assert flat.u.tolist() == full.u.tolist() == [50.0]


def test_bad_device_and_missing_onnx(data, checkpoint, tmp_path, capsys, monkeypatch):
    import sys

    rc = main(["predict", "--checkpoint", str(checkpoint), "--data", str(data), "--levels", "1",
               "--out", str(tmp_path / "p"), "--device", "bogus"])
    _one_line_error(capsys, rc, "bogus")
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--device", "bogus", "--levels", "1",
               "--size", "64x32"])
    _one_line_error(capsys, rc, "bogus")
    monkeypatch.setitem(sys.modules, "onnx", None)       # as if onnx were not installed
    rc = main(["export", "--checkpoint", str(checkpoint), "--onnx", str(tmp_path / "m.onnx"), "--size", "64x64"])
    _one_line_error(capsys, rc, "onnx")
    assert not (tmp_path / "m.onnx").exists() and temp_files(tmp_path) == []


def test_messages_name_the_right_file(data, tmp_path, capsys):
    import shutil

    root = tmp_path / "k"
    shutil.copytree(data, root)
    split = root / "training"
    calib = sorted((split / "calib").glob("*.txt"))[0]
    lines = calib.read_text().splitlines()
    lines = [("Tr_cam_to_road: " + " ".join(["0"] * 12)) if ln.startswith("Tr_cam_to_road") else ln for ln in lines]
    calib.write_text("\n".join(lines) + "\n")
    pred = write_predictions(root, tmp_path / "pred")
    rc = main(["bev", "--pred", str(pred), "--kitti", str(root), "--out", str(tmp_path / "bev"), "--quiet"])
    _one_line_error(capsys, rc, str(calib), "singular")
    # a ground-truth pixel of no KITTI colour during prediction names the ground-truth file
    from sneroadseg.io import read_rgb, write_png
    from sneroadseg.workflows.data import RoadDataset

    root2 = tmp_path / "k2"
    shutil.copytree(data, root2)
    gt = sorted((root2 / "training" / "gt_image_2").glob("*.png"))[0]
    rgb = read_rgb(gt).copy()
    rgb[0, 0] = (10, 200, 30)
    write_png(gt, rgb)
    ds = RoadDataset(root2, size=(64, 32))
    with pytest.raises(ValueError, match=gt.name):
        ds.load_native(0)


# --------------------------------------------------------------------------- leftovers


@pytest.mark.slow
def test_a_run_removes_its_stale_temp_files(data, tmp_path):
    from sneroadseg.io import atomic_path, is_temp_name, remove_stale_temps
    from sneroadseg.model.checkpoint import HASH_KEY, load_checkpoint
    from sneroadseg.workflows.train import RUN_FILES, TrainConfig, train

    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "x.csv") as tmp:
            raise RuntimeError("killed")
    assert not Path(tmp).exists()
    names = [Path(tmp).name, ".last.pt.abcd1234.pt", ".log.csv.x1y2z3w4.tmp"]
    assert all(is_temp_name(n, RUN_FILES) for n in names)
    assert not is_temp_name(".last.pt.abcd1234.pt") and not is_temp_name("last.pt", RUN_FILES)
    assert not is_temp_name(".bashrc", RUN_FILES)
    out = tmp_path / "run"
    out.mkdir()
    stale = [".best.pt.sneroadseg-tmp.k2j4h5g6.pt", ".log.csv.sneroadseg-tmp.q1w2e3r4.tmp"]
    # Unmarked names like an older version's temporaries are a user's as far as a run can tell: they stay.
    unmarked = [".last.pt.abcd1234.pt", ".curves.png.abcdefgh.tmp"]
    for n in stale + unmarked:
        (out / n).write_bytes(b"partial")
    (out / ".keep-me").write_text("user file")
    (out / "normals_cache").mkdir()
    cache_tmp = out / "normals_cache" / ".uu_000000.0123456789abcdef.npy.sneroadseg-tmp.abcd1234.tmp"
    cache_tmp.write_bytes(b"partial")
    result = train(TrainConfig(data=str(data), out=str(out), epochs=1, size=(64, 32), levels=1, device="cpu",
                               progress=False, val_fraction=0.34))
    assert result.epochs_run == 1
    assert not any((out / n).exists() for n in stale) and (out / ".keep-me").exists()
    assert all((out / n).read_bytes() == b"partial" for n in unmarked)
    assert not cache_tmp.exists()
    assert HASH_KEY in load_checkpoint(out / "last.pt")
    (out / stale[0]).write_bytes(b"partial")
    assert remove_stale_temps(out) == [out / stale[0]]


def test_two_train_processes_into_one_new_folder(data, tmp_path):
    """Started together, one run trains and the other is refused: the files are all of one run."""
    import subprocess
    import sys

    from sneroadseg.model.checkpoint import load_checkpoint

    out = tmp_path / "run"
    import sneroadseg

    # The package the tests import (the installed one in CI, python/ in a dev tree).
    env = dict(os.environ, PYTHONPATH=str(Path(sneroadseg.__file__).resolve().parents[1]))
    procs = [subprocess.Popen([sys.executable, "-m", "sneroadseg", "train", "--data", str(data), "--out", str(out),
                               "--epochs", "1", "--levels", "1", "--size", "64x32", "--device", "cpu", "--quiet",
                               "--val-fraction", "0.34", "--seed", str(seed)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for seed in (1, 2)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 2], results
    err = next(e for rc, e in results if rc == 2)
    assert "another training run" in err or "already holds a run" in err, err
    winner = 1 + [rc for rc, _ in results].index(0)
    seeds = {load_checkpoint(out / n)["extra"]["seed"] for n in ("best.pt", "last.pt")}
    assert seeds == {winner}
