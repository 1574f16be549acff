"""Checkpoints: round trip, config, weights_only loading, atomic writes, clear mismatch errors."""
from __future__ import annotations

import pytest

from helpers import model_inputs

torch = pytest.importorskip("torch")

from sneroadseg.model import RoadSegPlus  # noqa: E402
from sneroadseg.model.checkpoint import (  # noqa: E402
    load_checkpoint,
    load_weights,
    model_from_checkpoint,
    save_checkpoint,
)

torch.set_num_threads(1)  # 2 spin-waiting threads cost more than they save on a shared machine


def _inputs(seed=0):
    return model_inputs(2, 32, 32, seed=seed)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 4-level model after one SGD step, saved with optimizer and scheduler state."""
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=4, normalize="imagenet")
    opt = torch.optim.SGD(model.parameters(), lr=1e-2, momentum=0.9, weight_decay=5e-4)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=25, gamma=0.9)
    rgb, nrm = _inputs()
    label = (rgb[:, 0] > 0.5).long()
    for _ in range(1):
        opt.zero_grad()
        sum(torch.nn.functional.cross_entropy(y, label) for y in model(rgb, nrm)).backward()
        opt.step()
        sched.step()
    path = tmp_path_factory.mktemp("ck") / "best.pt"
    extra = {"input_size": [64, 64], "best_maxf": 0.5, "history": [{"epoch": 1, "maxf": 0.5}],
             "rng": torch.get_rng_state()}
    save_checkpoint(path, model, extra=extra, optimizer=opt, scheduler=sched, epoch=7)
    return model.eval(), opt, path


def test_round_trip_gives_the_same_outputs(trained):
    model, _, path = trained
    loaded = model_from_checkpoint(path)
    assert loaded.config == model.config == {"backbone": "resnet18", "levels": 4, "normal_channels": 3,
                                             "normalize": "imagenet", "missing_normals": "zeros"}
    assert not loaded.training
    rgb, nrm = _inputs(1)
    for L in (1, 4):
        assert torch.equal(loaded.predict(rgb, nrm, L), model.predict(rgb, nrm, L))
    pruned = model_from_checkpoint(path, levels=2)
    assert pruned.levels == 2
    assert torch.equal(pruned.predict(rgb, nrm), model.predict(rgb, nrm, 2))


def test_models_from_one_checkpoint_dict_share_no_weights(trained):
    _, _, path = trained
    ckpt = load_checkpoint(path)
    a, b = model_from_checkpoint(ckpt), model_from_checkpoint(ckpt)
    with torch.no_grad():
        a.heads[0].conv.weight.add_(1.0)
    assert not torch.equal(a.heads[0].conv.weight, b.heads[0].conv.weight)
    assert torch.equal(b.heads[0].conv.weight, ckpt["state_dict"]["heads.0.conv.weight"])


def test_plain_weights_only_load_and_contents(trained):
    model, opt, path = trained
    raw = torch.load(path, weights_only=True)  # no code can run from the file
    assert raw["config"]["backbone"] == "resnet18" and raw["epoch"] == 7
    assert raw["extra"]["input_size"] == [64, 64] and raw["extra"]["history"][0]["maxf"] == 0.5
    ckpt = load_checkpoint(path)
    assert set(ckpt) >= {"config", "state_dict", "extra", "optimizer", "scheduler", "epoch"}
    # optimizer state resumes: momentum buffers equal
    with torch.device("meta"):  # skeleton only: load_weights must fill it
        fresh = RoadSegPlus("resnet18", levels=4, normalize="imagenet")
    fresh = fresh.to_empty(device="cpu")
    load_weights(fresh, ckpt)
    assert torch.equal(fresh.heads[0].conv.weight, model.heads[0].conv.weight)
    opt2 = torch.optim.SGD(fresh.parameters(), lr=1e-2, momentum=0.9, weight_decay=5e-4)
    opt2.load_state_dict(ckpt["optimizer"])
    b1 = opt.state_dict()["state"][0]["momentum_buffer"]
    assert torch.equal(opt2.state_dict()["state"][0]["momentum_buffer"], b1)
    assert ckpt["scheduler"]["last_epoch"] == 1


def test_wrong_architecture_says_what_differs(trained, tmp_path):
    _, _, path = trained
    with pytest.raises(ValueError, match="backbone is 'resnet18', expected 'resnet50'"):
        model_from_checkpoint(path, backbone="resnet50")
    ckpt = load_checkpoint(path)
    ckpt["config"]["backbone"] = "resnet34"
    with pytest.raises(ValueError, match=r"resnet34 .* missing keys: rgb_encoder\.layer1\.2"):
        model_from_checkpoint(ckpt)
    ckpt = load_checkpoint(path)
    ckpt["config"]["levels"] = 5
    with pytest.raises(ValueError, match="missing keys: .*layer4"):
        model_from_checkpoint(ckpt)
    ckpt = load_checkpoint(path)
    ckpt["config"]["normal_channels"] = 1
    with pytest.raises(ValueError, match=r"shape mismatches: normal_encoder\.conv1\.weight: expected \(64, 1, 7, 7\)"):
        model_from_checkpoint(ckpt)
    ckpt = load_checkpoint(path)
    ckpt["state_dict"]["heads.9.conv.weight"] = torch.zeros(1)
    with pytest.raises(ValueError, match="unexpected keys: heads.9"):
        model_from_checkpoint(ckpt)
    with pytest.raises(ValueError, match="levels must be an integer in 1..4"):
        model_from_checkpoint(path, levels=5)
    with pytest.raises(ValueError, match="levels: checkpoint 4 vs model 5"):
        load_weights(RoadSegPlus("resnet18", levels=5, normalize="imagenet"), path)


def test_not_a_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="not a loadable checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="not a sneroadseg RoadSeg"):
        load_checkpoint(other)
    # a pickled object (code on load) is refused by weights_only=True
    evil = tmp_path / "evil.pt"
    torch.save({"format": "sneroadseg.roadseg_plus", "obj": _Opaque()}, evil)
    with pytest.raises(ValueError, match="not a loadable checkpoint"):
        load_checkpoint(evil)


class _Opaque:
    pass


def test_save_is_atomic_and_validates_extra(trained, tmp_path, monkeypatch):
    model, _, _ = trained
    path = tmp_path / "last.pt"
    save_checkpoint(path, model, epoch=1)
    before = path.read_bytes()

    def crash(*a, **k):
        raise KeyboardInterrupt  # killed mid-write

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, model, epoch=2)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]
    with pytest.raises(ValueError, match=r"extra\['fn'\] is a builtin_function"):
        save_checkpoint(path, model, extra={"fn": len})
    with pytest.raises(ValueError, match="must be a RoadSegPlus"):
        save_checkpoint(path, torch.nn.Linear(2, 2))
    # a wrapped model (DataParallel / DDP keep it in .module) saves the inner model
    save_checkpoint(path, torch.nn.DataParallel(model))
    assert load_checkpoint(path)["config"] == model.config


def test_a_folded_model_is_not_saved(trained, tmp_path):
    model, _, _ = trained
    with pytest.raises(ValueError, match="BatchNorm folded"):
        save_checkpoint(tmp_path / "f.pt", model.fold_batchnorm())
    assert not (tmp_path / "f.pt").exists()
