"""Training from ImageNet weights: --pretrained imagenet, AdamW, the cosine schedule, the encoders' rate."""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
import torch

from helpers.reliability import make_dataset
from sneroadseg.cli import main

TINY = ["--levels", "2", "--size", "64x32", "--device", "cpu", "--quiet", "--val-fraction", "0.34"]
RECIPE = ["--backbone", "efficientnet_lite0", "--pretrained", "imagenet", "--optimizer", "adamw",
          "--schedule", "cosine", "--lr", "1e-3", "--encoder-lr", "3e-4", "--weight-decay", "1e-4"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("pre") / "data", 3)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pre_run") / "run"
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "3", *TINY, *RECIPE]) == 0
    return out


@pytest.mark.slow
def test_the_pretrained_recipe_starts_from_the_shipped_weights(run):
    from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint
    from sneroadseg.model.encoders import imagenet_weights_path

    ck = load_checkpoint(run / "last.pt")
    assert ck["config"]["backbone"] == "efficientnet_lite0"
    assert ck["config"]["normalize"] == "imagenet"  # implied by --pretrained
    model = model_from_checkpoint(run / "last.pt")
    raw = torch.load(imagenet_weights_path("efficientnet_lite0"), weights_only=True)["_conv_stem.weight"]
    stem = model.rgb_encoder.stem[1].weight
    # Three small AdamW steps at 3e-4 move the stem a little, not away from where it started.
    moved = (stem - raw).abs().max().item()
    assert 0 < moved < 0.05 < raw.abs().max().item()


@pytest.mark.slow
def test_adamw_keeps_two_rates_on_a_cosine_schedule(run):
    from sneroadseg.model.checkpoint import load_checkpoint

    ck = load_checkpoint(run / "last.pt")
    groups = ck["optimizer"]["param_groups"]
    assert len(groups) == 2 and "betas" in groups[0]  # AdamW: decoder and heads, then the encoders
    assert [g["initial_lr"] for g in groups] == [pytest.approx(1e-3), pytest.approx(3e-4)]
    # The rate of each epoch is lr * (1 + cos(pi * e / 3)) / 2, e = 0, 1, 2.
    logged = [row["lr"] for row in ck["extra"]["history"]]
    assert logged == [pytest.approx(1e-3 * (1 + math.cos(math.pi * e / 3)) / 2) for e in range(3)]


@pytest.mark.slow
def test_a_resume_cannot_change_the_optimizer_or_drop_the_encoder_rate(data, run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    before = (out / "last.pt").read_bytes()
    base = ["train", "--data", str(data), "--out", str(out), "--resume", "--allow-changes", "--epochs", "4", *TINY]
    other_optimizer = [a if a != "adamw" else "sgd" for a in RECIPE]
    no_encoder_lr = RECIPE[:-4] + RECIPE[-2:]
    for recipe, needle in ((other_optimizer, "keeps its optimizer"), (no_encoder_lr, "encoder_lr set or unset")):
        assert main(base + recipe) == 2
        err = capsys.readouterr().err
        assert needle in err and "another --out" in err and len(err.strip().splitlines()) == 1, err
        assert (out / "last.pt").read_bytes() == before
    # The encoders' rate itself may change (recorded like any other change).
    faster = [a if a != "3e-4" else "1e-4" for a in RECIPE]
    assert main(base + faster) == 0, capsys.readouterr().err


def test_resnet_imagenet_weights_offline_say_where_to_put_the_file(data, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))

    def offline(*a, **kw):
        raise OSError("Network is unreachable")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--epochs", "1", *TINY,
               "--pretrained", "imagenet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    want = tmp_path / "torch" / "hub" / "checkpoints" / "resnet18-f37072fd.pth"
    assert "could not download https://download.pytorch.org/models/resnet18-f37072fd.pth" in err
    assert f"put the file at {want}, or pass --pretrained FILE" in err


@pytest.mark.parametrize("option, value, needle", [
    ("--optimizer", "adam", "invalid choice"), ("--schedule", "linear", "invalid choice"),
    ("--encoder-lr", "0", "encoder_lr must be"), ("--encoder-lr", "nan", "encoder_lr must be")])
def test_bad_optimiser_choices_are_refused(data, tmp_path, capsys, option, value, needle):
    try:
        rc = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--epochs", "1", *TINY, option, value])
    except SystemExit as exc:  # argparse's own refusal of a choice
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and needle in err, err
