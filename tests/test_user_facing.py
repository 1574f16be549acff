"""What a new user sees: overlay thresholds, readable plots, help texts, disk use, small CLI cases."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import synth_root
from sneroadseg import io as sio
from sneroadseg.cli import main
from sneroadseg.kitti import Accumulator, read_confidence, read_gt
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.workflows.predict import overlay, overlay_prediction, overlay_threshold_index

NATIVE = (100, 40)
INPUT = (96, 32)


@pytest.fixture(scope="module")
def pred_setup(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("ux")
    synth_root(base / "data", 3, 11, NATIVE)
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
        assert np.array_equal(sio.read_rgb(out / "overlay" / f"{name}.png")[:rgb.shape[0]], overlay(rgb, conf >= k, road, valid))
    # 0.5 stays available, and gives other pictures
    half = tmp_path / "half"
    assert _predict(pred_setup, half, "--overlay-threshold", "0.5") == 0
    assert "p >= 0.50" in capsys.readouterr().out
    for name, (rgb, conf, road, valid) in maps.items():
        assert np.array_equal(sio.read_rgb(half / "overlay" / f"{name}.png")[:rgb.shape[0]], overlay(rgb, conf >= 128, road, valid))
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
        rgb = sio.read_rgb(im)
        drawn = sio.read_rgb(out / "overlay" / im.name)
        assert np.array_equal(drawn[:rgb.shape[0]], overlay_prediction(rgb, conf >= 128))
        from sneroadseg.workflows.predict import LEGEND_HEIGHT, TP_COLOUR
        legend = drawn[rgb.shape[0]:]   # the legend strip under the image: a green swatch, then text
        assert legend.shape[0] == LEGEND_HEIGHT and (legend == TP_COLOUR).all(axis=2).sum() >= 100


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
    from sneroadseg.workflows.data import NativeSample

    nat = NativeSample(frame=None, rgb=np.full((h, w, 3), 90, np.uint8), depth=np.ones((h, w), np.float32),
                       K=np.eye(3), normals=np.dstack([np.zeros((h, w, 2)), -np.ones((h, w))]), road=road, valid=valid)
    frames = [{"nat": nat, "confs": [conf] * levels} for _ in range(2)]
    # perspective and BEV MaxF per level like a demo run's (BEV well below perspective)
    persp = [m] * levels
    bev_values = [0.66, 0.71, 0.76, 0.77, 0.62][:levels]   # level 5 lowest: bottom right
    from dataclasses import replace

    bev = [replace(m, maxf=v) for v in bev_values]
    persp = [replace(m, maxf=v) for v in [0.84, 0.90, 0.92, 0.924, 0.919][:levels]]
    persp[2] = replace(m, maxf=0.92)  # level 3 keeps the real operating point (threshold_index)
    return {"perspective": persp, "bev": bev, "frames": frames}, conf, m


def test_demo_overlays_use_the_maxf_threshold_and_say_so(tmp_path: Path) -> None:
    from sneroadseg.workflows.demo import figures

    ev, conf, m = _fake_evaluation()
    assert m.threshold_index < 128
    figs = figures(tmp_path, ev, [0.01] * 5, 2, 3)
    title = figs["overlays.png"].get_suptitle()
    assert f"p >= {m.threshold_index / 255:.2f} (the MaxF threshold)" in title
    drawn = figs["overlays.png"].axes[0].get_images()[0].get_array()
    nat = ev["frames"][0]["nat"]
    assert np.array_equal(np.asarray(drawn), overlay(nat.rgb, conf >= m.threshold_index, nat.road, nat.valid))
    figs = figures(tmp_path, ev, [0.01] * 5, 2, 3, overlay_threshold=0.5)
    assert "p >= 0.50" in figs["overlays.png"].get_suptitle()


# --------------------------------------------------------------------------- plots


def test_levels_legend_hides_no_point(tmp_path: Path) -> None:
    from sneroadseg.workflows.demo import figures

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
    from sneroadseg.workflows.train import plot_curves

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


# --------------------------------------------------------------------------- --help


def _command_parsers() -> dict:
    import argparse

    from sneroadseg.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"": parser, **sub.choices}


def test_every_option_of_every_command_has_help_and_no_markup() -> None:
    import argparse

    parsers = _command_parsers()
    assert {"demo", "train", "predict", "evaluate", "bev", "depth", "normals", "synth", "export"} <= set(parsers)
    missing, markup = [], []
    for name, p in parsers.items():
        text = p.format_help()
        if "``" in text:
            markup.append(name)
        for action in p._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not (action.help or "").strip():
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert not markup, f"raw ``markup`` in --help of {markup}"
    assert not missing, f"options without help text: {missing}"


def test_the_demo_duration_is_the_same_everywhere() -> None:
    import re

    repo = Path(__file__).resolve().parents[1]
    texts = {"README.md": (repo / "README.md").read_text(),
             "docs/training.md": (repo / "docs/training.md").read_text(),
             "demo --help": _command_parsers()["demo"].format_help()}
    found = {k: set(re.findall(r"about (\d+)\s+minutes", v, re.I)) for k, v in texts.items()}
    assert all(len(v) == 1 for v in found.values()), found
    assert len(set.union(*found.values())) == 1, found


# --------------------------------------------------------------------------- disk, threads, time limit


def _state_bytes(levels: int) -> int:
    """fp32 bytes of a ResNet-18 RoadSeg+ state dict (parameters and buffers) with ``levels`` levels."""
    m = RoadSegPlus("resnet18", levels=levels)
    return 4 * sum(v.numel() for v in m.state_dict().values() if v.is_floating_point())


@pytest.fixture(scope="module")
def cut_short_demo(tmp_path_factory) -> dict:
    """A quick demo of the from-scratch ResNet-18 recipe whose 3 planned epochs are cut to 1 by a
    zero time limit."""
    from dataclasses import replace

    from sneroadseg.workflows.demo import DemoConfig, run_demo

    out = tmp_path_factory.mktemp("demo") / "report"
    cfg = replace(DemoConfig.quick(), epochs=3, train_time_limit_s=0.0, expected_maxf=0.92, progress=False,
                  pretrained=None)
    return {"out": out, "cfg": cfg, "summary": run_demo(out, cfg)}


@pytest.mark.slow
def test_demo_disk_use_is_the_weights_once_plus_the_resumable_state(cut_short_demo) -> None:
    from sneroadseg.workflows.demo import DemoConfig

    out, cfg = cut_short_demo["out"], cut_short_demo["cfg"]
    w = _state_bytes(cfg.levels)
    best, last = (out / "model/best.pt").stat().st_size, (out / "model/last.pt").stat().st_size
    assert w <= best <= w + 1_000_000            # weights only, fp32, once
    assert 2 * w <= last <= 2 * w + 1_000_000    # weights + SGD momentum: what an exact resume needs
    assert not (out / "model/normals_cache").exists() and not list(out.rglob("normal_gt"))
    files = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    rest = files - best - last
    assert rest < 3_000_000, rest
    # The default demo: the same files with more and larger scenes, must stay within 100 MB.
    d = DemoConfig()
    scenes = (d.n_train + d.n_val) * d.size[0] * d.size[1] / ((cfg.n_train + cfg.n_val) * cfg.size[0] * cfg.size[1])
    data = sum(p.stat().st_size for p in (out / "data").rglob("*") if p.is_file())
    projected = 3 * _state_bytes(d.levels) + 2_000_000 + (rest - data) + data * scenes
    assert projected <= 100e6, projected
    assert f"Disk: {files / 1e6:.0f} MB" in (out / "report.md").read_text()


@pytest.mark.slow
def test_a_time_limited_demo_says_so_plainly(cut_short_demo) -> None:
    summary, out = cut_short_demo["summary"], cut_short_demo["out"]
    want = "training cut short by the 0 s time limit: 1 of 3 epochs ran"
    assert want in summary and "a full run reaches about 92 % level-3 MaxF" in summary
    assert want[1:] in (out / "report.md").read_text()


def test_auto_threads_follow_the_free_cores(monkeypatch) -> None:
    from sneroadseg.workflows import threads

    cpus = sorted(threads.os.sched_getaffinity(0))
    samples = iter([{c: (0, 0) for c in cpus},
                    {c: ((100 if i else 0), 100) for i, c in enumerate(cpus)}])   # cpu 0 busy, others idle
    monkeypatch.setattr(threads, "_cpu_times", lambda _cpus: next(samples))
    assert threads.free_cores(0.0) == len(cpus) - 1
    assert threads.threads_for(len(cpus) - 1, len(cpus)) == max(1, len(cpus) - 1)
    assert threads.threads_for(1.7, 2) == 1 and threads.threads_for(1.85, 2) == 2 and threads.threads_for(0, 4) == 1


@pytest.mark.slow
def test_training_with_auto_threads_rechooses_them_every_epoch(pred_setup, tmp_path: Path, monkeypatch) -> None:
    from sneroadseg.workflows import threads
    from sneroadseg.workflows.train import TrainConfig, train

    counts = iter([1, 2, 1])
    monkeypatch.setattr(threads, "auto_threads", lambda *a, **k: next(counts))
    before = torch.get_num_threads()
    try:
        r = train(TrainConfig(data=str(pred_setup["data"]), val=str(pred_setup["data"]), allow_val_overlap=True,
                              size=INPUT, levels=1,
                              epochs=3, out=str(tmp_path / "run"), num_threads="auto", progress=False, patience=None))
    finally:
        torch.set_num_threads(before)
    assert r.threads == [1, 2, 1] and not r.time_limited and r.epochs_planned == 3
    with pytest.raises(ValueError, match="threads"):
        train(TrainConfig(data=str(pred_setup["data"]), out=str(tmp_path / "x"), num_threads="many"))


# --------------------------------------------------------------------------- setup.sh


def _fake_checkout(tmp_path: Path) -> tuple[Path, Path, dict]:
    """A checkout with the real setup.sh and a stand-in .venv/bin/python and dpkg that log what they run."""
    import os
    import stat

    repo = Path(__file__).resolve().parents[1]
    root = tmp_path / "clone"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(repo / "scripts/setup.sh", root / "scripts/setup.sh")
    (root / "cpp").mkdir()
    (root / "cpp/a.cpp").write_text("int a;\n")
    (root / "python/sneroadseg").mkdir(parents=True)
    (root / "python/sneroadseg/x.py").write_text("X = 1\n")
    (root / "CMakeLists.txt").write_text("project(x)\n")
    (root / "pyproject.toml").write_text("[project]\n")
    (root / "constraints.txt").write_text("numpy==2.0.0\n")
    log = tmp_path / "calls.log"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = {"python": f'#!/bin/sh\necho "python $*" >> {log}\nexit 0\n', "dpkg": "#!/bin/sh\nexit 0\n"}
    (root / ".venv/bin").mkdir(parents=True)
    for path, text in ((root / ".venv/bin/python", fake["python"]), (bin_dir / "dpkg", fake["dpkg"])):
        path.write_text(text)
        path.chmod(path.stat().st_mode | stat.S_IXUSR)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    return root, log, env


def test_setup_rebuilds_only_when_the_sources_changed(tmp_path: Path) -> None:
    import subprocess

    root, log, env = _fake_checkout(tmp_path)

    def setup() -> tuple[str, int]:
        log.write_text("")
        out = subprocess.run(["bash", "scripts/setup.sh"], cwd=root, env=env, capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0, out.stderr
        return out.stdout, log.read_text().count("install --no-build-isolation")

    text, builds = setup()
    assert builds == 1 and "building and installing sneroadseg" in text and "minutes" in text
    assert (root / ".venv/sneroadseg-build.sha256").is_file()
    text, builds = setup()
    assert builds == 0 and "no rebuild" in text
    for changed in ("python/sneroadseg/x.py", "cpp/a.cpp", "pyproject.toml", "CMakeLists.txt", "constraints.txt"):
        (root / changed).write_text((root / changed).read_text() + "\n")
        text, builds = setup()
        assert builds == 1, changed
        assert setup()[1] == 0
    (root / "python/sneroadseg/new.py").write_text("")         # a new module counts too
    assert setup()[1] == 1
    (root / "python/sneroadseg/_core.so").write_text("")       # a dev build's output does not
    assert setup()[1] == 0


# --------------------------------------------------------------------------- small things


def test_depth_names_a_missing_scan_before_anything_else(kitti_root: Path, tmp_path: Path, capsys) -> None:
    calib = kitti_root / "training/calib/uu_000000.txt"
    assert main(["depth", "--velodyne", str(tmp_path / "missing.bin"), "--calib", str(calib),
                 "-o", str(tmp_path / "d.png")]) == 2
    err = capsys.readouterr().err
    assert "missing.bin: no such Velodyne scan" in err and "size" not in err
    scan = kitti_root / "training/velodyne/um_000000.bin"
    assert main(["depth", "--velodyne", str(scan), "--calib", str(tmp_path / "nope.txt"), "-o",
                 str(tmp_path / "d.png")]) == 2
    assert "nope.txt: no such calib file" in capsys.readouterr().err


def test_a_png_writer_refuses_another_extension(kitti_root: Path, tmp_path: Path, capsys) -> None:
    depth = kitti_root / "training/depth_u16/uu_000000.png"
    calib = kitti_root / "training/calib/uu_000000.txt"
    assert main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / "n.jpg")]) == 2
    assert "give a .png name" in capsys.readouterr().err and not (tmp_path / "n.jpg").exists()
    assert main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / "n.png"),
                 "--npy", str(tmp_path / "n.bin")]) == 2
    assert "give a .npy name" in capsys.readouterr().err
    assert main(["depth", "--velodyne", str(kitti_root / "training/velodyne/uu_000000.bin"), "--calib",
                 str(calib), "-o", str(tmp_path / "d.jpg")]) == 2
    assert ".png" in capsys.readouterr().err and not (tmp_path / "d.jpg").exists()


@pytest.fixture(scope="module")
def kitti_predictions(kitti_root: Path, tmp_path_factory) -> dict:
    """A 1-level model's predictions on the real root, where only some frames have depth."""
    base = tmp_path_factory.mktemp("kp")
    torch.manual_seed(0)
    save_checkpoint(base / "ck.pt", RoadSegPlus("resnet18", levels=1), extra={"input_size": [320, 96]})
    return {"ck": base / "ck.pt", "out": base / "pred",
            "with_depth": sorted(p.stem for p in (kitti_root / "training/depth_u16").glob("*.png"))}


