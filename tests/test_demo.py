"""The demo in --quick mode: every report file appears and the summary names every level."""
from __future__ import annotations

from pathlib import Path

import pytest

from sneroadseg.cli import main


@pytest.mark.slow
def test_quick_demo_writes_the_report(tmp_path: Path, capsys) -> None:
    out = tmp_path / "report"
    assert main(["demo", "--quick", "--out", str(out), "--quiet", "--threads", "2", "--kitti", "none"]) == 0
    for name in ("report.md", "normals.png", "overlays.png", "pr_curves.png", "levels.png",
                 "model/best.pt", "model/last.pt", "model/log.csv", "model/curves.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split("|")[1].strip() for r in rows] == ["1", "2", "3"]  # the pretrained recipe trains 3 levels
    summary = capsys.readouterr().out
    assert "level 3 validation MaxF" in summary and "report.md" in summary
    assert len(list((out / "data/train/training/image_2").glob("*.png"))) == 4


@pytest.mark.slow
def test_quick_demo_scores_the_real_frames(tmp_path: Path, capsys, kitti_root: Path) -> None:
    """With a KITTI root the report adds the real frames (3 RGB-D, 31 held out) and their overlays."""
    out = tmp_path / "report"
    assert main(["demo", "--quick", "--out", str(out), "--quiet", "--threads", "2", "--kitti", str(kitti_root),
                 "--train-on-real"]) == 0
    report = (out / "report.md").read_text()
    real = report[report.index("## Real KITTI road frames"):]
    assert "3 real RGB-D frames" in real and "31 held-out real frames" in real
    rows = [line for line in real.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split("|")[1].strip() for r in rows] == ["1", "2", "3"]
    assert all(0 <= float(v) <= 100 for r in rows for v in r.split("|")[2:-1])
    assert (out / "real_overlays.png").stat().st_size > 0
    assert "real RGB-D frames" in capsys.readouterr().out
    # the demo trained on real frames too: the RGB-only ones, never the RGB-D test frames
    import torch
    ckpt = torch.load(out / "model" / "best.pt", weights_only=True)
    assert ckpt["extra"]["train_config"]["rgb_data"] == str(kitti_root)
    used = ckpt["extra"]["train_config"]["rgb_frames"]
    assert len(used) == 4 and not {"um_000000", "uu_000000", "uu_000001"} & set(used)


def test_real_frames_join_training_with_their_own_schedule(kitti_root: Path) -> None:
    from sneroadseg.workflows.demo import DemoConfig, real_training_frames

    assert not DemoConfig(kitti=str(kitti_root)).trains_on_real()   # off by default
    cfg = DemoConfig(kitti=str(kitti_root), real_training=True)
    assert cfg.trains_on_real()
    real = cfg.for_real_frames()
    assert (real.epochs, real.lr_step, real.normal_dropout) == (cfg.real_epochs, cfg.real_lr_step, 0.5)
    assert (real.n_train, real.size, real.lr) == (cfg.n_train, cfg.size, cfg.lr)   # the rest unchanged
    frames = real_training_frames(cfg)
    assert len(frames) == 93 and not {"um_000000", "uu_000000", "uu_000001"} & set(frames)
    # without a KITTI root: the synthetic recipe, no real frames
    assert real_training_frames(DemoConfig(kitti=None, real_training=True)) == []


def test_the_pretrained_recipe_is_the_default_when_its_weights_are_installed(kitti_root: Path) -> None:
    from sneroadseg.workflows.demo import PRETRAINED_BACKBONE, DemoConfig

    cfg = DemoConfig(kitti=str(kitti_root))
    assert cfg.uses_pretrained()
    pre = cfg.pretrained_recipe()
    assert (pre.backbone, pre.pretrained, pre.optimizer, pre.schedule) == (PRETRAINED_BACKBONE, "imagenet",
                                                                          "adamw", "cosine")
    assert pre.trains_on_real() and pre.encoder_lr < pre.lr  # the real frames join; the encoders learn slower
    assert pre.levels == cfg.pretrained_levels == 3 and PRETRAINED_BACKBONE == "efficientnet_lite0_dilated"
    assert pre.for_real_frames().epochs == cfg.pretrained_real_epochs == 6   # an epoch holds the real frames too
    synthetic_only = DemoConfig(kitti=None).pretrained_recipe()
    assert not synthetic_only.trains_on_real() and synthetic_only.epochs == cfg.pretrained_epochs == 24
    assert not DemoConfig(pretrained=None).uses_pretrained()


@pytest.mark.slow
def test_quick_pretrained_demo_starts_from_imagenet(tmp_path: Path, capsys, kitti_root: Path) -> None:
    import torch

    from sneroadseg.model.encoders import imagenet_weights_path

    out = tmp_path / "report"
    assert main(["demo", "--quick", "--out", str(out), "--quiet", "--threads", "2", "--kitti", str(kitti_root)]) == 0
    report = (out / "report.md").read_text()
    assert "efficientnet_lite0_dilated from ImageNet weights" in report
    assert "AdamW lr 0.001 (encoders 0.0003)" in report
    ckpt = torch.load(out / "model" / "best.pt", weights_only=True)
    assert ckpt["config"]["backbone"] == "efficientnet_lite0_dilated" and ckpt["config"]["normalize"] == "imagenet"
    assert ckpt["config"]["levels"] == 3
    assert ckpt["extra"]["train_config"]["rgb_data"] == str(kitti_root)
    stem = ckpt["state_dict"]["rgb_encoder.stem.1.weight"]
    raw = torch.load(imagenet_weights_path("efficientnet_lite0"), weights_only=True)["_conv_stem.weight"]
    assert (stem - raw).abs().max() < 0.05  # one short epoch from the ImageNet stem, not from a random one
    assert main(["demo", "--quick", "--out", str(tmp_path / "r2"), "--quiet", "--kitti", "none",
                 "--no-pretrained"]) == 0
    assert "resnet18" in (tmp_path / "r2" / "report.md").read_text()
