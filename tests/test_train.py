"""Training: the deep-supervision loss, gradients to every head, learning on synthetic scenes,
checkpoints, resume, logs, and the train CLI's errors."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from helpers import worker_threads
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint
from sneroadseg.model.inference import level_probabilities
from sneroadseg.workflows.data import RoadDataset
from sneroadseg.workflows.train import TrainConfig, deep_supervision_loss, train, validate

SIZE = (128, 64)   # W x H: small enough for seconds per epoch on two cores


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> dict[str, Path]:
    """Synthetic train/val roots rendered at the training size (no resizing needed)."""
    from sneroadseg.synth import SceneConfig, write_dataset

    base = tmp_path_factory.mktemp("scenes")
    cfg = SceneConfig(size=SIZE)
    write_dataset(base / "train", 32, 0, cfg, split="training", progress=False)
    write_dataset(base / "val", 12, 5000, cfg, split="training", progress=False)
    return {"train": base / "train", "val": base / "val"}


def _fast(scenes, out: Path, **kw) -> TrainConfig:
    base = dict(data=str(scenes["train"]), val=str(scenes["val"]), size=SIZE, levels=3, epochs=1,
                batch_size=4, lr=0.02, patience=None, out=str(out), num_threads=worker_threads(), progress=False,
                in_memory=True, seed=0)
    base.update(kw)
    return TrainConfig(**base)


# ------------------------------------------------------------------ loss


def test_loss_is_weighted_ce_over_valid_pixels() -> None:
    g = torch.Generator().manual_seed(0)
    logits = [torch.randn(2, 2, 4, 5, generator=g) for _ in range(3)]
    label = torch.randint(0, 2, (2, 4, 5), generator=g)
    valid = torch.rand(2, 4, 5, generator=g) > 0.3
    total, heads = deep_supervision_loss(logits, label, valid, [1.0, 0.5, 2.0])
    for y, h in zip(logits, heads):
        want = F.cross_entropy(y.permute(0, 2, 3, 1)[valid], label[valid])
        assert torch.allclose(h, want, atol=1e-6)
    assert torch.allclose(total, heads[0] + 0.5 * heads[1] + 2.0 * heads[2])
    # what happens on invalid pixels does not matter
    bent = [y.clone() for y in logits]
    for y in bent:
        y.permute(0, 2, 3, 1)[~valid] = 100.0
    assert torch.allclose(deep_supervision_loss(bent, label, valid, [1.0, 0.5, 2.0])[0], total)
    # no valid pixel: zero, still differentiable
    z, _ = deep_supervision_loss([y.requires_grad_() for y in logits], label, torch.zeros_like(valid), [1, 1, 1])
    z.backward()
    assert z.item() == 0.0
    with pytest.raises(ValueError, match="loss weights"):
        deep_supervision_loss(logits, label, valid, [1.0])


def test_every_head_and_level_receives_gradients() -> None:
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=5)
    rgb, nrm = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64) * 2 - 1
    label = (torch.rand(2, 64, 64) > 0.5).long()
    total, _ = deep_supervision_loss(model(rgb, nrm), label, torch.ones(2, 64, 64, dtype=torch.bool), [1] * 5)
    total.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    # each head alone reaches its own parameters (deep supervision is really per head)
    for k in range(5):
        model.zero_grad()
        logits = model(rgb, nrm)
        F.cross_entropy(logits[k], label).backward()
        assert model.heads[k].conv.weight.grad.abs().sum() > 0
        assert all(model.heads[j].conv.weight.grad is None or model.heads[j].conv.weight.grad.abs().sum() == 0
                   for j in range(5) if j != k)


def test_level_probabilities_equal_the_pruned_networks() -> None:
    torch.manual_seed(1)
    model = RoadSegPlus("resnet18", levels=5).eval()
    rgb, nrm = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96) * 2 - 1
    with torch.no_grad():
        probs = level_probabilities(model(rgb, nrm))
    for lv, p in enumerate(probs, start=1):
        assert torch.allclose(p, model.prune(lv).eval().predict(rgb, nrm), atol=1e-6)


# ------------------------------------------------------------------ learning


@pytest.mark.slow
def test_training_on_synthetic_scenes_reaches_80_percent_maxf(scenes, tmp_path: Path) -> None:
    cfg = _fast(scenes, tmp_path / "run", epochs=7, batch_size=2, lr_step=5, lr_gamma=0.5)
    torch.manual_seed(0)
    untrained = RoadSegPlus("resnet18", levels=3)
    val_ds = RoadDataset(scenes["val"], size=SIZE)
    before = validate(untrained, val_ds, torch.device("cpu"))[2].maxf
    result = train(cfg)
    after = result.history[-1]["val_maxf_l3"]
    assert result.best_maxf >= 0.80, result.history
    assert before < result.best_maxf - 0.15, (before, result.best_maxf)
    # logs and checkpoints
    run = tmp_path / "run"
    rows = list(csv.DictReader((run / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 8))
    assert {"loss", "loss_y1", "loss_y3", "val_maxf_l1", "val_maxf_l3", "lr", "time_s"} <= set(rows[0])
    assert float(rows[-1]["loss"]) < float(rows[0]["loss"])
    assert float(rows[-1]["lr"]) == pytest.approx(0.01)   # halved after 5 epochs
    assert (run / "curves.png").stat().st_size > 1000
    best = load_checkpoint(run / "best.pt")
    assert best["extra"]["input_size"] == list(SIZE) and best["config"]["levels"] == 3
    assert best["extra"]["best_maxf"] == pytest.approx(result.best_maxf)
    # best.pt really holds the best epoch's weights: validating it reproduces the score
    m = model_from_checkpoint(run / "best.pt")
    assert validate(m, val_ds, torch.device("cpu"))[2].maxf == pytest.approx(result.best_maxf, abs=1e-9)
    assert after <= result.best_maxf


@pytest.mark.slow
def test_resume_continues_exactly_like_an_uninterrupted_run(scenes, tmp_path: Path) -> None:
    small = dict(size=(64, 32), levels=2, batch_size=8, val=None, val_fraction=0.25)
    straight = train(_fast(scenes, tmp_path / "a", epochs=2, lr_step=1, **small))
    train(_fast(scenes, tmp_path / "b", epochs=1, lr_step=1, **small))        # "killed" after epoch 1
    assert main(["train", "--data", str(scenes["train"]), "--size", "64x32", "--levels", "2",
                 "--batch-size", "8", "--lr", "0.02", "--lr-step", "1", "--epochs", "2", "--patience", "0",
                 "--val-fraction", "0.25", "--out", str(tmp_path / "b"), "--resume", "--threads", str(worker_threads()),
                 "--quiet"]) == 0
    a, b = load_checkpoint(tmp_path / "a/last.pt"), load_checkpoint(tmp_path / "b/last.pt")
    assert a["epoch"] == b["epoch"] == 1
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k
    assert a["scheduler"] == b["scheduler"]
    assert [r["val_maxf_l2"] for r in a["extra"]["history"]] == [r["val_maxf_l2"] for r in b["extra"]["history"]]
    assert straight.epochs_run == 2


@pytest.mark.slow
def test_early_stopping_stops_after_patience(scenes, tmp_path: Path, monkeypatch) -> None:
    import types

    import sneroadseg.workflows.train as T

    scores = iter([0.5, 0.6, 0.55, 0.58, 0.9, 0.95])
    monkeypatch.setattr(T, "validate", lambda *a, **k: [types.SimpleNamespace(maxf=next(scores))])
    r = train(_fast(scenes, tmp_path / "r", epochs=6, patience=2, size=(64, 32), levels=1))
    assert (r.epochs_run, r.best_epoch, r.best_maxf) == (4, 2, 0.6)
    assert load_checkpoint(tmp_path / "r/best.pt")["epoch"] == 1   # 0-based epoch of the best score
    # resuming a run that stopped early does not train further
    assert train(_fast(scenes, tmp_path / "r", epochs=6, patience=2, size=(64, 32), levels=1,
                       resume=True)).epochs_run == 4


@pytest.mark.slow
def test_time_limit_stops_after_the_epoch_that_passes_it(scenes, tmp_path: Path) -> None:
    r = train(_fast(scenes, tmp_path / "t", epochs=3, time_limit_s=0.0, size=(64, 32), levels=1))
    assert r.epochs_run == 1 and (tmp_path / "t/last.pt").is_file()


@pytest.mark.slow
def test_pretrained_weights_start_both_encoders(scenes, tmp_path: Path) -> None:
    from sneroadseg.model import build_encoder

    torch.manual_seed(123)
    enc = build_encoder("resnet18")
    state = {k: v for k, v in enc.state_dict().items()}
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)  # torchvision's classifier
    torch.save(state, tmp_path / "resnet18.pth")
    r = train(_fast(scenes, tmp_path / "p", lr=1e-9, momentum=0.0, size=(64, 32), levels=1,
                    pretrained=str(tmp_path / "resnet18.pth")))
    for stream in (r.model.rgb_encoder, r.model.normal_encoder):
        assert torch.allclose(stream.conv1.weight, enc.conv1.weight, atol=1e-6)
    with pytest.raises(FileNotFoundError, match="no such weights file"):
        train(_fast(scenes, tmp_path / "q", pretrained=str(tmp_path / "none.pth")))


# ------------------------------------------------------------------ errors


def test_run_folder_errors(scenes, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        train(_fast(scenes, tmp_path / "none", resume=True))
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "last.pt").write_bytes(b"x")
    with pytest.raises(ValueError, match="already holds a run"):
        train(_fast(scenes, tmp_path / "busy"))


def test_bad_options_are_clear_errors(scenes, tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="loss_weights has 2 values but the model has 3 levels"):
        train(_fast(scenes, tmp_path / "w", loss_weights=[1, 1]))
    with pytest.raises(ValueError, match="val_level must be in 1..3"):
        train(_fast(scenes, tmp_path / "v", val_level=4))
    with pytest.raises(ValueError, match="nearest valid size is 128x64"):
        train(_fast(scenes, tmp_path / "s", size=(130, 60)))
    with pytest.raises(ValueError, match="levels"):
        train(_fast(scenes, tmp_path / "l", levels=6, loss_weights=[1] * 6))
    assert main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "m")]) == 2
    assert "missing" in capsys.readouterr().err
    # a resumed run must keep its architecture
    train(_fast(scenes, tmp_path / "arch", size=(64, 32), levels=1, val=None, val_fraction=0.25))
    with pytest.raises(ValueError, match="backbone resnet18 and 1 levels"):
        train(_fast(scenes, tmp_path / "arch", size=(64, 32), levels=2, resume=True, epochs=2))


def test_an_absurd_level_count_is_refused_before_anything_is_sized_by_it(tmp_path) -> None:
    cfg = TrainConfig(data=str(tmp_path), levels=2 ** 40, out=str(tmp_path / "r"), device="cpu")
    with pytest.raises(ValueError, match="levels"):
        cfg.resolved_weights()


@pytest.mark.parametrize("seed", [-1, 2 ** 32, 1.5, True])
def test_a_seed_out_of_range_is_refused(tmp_path, seed) -> None:
    with pytest.raises(ValueError, match="seed"):
        train(TrainConfig(data=str(tmp_path), seed=seed, out=str(tmp_path / "r"), device="cpu"))
    assert not (tmp_path / "r").exists()                   # refused before the run folder is made


def test_worker_count_is_bounded(tmp_path) -> None:
    with pytest.raises(ValueError, match="workers"):
        train(TrainConfig(data=str(tmp_path), workers=2 ** 40, out=str(tmp_path / "r"), device="cpu"))


@pytest.mark.slow
def test_gradient_clipping_bounds_every_step(scenes, tmp_path: Path, monkeypatch) -> None:
    norms: list[float] = []
    step = torch.optim.SGD.step

    def recording_step(self, *a, **k):
        grads = [p.grad for g in self.param_groups for p in g["params"] if p.grad is not None]
        norms.append(float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(x) for x in grads]))))
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.SGD, "step", recording_step)
    train(_fast(scenes, tmp_path / "free", size=(64, 32), levels=1, batch_size=8))
    free = list(norms)
    norms.clear()
    limit = 0.5 * min(free)  # below every unclipped step, so each clipped step must be cut
    train(_fast(scenes, tmp_path / "clip", size=(64, 32), levels=1, batch_size=8, grad_clip=limit))
    assert len(norms) == len(free) > 0
    assert max(norms) <= limit * (1 + 1e-4)
    assert min(norms) >= limit * (1 - 1e-3)
    for bad in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="grad_clip must be None or a finite number > 0"):
            train(_fast(scenes, tmp_path / "bad", grad_clip=bad))


@pytest.mark.slow
def test_zoom_is_trained_recorded_and_checked(scenes, tmp_path: Path, capsys) -> None:
    from sneroadseg.model.checkpoint import load_checkpoint

    train(_fast(scenes, tmp_path / "z", size=(64, 32), levels=1, zoom=0.3))
    assert load_checkpoint(tmp_path / "z" / "last.pt")["extra"]["train_config"]["zoom"] == 0.3
    for bad in (-0.1, 1.5, float("nan"), True, "0.2"):
        with pytest.raises(ValueError, match=r"zoom must be a number in \[0, 1\]"):
            train(_fast(scenes, tmp_path / "bad", zoom=bad))
    assert main(["train", "--data", str(scenes["train"]), "--out", str(tmp_path / "c"), "--zoom", "2"]) == 2
    assert "zoom must be a number in [0, 1]" in capsys.readouterr().err


@pytest.mark.slow
def test_missing_normals_choice_is_trained_recorded_and_kept_on_resume(scenes, tmp_path: Path) -> None:
    out = tmp_path / "skip"
    train(_fast(scenes, out, size=(64, 32), levels=1, normal_dropout=0.5, missing_normals="skip"))
    assert model_from_checkpoint(out / "best.pt").missing_normals == "skip"
    with pytest.raises(ValueError, match="missing_normals 'skip', not 'zeros'"):
        train(_fast(scenes, out, size=(64, 32), levels=1, epochs=2, resume=True))
    with pytest.raises(ValueError, match="missing_normals must be one of"):
        train(_fast(scenes, tmp_path / "bad", missing_normals="drop"))