def test_predict_skips_frames_without_depth_and_says_so(kitti_root: Path, kitti_predictions, capsys) -> None:
    k = kitti_predictions
    n_all = len(list((kitti_root / "training/image_2").glob("*.png")))
    assert 0 < len(k["with_depth"]) < n_all
    assert main(["predict", "--checkpoint", str(k["ck"]), "--data", str(kitti_root), "--levels", "1",
                 "--out", str(k["out"]), "--quiet", "--no-overlays"]) == 0
    out = capsys.readouterr().out
    assert f"skipped {n_all - len(k['with_depth'])} frame(s) without a depth map" in out
    assert sorted(p.name for p in k["out"].glob("*.png")) == [n.replace("_", "_road_") + ".png"
                                                              for n in k["with_depth"]]
    assert main(["predict", "--checkpoint", str(k["ck"]), "--data", str(kitti_root), "--levels", "1",
                 "--out", str(k["out"].parent / "strict"), "--quiet", "--require-depth"]) == 2
    assert "missing depth file for frame" in capsys.readouterr().err


def test_predict_missing_depth_rgb_predicts_every_frame_and_evaluate_scores_them(
        kitti_root: Path, tmp_path: Path, capsys) -> None:
    """--missing-depth rgb: the frames without depth through the missing-normals path, so every
    frame gets a map and the folder evaluates; skip names the options, and evaluate and bev on
    the partial folder name --frames. (Four frames, two with depth, to stay fast.)"""
    torch.manual_seed(0)
    ck = tmp_path / "ck.pt"
    save_checkpoint(ck, RoadSegPlus("resnet18", levels=1, missing_normals="skip"), extra={"input_size": [64, 32]})
    frames = "um_000052,umm_000000,uu_000000,uu_000001"   # uu_000000 and uu_000001 have depth
    out = tmp_path / "pred"
    base = ["predict", "--checkpoint", str(ck), "--data", str(kitti_root), "--levels", "1", "--quiet",
            "--no-overlays", "--frames", frames]
    assert main(base + ["--out", str(out), "--missing-depth", "rgb"]) == 0
    printed = capsys.readouterr().out
    assert "wrote 4 confidence maps" in printed
    assert "network input 64 x 32 (the checkpoint's training size; --size WxH sets another)" in printed
    assert "predicted 2 frame(s) without a depth map from RGB alone" in printed
    assert "missing_normals='skip'" in printed
    assert sorted(p.name for p in out.glob("*.png")) == [
        "um_road_000052.png", "umm_road_000000.png", "uu_road_000000.png", "uu_road_000001.png"]
    assert main(["evaluate", "--pred", str(out), "--kitti", str(kitti_root), "--quiet", "--frames", frames]) == 0
    assert "urban_road" in capsys.readouterr().out
    # the default skips them and says what else it can do
    assert main(base + ["--out", str(tmp_path / "skip")]) == 0
    skip_line = [line for line in capsys.readouterr().out.splitlines() if line.startswith("skipped")][0]
    assert skip_line.startswith("skipped 2 frame(s) without a depth map")
    assert "--missing-depth rgb" in skip_line and "--missing-depth fail" in skip_line
    assert "sneroadseg depth --kitti" in skip_line
    for cmd in (["evaluate", "--kitti", str(kitti_root)], ["bev", "--kitti", str(kitti_root), "--out", str(tmp_path / "b")]):
        assert main(cmd + ["--pred", str(tmp_path / "skip"), "--quiet"]) == 2
        assert "it has maps for 2 of the 127 frames: select those with --frames" in capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "fail"), "--missing-depth", "fail"]) == 2
    assert "missing depth file for frame" in capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "x"), "--missing-depth", "rgb", "--require-depth"]) == 2
    assert "--require-depth contradicts --missing-depth rgb" in capsys.readouterr().err


