"""The normal estimator is a choice carried end to end: dataset, training,
checkpoint, prediction (the checkpoint's choice unless told otherwise), CLI."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import synth_root
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import load_checkpoint, save_checkpoint
from sneroadseg.normals import NormalChoice, estimate_normals
from sneroadseg.workflows.data import RoadDataset

NATIVE, INPUT = (96, 64), (96, 64)
FIT = NormalChoice("inverse_depth_fit", 3)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("choice") / "data"
    synth_root(root, 4, 5, NATIVE)
    return root


@pytest.fixture
def calls(monkeypatch):
    """Every estimator run through NormalChoice.compute, as (method, radius)."""
    seen = []
    real = NormalChoice.compute

    def spy(self, depth, K):
        seen.append((self.method, self.radius))
        return real(self, depth, K)

    monkeypatch.setattr(NormalChoice, "compute", spy)
    return seen


def test_choice_validates_and_round_trips():
    with pytest.raises(ValueError, match="method"):
        NormalChoice("bogus", 1)
    with pytest.raises(ValueError, match="radius"):
        NormalChoice("sne_plus", 11)
    assert NormalChoice.from_record(FIT.to_record()) == FIT
    assert NormalChoice.from_record(None) == NormalChoice("sne_plus", 1)
    with pytest.raises(ValueError, match="ck.pt"):
        NormalChoice.from_record({"method": "sne_plus"}, "ck.pt")


def test_dataset_uses_the_choice_and_caches_each_apart(data, tmp_path):
    sne = RoadDataset(data, size=INPUT, cache_dir=tmp_path)
    fit = RoadDataset(data, size=INPUT, cache_dir=tmp_path, normals=FIT)
    a, b = sne.load_native(0), fit.load_native(0)
    assert np.array_equal(a.normals, estimate_normals(a.depth, a.K))
    assert np.array_equal(b.normals, estimate_normals(b.depth, b.K, FIT.method, radius=FIT.radius))
    assert not np.array_equal(a.normals, b.normals)
    assert len(list(tmp_path.glob(f"{a.frame.name}.*.npy"))) == 2     # one cache entry per choice
    assert np.array_equal(fit.load_native(0).normals, b.normals)  # served from the cache


@pytest.mark.slow
def test_training_records_the_choice_and_resume_checks_it(data, tmp_path):
    from sneroadseg.workflows.train import TrainConfig, train

    cfg = TrainConfig(data=str(data), levels=2, size=INPUT, epochs=1, batch_size=2, out=str(tmp_path / "run"),
                      device="cpu", progress=False, normal_method=FIT.method, normal_radius=FIT.radius)
    train(cfg)
    for name in ("best.pt", "last.pt"):
        extra = load_checkpoint(tmp_path / "run" / name)["extra"]
        assert NormalChoice.from_record(extra["normals"]) == FIT
    cfg.epochs, cfg.resume, cfg.normal_method, cfg.normal_radius = 2, True, "sne_plus", 1
    with pytest.raises(ValueError, match="inverse_depth_fit r=3"):
        train(cfg)


@pytest.fixture(scope="module")
def fit_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ck") / "fit.pt"
    save_checkpoint(path, RoadSegPlus("resnet18", levels=2),
                    extra={"input_size": list(INPUT), "normals": FIT.to_record()})
    return path


def test_predict_uses_the_checkpoints_choice(data, fit_checkpoint, tmp_path, calls, capsys):
    assert main(["predict", "--checkpoint", str(fit_checkpoint), "--data", str(data), "--levels", "2",
                 "--out", str(tmp_path / "p"), "--engine", "torch", "--no-overlays", "--quiet"]) == 0
    assert calls and set(calls) == {(FIT.method, FIT.radius)}
    assert "warning" not in capsys.readouterr().out


def test_predict_override_is_used_with_a_warning(data, fit_checkpoint, tmp_path, calls, capsys):
    assert main(["predict", "--checkpoint", str(fit_checkpoint), "--data", str(data), "--levels", "2",
                 "--out", str(tmp_path / "p"), "--engine", "torch", "--no-overlays", "--quiet",
                 "--normal-radius", "10"]) == 0
    assert set(calls) == {("inverse_depth_fit", 10)}      # the method stays the checkpoint's
    out = capsys.readouterr().out
    assert "trained on inverse_depth_fit r=3 normals; predicting with inverse_depth_fit r=10" in out


def test_an_older_checkpoint_means_sne_plus(data, tmp_path, calls):
    path = tmp_path / "old.pt"
    save_checkpoint(path, RoadSegPlus("resnet18", levels=1), extra={"input_size": list(INPUT)})
    assert main(["predict", "--checkpoint", str(path), "--data", str(data), "--levels", "1",
                 "--out", str(tmp_path / "p"), "--engine", "torch", "--no-overlays", "--quiet"]) == 0
    assert set(calls) == {("sne_plus", 1)}


@pytest.mark.parametrize("args,word", [(["--normals", "bogus"], "invalid choice"),
                                       (["--normal-radius", "0"], "radius")])
def test_cli_rejects_a_bad_choice(data, tmp_path, capsys, args, word):
    try:
        code = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--epochs", "1"] + args)
    except SystemExit as exc:           # argparse's own refusals
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert word in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()
