"""What a new user sees: overlay thresholds, readable plots, help texts, disk use, small CLI cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from sneroadseg import io as sio
from sneroadseg.cli import main
from sneroadseg.kitti import Accumulator, read_confidence, read_gt
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.predict import overlay, overlay_prediction, overlay_threshold_index

NATIVE = (100, 40)
INPUT = (96, 32)


@pytest.fixture(scope="module")
def pred_setup(tmp_path_factory) -> dict:
    from sneroadseg.synth import SceneConfig, write_dataset

    base = tmp_path_factory.mktemp("ux")
    write_dataset(base / "data", 3, 11, SceneConfig(size=NATIVE), split="training", progress=False)
    torch.manual_seed(0)
    save_checkpoint(base / "ck.pt", RoadSegPlus("resnet18", levels=2), extra={"input_size": list(INPUT)})
    return {"base": base, "data": base / "data", "ck": base / "ck.pt"}


# --------------------------------------------------------------------------- overlays


def _predict(setup, out: Path, *extra: str) -> int:
    return main(["predict", "--checkpoint", str(setup["ck"]), "--data", str(setup["data"]), "--levels", "2",
                 "--out", str(out), "--quiet", *extra])


def test_predict_overlays_are_drawn_at_the_maxf_threshold(pred_setup, tmp_path: Path, capsys) -> None:
    out = tmp_path / "maxf"
    assert _predict(pred_setup, out) == 0
    printed = capsys.readouterr().out
    frames = sorted((pred_setup["data"] / "training/image_2").glob("*.png"))
    acc, maps = Accumulator(), {}
    for im in frames:
        road, valid = read_gt(pred_setup["data"] / "training/gt_image_2" / im.name.replace("_", "_road_"))
        conf = read_confidence(out / im.name.replace("_", "_road_"))
        acc.add(conf, road, valid)
        maps[im.stem] = (sio.read_rgb(im), conf, np.asarray(road, bool), np.asarray(valid, bool))
    k = acc.result().threshold_index
    assert k != 128, "the untrained model's MaxF threshold must differ from 0.5 for this test to mean anything"
    assert f"p >= {k / 255:.2f} (the MaxF threshold)" in printed
    for name, (rgb, conf, road, valid) in maps.items():
        assert np.array_equal(sio.read_rgb(out / "overlay" / f"{name}.png"), overlay(rgb, conf >= k, road, valid))
    # 0.5 stays available, and gives other pictures
    half = tmp_path / "half"
    assert _predict(pred_setup, half, "--overlay-threshold", "0.5") == 0
    assert "p >= 0.50" in capsys.readouterr().out
    for name, (rgb, conf, road, valid) in maps.items():
        assert np.array_equal(sio.read_rgb(half / "overlay" / f"{name}.png"), overlay(rgb, conf >= 128, road, valid))
    assert _predict(pred_setup, tmp_path / "bad", "--overlay-threshold", "1.5") == 2
    assert "overlay threshold must be 'maxf' or a number in [0, 1]" in capsys.readouterr().err


def test_predict_without_ground_truth_draws_at_one_half_and_says_so(pred_setup, tmp_path: Path, capsys) -> None:
    data = tmp_path / "nogt"
    shutil.copytree(pred_setup["data"], data)
    shutil.rmtree(data / "training/gt_image_2")
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(pred_setup["ck"]), "--data", str(data), "--levels", "2",
                 "--out", str(out), "--quiet"]) == 0
    assert "p >= 0.50 (no ground truth, so no MaxF threshold)" in capsys.readouterr().out
    for im in sorted((data / "training/image_2").glob("*.png")):
        conf = read_confidence(out / im.name.replace("_", "_road_"))
        assert np.array_equal(sio.read_rgb(out / "overlay" / im.name),
                              overlay_prediction(sio.read_rgb(im), conf >= 128))


def test_overlay_threshold_index() -> None:
    acc = Accumulator()
    acc.add(np.array([[200, 60, 30, 10]], np.uint8), np.array([[1, 1, 0, 0]], bool))
    k, how = overlay_threshold_index("maxf", acc.result())
    assert 30 < k <= 60 and "MaxF" in how
    assert overlay_threshold_index("0.5")[0] == 128 and overlay_threshold_index(0.2)[0] == 51
    assert overlay_threshold_index("maxf", None)[0] == 128
    with pytest.raises(ValueError, match="overlay threshold"):
        overlay_threshold_index("high")


def _fake_evaluation(levels: int = 5) -> dict:
    """An ``evaluate_levels``-shaped result: a young model whose MaxF threshold is low."""
    rng = np.random.default_rng(0)
    h, w = 16, 32
    road = np.zeros((h, w), bool)
    road[8:] = True
    valid = np.ones((h, w), bool)
    prob = np.where(road, rng.uniform(0.15, 0.45, (h, w)), rng.uniform(0.0, 0.2, (h, w)))
    conf = np.round(prob * 255).astype(np.uint8)
    acc = Accumulator()
    acc.add(conf, road, valid)
    m = acc.result()
    nat = {"rgb": np.full((h, w, 3), 90, np.uint8), "normals": np.dstack([np.zeros((h, w, 2)), -np.ones((h, w))]),
           "road": road, "valid": valid}
    frames = [{"nat": nat, "confs": [conf] * levels} for _ in range(2)]
    # perspective and BEV MaxF per level like a demo run's (BEV well below perspective)
    persp = [m] * levels
    bev_values = [0.62, 0.71, 0.76, 0.77, 0.75][:levels]
    from dataclasses import replace

    bev = [replace(m, maxf=v) for v in bev_values]
    persp = [replace(m, maxf=v) for v in [0.84, 0.90, 0.92, 0.924, 0.919][:levels]]
    persp[2] = replace(m, maxf=0.92)  # level 3 keeps the real operating point (threshold_index)
    return {"perspective": persp, "bev": bev, "frames": frames}, conf, m


def test_demo_overlays_use_the_maxf_threshold_and_say_so(tmp_path: Path) -> None:
    from sneroadseg.demo import figures

    ev, conf, m = _fake_evaluation()
    assert m.threshold_index < 128
    figs = figures(tmp_path, ev, [0.01] * 5, 2, 3)
    title = figs["overlays.png"].axes[0].get_title()
    assert f"p >= {m.threshold_index / 255:.2f} (the MaxF threshold)" in title
    drawn = figs["overlays.png"].axes[0].get_images()[0].get_array()
    nat = ev["frames"][0]["nat"]
    assert np.array_equal(np.asarray(drawn), overlay(nat["rgb"], conf >= m.threshold_index, nat["road"], nat["valid"]))
    figs = figures(tmp_path, ev, [0.01] * 5, 2, 3, overlay_threshold=0.5)
    assert "p >= 0.50" in figs["overlays.png"].axes[0].get_title()


# --------------------------------------------------------------------------- plots


def test_levels_legend_hides_no_point(tmp_path: Path) -> None:
    from sneroadseg.demo import figures

    ev, _, _ = _fake_evaluation()
    fig = figures(tmp_path, ev, [0.002, 0.006, 0.01, 0.02, 0.03], 2, 3)["levels.png"]
    fig.canvas.draw()
    ax = [a for a in fig.axes if a.get_legend() is not None][0]
    box = ax.get_legend().get_window_extent()
    points = np.concatenate([ax.transData.transform(line.get_xydata()) for line in ax.get_lines()])
    assert len(points) == 10
    inside = [(x, y) for x, y in points if box.x0 <= x <= box.x1 and box.y0 <= y <= box.y1]
    assert not inside, f"the legend covers {inside}"
    assert (tmp_path / "levels.png").is_file()


def test_curves_after_one_epoch_show_points_and_integer_epochs(tmp_path: Path) -> None:
    from sneroadseg.train import plot_curves

    row = {"epoch": 1, "loss": 1.2, "loss_y1": 0.7, "loss_y2": 0.5, "val_maxf_l1": 0.6, "val_maxf_l2": 0.7,
           "lr": 0.02, "time_s": 3.0}
    fig = plot_curves(tmp_path / "curves.png", [row])
    assert (tmp_path / "curves.png").stat().st_size > 0
    for ax in fig.axes:
        lines = ax.get_lines()
        assert lines and all(line.get_marker() not in (None, "", "None", " ") for line in lines)
        lo, hi = ax.get_xlim()
        ticks = [t for t in ax.get_xticks() if lo - 1e-9 <= t <= hi + 1e-9]
        assert ticks and all(float(t).is_integer() for t in ticks), ticks
    fig = plot_curves(tmp_path / "curves.png", [row, {**row, "epoch": 2}, {**row, "epoch": 3}])
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        assert all(float(t).is_integer() for t in ax.get_xticks() if lo <= t <= hi)