def test_evaluate_and_bev_score_a_subset_with_frames(kitti_root: Path, kitti_predictions, tmp_path: Path,
                                                     capsys) -> None:
    k = kitti_predictions
    if not k["out"].is_dir():
        assert main(["predict", "--checkpoint", str(k["ck"]), "--data", str(kitti_root), "--levels", "1",
                     "--out", str(k["out"]), "--quiet", "--no-overlays"]) == 0
    frames = ",".join(k["with_depth"])
    base = ["evaluate", "--pred", str(k["out"]), "--kitti", str(kitti_root), "--space", "perspective"]
    assert main(base) == 2                                  # every ground-truth frame needs a prediction
    assert "prediction file(s) missing" in capsys.readouterr().err
    assert main(base + ["--frames", frames, "--json", str(tmp_path / "r.json")]) == 0
    import json

    res = json.loads((tmp_path / "r.json").read_text())["categories"]
    from sneroadseg.kitti import KittiRoad, evaluate_frames

    ds = KittiRoad(kitti_root, "training")
    chosen = [ds[n] for n in k["with_depth"]]
    want = evaluate_frames(chosen, {f.name: k["out"] / f"{f.gt_name}.png" for f in chosen}, "perspective")
    assert res["urban_road"]["maxf"] == pytest.approx(want["urban_road"].maxf, abs=1e-12)
    assert main(base + ["--frames", "uu_999999"]) == 2
    assert "uu_999999" in capsys.readouterr().err
    assert main(["bev", "--pred", str(k["out"]), "--kitti", str(kitti_root), "--frames", frames,
                 "--out", str(tmp_path / "bev"), "--quiet"]) == 0
    assert sorted(p.stem for p in (tmp_path / "bev").glob("*.png")) == [n.replace("_", "_road_")
                                                                        for n in k["with_depth"]]


