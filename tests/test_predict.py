"""Prediction: confidence maps named like the KITTI ground truth, BEV maps, overlays, CLI errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import synth_root
from sneroadseg import io as sio
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.model.inference import upsample_prob
from sneroadseg.workflows.data import RoadDataset
from sneroadseg.workflows.predict import FN_COLOUR, FP_COLOUR, TP_COLOUR, overlay

NATIVE = (100, 40)    # deliberately not a multiple of 32: predict must resize and upsample back
INPUT = (96, 32)


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("pred")
    synth_root(base / "data", 3, 11, NATIVE)
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=5)
    save_checkpoint(base / "ck.pt", model, extra={"input_size": list(INPUT)})
    return {"base": base, "data": base / "data", "ck": base / "ck.pt", "model": model.eval()}


def test_predict_writes_maps_bev_and_overlays(setup, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(setup["ck"]), "--data", str(setup["data"]),
                 "--levels", "3", "--out", str(out), "--bev", "--quiet"]) == 0
    gts = sorted(p.name for p in (setup["data"] / "training/gt_image_2").glob("*.png"))
    assert sorted(p.name for p in out.glob("*.png")) == gts and len(gts) == 3
    assert sorted(p.name for p in (out / "bev").glob("*.png")) == gts
    assert len(list((out / "overlay").glob("*.png"))) == 3
    conf = sio.read_gray8(out / gts[0])
    assert conf.shape == (NATIVE[1], NATIVE[0])
    assert sio.read_gray8(out / "bev" / gts[0]).shape == (800, 400)
    # the map is the 3-level network's probability, upsampled and quantised
    ds = RoadDataset(setup["data"], size=INPUT)
    s = ds[0]
    with torch.no_grad():
        p = setup["model"].predict(s["rgb"][None], s["normals"][None], levels=3)[0]
    want = torch.round(upsample_prob(p, size=NATIVE) * 255).to(torch.uint8).numpy()
    assert np.abs(conf.astype(int) - want.astype(int)).max() <= 1
    # the maps are what the evaluator reads
    from sneroadseg.kitti import evaluate_dir

    res = evaluate_dir(out, setup["data"], "training", space="perspective")
    assert res is not None


def test_overlay_colours_follow_the_paper() -> None:
    rgb = np.full((2, 3, 3), 100, np.uint8)
    pred = np.array([[1, 1, 0], [0, 1, 0]], bool)
    road = np.array([[1, 0, 1], [0, 1, 0]], bool)
    valid = np.array([[1, 1, 1], [1, 0, 1]], bool)
    o = overlay(rgb, pred, road, valid, alpha=1.0)
    assert tuple(o[0, 0]) == TP_COLOUR and tuple(o[0, 1]) == FP_COLOUR and tuple(o[0, 2]) == FN_COLOUR
    assert tuple(o[1, 0]) == (100, 100, 100)      # true negative: the image
    assert tuple(o[1, 1]) == (100, 100, 100)      # not evaluated: the image
    half = overlay(rgb, pred, road, valid)
    assert tuple(half[0, 0]) == (50, 178, 50)     # blended, alpha 0.5
    with pytest.raises(ValueError, match="road has shape"):
        overlay(rgb, pred, road[:1], valid)


def test_predict_errors(setup, tmp_path: Path, capsys) -> None:
    args = ["predict", "--checkpoint", str(setup["ck"]), "--data", str(setup["data"]), "--out", str(tmp_path)]
    assert main(args + ["--levels", "6"]) == 2
    assert "levels must be in 1..5" in capsys.readouterr().err
    assert main(args + ["--levels", "0"]) == 2
    assert main(["predict", "--checkpoint", str(tmp_path / "nope.pt"), "--data", str(setup["data"]),
                 "--out", str(tmp_path)]) == 2
    assert "nope.pt" in capsys.readouterr().err
    assert main(args + ["--size", "100x40"]) == 2
    assert "nearest valid size is 96x32" in capsys.readouterr().err
    (tmp_path / "empty" / "training" / "image_2").mkdir(parents=True)
    assert main(["predict", "--checkpoint", str(setup["ck"]), "--data", str(tmp_path / "empty"),
                 "--out", str(tmp_path)]) == 2
    assert "empty" in capsys.readouterr().err


def test_predict_real_kitti_rgbd_frames(kitti_root: Path, tmp_path: Path) -> None:
    """The real frames with depth, chosen with --frames; the maps keep each frame's own size."""
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "ck.pt", RoadSegPlus("resnet18", levels=1), extra={"input_size": [1248, 384]})
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(tmp_path / "ck.pt"), "--data", str(kitti_root),
                 "--frames", "uu_000001", "--levels", "1", "--out", str(out), "--quiet"]) == 0
    conf = sio.read_gray8(out / "uu_road_000001.png")
    assert conf.shape == sio.read_rgb(kitti_root / "training/image_2/uu_000001.png").shape[:2]
    assert (out / "overlay/uu_000001.png").is_file()
