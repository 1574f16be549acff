"""bench/real_roads.py's pretrained recipes: which frames train, which choose best.pt, per --select."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from helpers import load_bench

pytest.importorskip("torch")


def _args(out: Path, select: str) -> argparse.Namespace:
    from sneroadseg.normals import NormalChoice

    return argparse.Namespace(out=out, train=1, val=1, render_size=(64, 32), seed=0, lidar_range_noise=0.02,
                              paved_verges=0.0, select=select, epochs=2, max_epochs=30, minutes=8.0,
                              backbone="efficientnet_lite0", size=(64, 32), levels=3, batch_size=4, lr=1e-3,
                              encoder_lr=3e-4, zoom=0.0, normals=NormalChoice("sne_plus", 1))


@pytest.mark.parametrize("select", ["real", "synthetic"])
def test_selection_rule_changes_only_what_chooses_best_pt(tmp_path: Path, select: str) -> None:
    bench = load_bench("real_roads")
    trainable = [f"um_{i:06d}" for i in range(20)]
    cfg = bench.pretrained_config("imagenet", _args(tmp_path, select), Path("/kitti"), trainable, tmp_path / "run")
    picked = trainable[::8]                                   # real_validation_split: every 8th frame
    assert list(cfg.rgb_frames) == [n for n in trainable if n not in picked]   # the same training frames
    if select == "real":
        assert (cfg.val, list(cfg.val_frames), cfg.val_rgb_only) == ("/kitti", picked, True)
    else:
        assert cfg.val == str(tmp_path / "synth_lidar" / "val") and cfg.val_frames is None
        assert (Path(cfg.val) / "training" / "scenes.json").is_file()
    assert bench.run_name("imagenet", _args(tmp_path, select)) == (
        "imagenet_efficientnet_lite0" + ("_synthselect" if select == "synthetic" else ""))


def test_rgb_only_recipe_is_the_imagenet_recipe_with_every_normal_map_zeroed(tmp_path: Path) -> None:
    bench = load_bench("real_roads")
    trainable = [f"um_{i:06d}" for i in range(20)]
    args = _args(tmp_path, "real")
    rgb = bench.pretrained_config("rgb_only", args, Path("/kitti"), trainable, tmp_path / "a")
    both = bench.pretrained_config("imagenet", args, Path("/kitti"), trainable, tmp_path / "b")
    assert (rgb.pretrained, rgb.normal_dropout, rgb.missing_normals) == ("imagenet", 1.0, "skip")
    assert both.normal_dropout == 0.0
    differ = {k for k in vars(rgb) if getattr(rgb, k) != getattr(both, k)}
    assert differ == {"normal_dropout", "out"}
    assert bench.run_name("rgb_only", args) == "rgb_only_efficientnet_lite0"