def test_train_skips_frames_without_depth_or_takes_frames(kitti_root: Path, kitti_predictions, tmp_path: Path,
                                                          capsys) -> None:
    k = kitti_predictions
    common = ["train", "--data", str(kitti_root), "--levels", "1", "--epochs", "1", "--size", "320x96",
              "--quiet", "--patience", "0"]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    assert "frame(s) without a depth map" in capsys.readouterr().out
    assert main(common + ["--out", str(tmp_path / "b"), "--frames", ",".join(k["with_depth"])]) == 0
    assert "without a depth map" not in capsys.readouterr().out
    assert main(common + ["--out", str(tmp_path / "c"), "--require-depth"]) == 2
    assert "missing depth file for frame" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "d"), "--frames", "um_000000"]) == 2
    assert "depth" in capsys.readouterr().err


@pytest.mark.slow
def test_time_limit_ahead_stops_before_an_epoch_that_would_overrun(pred_setup, tmp_path: Path, monkeypatch) -> None:
    import itertools
    import types

    from sneroadseg.workflows import train as train_mod

    def run(ahead: bool, out: str):
        clock = itertools.count(0, 10)   # every reading of the clock is 10 s later
        monkeypatch.setattr(train_mod, "time", types.SimpleNamespace(perf_counter=lambda: float(next(clock))))
        return train_mod.train(train_mod.TrainConfig(
            data=str(pred_setup["data"]), val=str(pred_setup["data"]), allow_val_overlap=True,
            size=INPUT, levels=1, epochs=4,
            out=str(tmp_path / out), progress=False, patience=None, time_limit_s=35.0, time_limit_ahead=ahead))

    behind, ahead = run(False, "a"), run(True, "b")
    assert behind.epochs_run == 2 and behind.time_limited      # the epoch that passed 35 s ran
    assert ahead.epochs_run == 1 and ahead.time_limited        # 20 s + another 20 s would pass 35 s


def test_demo_figures_carry_titles_legends_and_keys(tmp_path: Path) -> None:
    """levels.png from zero with a title and a legend entry for every mark (the grey time bars too);
    normals.png and overlays.png name their frames; normals.png has a colour key, overlays.png a legend."""
    from sneroadseg.workflows.demo import figures

    ev, _, _ = _fake_evaluation()
    figs = figures(tmp_path, ev, [0.01] * 5, 2, 3)
    lv = figs["levels.png"].axes[0]
    assert lv.get_ylim()[0] == 0 and lv.get_title()
    assert [t.get_text() for t in lv.get_legend().get_texts()] == ["MaxF perspective", "MaxF BEV",
                                                                   "forward time (right axis)"]
    normals = figs["normals.png"]
    assert "frame: RGB" in [a.get_title() for a in normals.axes]
    assert any("normal colours" in a.get_title() for a in normals.axes) and normals.get_suptitle()
    overlays = figs["overlays.png"]
    assert [a.get_title() for a in overlays.axes] == ["frame", "frame"]
    assert [t.get_text() for t in overlays.legends[0].get_texts()] == ["road found (TP)", "false road (FP)",
                                                                       "road missed (FN)"]
