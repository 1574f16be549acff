"""Prediction engines: onnxruntime equals PyTorch at every level, the ONNX cache, engine choice and errors."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import model_inputs, synth_root
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.model.engine import load_predictor, resolve_engine
from sneroadseg.model.inference import level_probabilities
from sneroadseg.model.winograd import winograd_available

torch.set_num_threads(1)  # spin-waiting threads cost more than they save on a shared machine

SIZE = (128, 64)        # the checkpoint's input size (W, H)
OTHER = (96, 64)        # a second size the ONNX model is exported at


def _model(seed: int = 0, levels: int = 5, normalize: str = "none") -> RoadSegPlus:
    """A random-init model with non-trivial BatchNorm statistics (so folding and export are exercised)."""
    torch.manual_seed(seed)
    m = RoadSegPlus("resnet18", levels=levels, normalize=normalize)
    m.train()
    with torch.no_grad():
        m(torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64) * 2 - 1)
    return m.eval()


def _inputs(size: tuple[int, int], seed: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    w, h = size
    return model_inputs(1, h, w, seed=seed)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("engine")
    model = _model(normalize="imagenet")
    save_checkpoint(base / "ck.pt", model, extra={"input_size": list(SIZE)})
    return {"path": base / "ck.pt", "model": model}


@pytest.mark.parametrize("size", [SIZE, OTHER], ids=lambda s: f"{s[0]}x{s[1]}")
def test_onnxruntime_equals_pytorch_at_every_level(ckpt, size) -> None:
    pytest.importorskip("onnxruntime")
    rgb, nrm = _inputs(size)
    for levels in range(1, 6):
        ort = load_predictor(ckpt["path"], levels=levels, engine="onnxruntime", size=size)
        tch = load_predictor(ckpt["path"], levels=levels, engine="torch", size=size)
        assert (ort.engine, tch.engine, ort.levels, ort.size) == ("onnxruntime", "torch", levels, size)
        want = ckpt["model"].predict(rgb, nrm, levels=levels)       # plain PyTorch eager
        got_ort, got_tch = ort(rgb, nrm), tch(rgb, nrm)
        assert got_ort.shape == want.shape == (1, size[1], size[0])
        assert float((got_ort - want).abs().max()) <= 1e-4, levels
        assert float((got_tch - want).abs().max()) <= 1e-5, levels  # channels_last: same values
        assert ort.onnx_path is not None and ort.onnx_path.name.startswith(f"ck.pt.L{levels}-{size[0]}x{size[1]}-")


@pytest.mark.parametrize("size", [(1248, 384), (640, 192)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_every_engine_equals_pytorch_at_the_benchmark_sizes(ckpt, size) -> None:
    # the sizes bench/roadseg_levels.py times (624 x 192 runs padded to 640 x 192)
    pytest.importorskip("onnxruntime")
    engines = ["onnxruntime", "torch"] + (["winograd"] if winograd_available() else [])
    rgb, nrm = _inputs(size, seed=9)
    with torch.no_grad():  # every level's eager map from one full pass (equal to predict(levels=L))
        wants = level_probabilities(ckpt["model"](rgb, nrm))
    for levels, want in enumerate(wants, start=1):
        for engine in engines:
            p = load_predictor(ckpt["path"], levels=levels, engine=engine, size=size)
            got = p(rgb, nrm)
            assert got.shape == want.shape == (1, size[1], size[0])
            assert float((got - want).abs().max()) <= 1e-4, (engine, levels)


def test_every_engine_takes_float64_and_channels_last_inputs(ckpt) -> None:
    pytest.importorskip("onnxruntime")
    rgb, nrm = _inputs(SIZE, seed=11)
    want = ckpt["model"].predict(rgb, nrm, levels=2)
    for engine in ["onnxruntime", "torch"] + (["winograd"] if winograd_available() else []):
        p = load_predictor(ckpt["path"], levels=2, engine=engine)
        for r, n in ((rgb.double(), nrm.double()), (rgb.contiguous(memory_format=torch.channels_last), nrm)):
            got = p(r, n)
            assert got.dtype == torch.float32 and float((got - want).abs().max()) <= 1e-4, engine


def test_cache_is_reused_and_invalidated_by_a_changed_checkpoint(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    ck = tmp_path / "best.pt"
    rgb, nrm = _inputs(SIZE)
    first = _model(seed=1, levels=2)
    save_checkpoint(ck, first, extra={"input_size": list(SIZE)})
    p1 = load_predictor(ck, levels=2, engine="onnxruntime")
    assert p1.exported and p1.onnx_path.is_file() and p1.onnx_path.parent == tmp_path
    again = load_predictor(ck, levels=2, engine="onnxruntime")
    assert not again.exported and again.onnx_path == p1.onnx_path
    assert "cached in" in again.describe() and "exported to" in p1.describe()
    other_level = load_predictor(ck, levels=1, engine="onnxruntime")
    assert other_level.exported and other_level.onnx_path != p1.onnx_path

    second = _model(seed=2, levels=2)                   # retrained: same name, other weights
    save_checkpoint(ck, second, extra={"input_size": list(SIZE)})
    p2 = load_predictor(ck, levels=2, engine="onnxruntime")
    assert p2.exported and p2.onnx_path != p1.onnx_path
    assert not p1.onnx_path.exists()                    # the stale model is gone
    assert other_level.onnx_path.exists()               # other settings are kept
    want_new, want_old = second.predict(rgb, nrm), first.predict(rgb, nrm)
    assert float((want_new - want_old).abs().max()) > 1e-2  # the two checkpoints differ visibly
    assert float((p2(rgb, nrm) - want_new).abs().max()) <= 1e-4


def test_damaged_cache_file_is_exported_again(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    ck = tmp_path / "ck.pt"
    model = _model(seed=3, levels=1)
    save_checkpoint(ck, model, extra={"input_size": list(SIZE)})
    p = load_predictor(ck, levels=1, engine="onnxruntime")
    p.onnx_path.write_bytes(p.onnx_path.read_bytes()[:1000])  # truncated
    q = load_predictor(ck, levels=1, engine="onnxruntime")
    assert q.exported and q.onnx_path == p.onnx_path
    rgb, nrm = _inputs(SIZE)
    assert float((q(rgb, nrm) - model.predict(rgb, nrm)).abs().max()) <= 1e-4


def test_unwritable_checkpoint_folder_exports_for_the_run(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip("onnxruntime")
    import sneroadseg.io

    ck = tmp_path / "ck.pt"
    model = _model(seed=4, levels=1)
    save_checkpoint(ck, model, extra={"input_size": list(SIZE)})

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(sneroadseg.io, "atomic_path", refuse)
    with pytest.warns(UserWarning, match="cannot cache the ONNX model"):
        p = load_predictor(ck, levels=1, engine="onnxruntime")
    assert p.onnx_path is None and "not writable" in p.describe()
    assert not list(tmp_path.glob("*.onnx"))
    rgb, nrm = _inputs(SIZE)
    assert float((p(rgb, nrm) - model.predict(rgb, nrm)).abs().max()) <= 1e-4


def test_engine_choice(monkeypatch) -> None:
    pytest.importorskip("onnxruntime")
    from sneroadseg.model import winograd

    assert resolve_engine("auto", "cpu", num_threads=2) == "onnxruntime"
    one = "winograd" if winograd.winograd_available() else "onnxruntime"
    assert resolve_engine("auto", "cpu", num_threads=1) == one
    monkeypatch.setattr(winograd, "winograd_available", lambda: False)  # no NNPACK (no AVX2)
    assert resolve_engine("auto", "cpu", num_threads=1) == "onnxruntime"
    with pytest.raises(ValueError, match="needs PyTorch's NNPACK"):
        resolve_engine("winograd", "cpu")
    assert resolve_engine("auto", "cuda") == "torch"
    assert resolve_engine("torch", "cpu") == "torch"
    with pytest.raises(ValueError, match="runs on the CPU"):
        resolve_engine("onnxruntime", "cuda")
    with pytest.raises(ValueError, match="runs on the CPU"):
        resolve_engine("winograd", "cuda")
    with pytest.raises(ValueError, match="engine must be one of auto, torch, onnxruntime, winograd"):
        resolve_engine("tensorrt", "cpu")
    monkeypatch.setitem(sys.modules, "onnxruntime", None)   # import onnxruntime now fails
    assert resolve_engine("auto", "cpu", num_threads=2) == "torch"
    with pytest.raises(ValueError, match="needs the onnxruntime package"):
        resolve_engine("onnxruntime", "cpu")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scenes") / "data"
    synth_root(root, 2, 7, (130, 70))
    return root


@pytest.fixture
def one_thread():
    """torch on one thread for the test (other modules may have changed it), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_predict_cli_reports_the_engine_and_caches(scenes, tmp_path: Path, capsys, one_thread) -> None:
    pytest.importorskip("onnxruntime")
    from sneroadseg.kitti import read_confidence

    ck = tmp_path / "model" / "best.pt"
    save_checkpoint(ck, _model(seed=6, levels=3), extra={"input_size": list(SIZE)})
    base = ["predict", "--checkpoint", str(ck), "--data", str(scenes), "--levels", "2", "--quiet", "--no-overlays"]
    assert main(base + ["--out", str(tmp_path / "a"), "--engine", "onnxruntime"]) == 0
    out = capsys.readouterr().out
    assert "engine: onnxruntime (ONNX model exported to" in out
    (cached,) = ck.parent.glob("*.onnx")                    # beside the checkpoint, named in the output
    assert f"exported to {cached})" in out and cached.name.startswith("best.pt.L2-128x64-")
    assert main(base + ["--out", str(tmp_path / "b"), "--engine", "onnxruntime"]) == 0
    assert "engine: onnxruntime (ONNX model cached in" in capsys.readouterr().out
    assert main(base + ["--out", str(tmp_path / "c"), "--engine", "torch"]) == 0
    assert "engine: torch" in capsys.readouterr().out
    assert main(base + ["--out", str(tmp_path / "d")]) == 0  # auto, on this module's one thread
    auto = "winograd" if winograd_available() else "onnxruntime"
    assert f"engine: {auto}" in capsys.readouterr().out
    # the same maps up to one 8-bit step (probabilities agree to 1e-4)
    for a in sorted((tmp_path / "a").glob("*.png")):
        ma = read_confidence(a)
        for other in "cd":
            mo = read_confidence(tmp_path / other / a.name)
            assert np.abs(ma.astype(int) - mo.astype(int)).max() <= 1
    assert len(list((tmp_path / "a").glob("*.png"))) == 2


def test_predict_cli_without_onnxruntime(scenes, tmp_path: Path, capsys, monkeypatch, one_thread) -> None:
    ck = tmp_path / "ck.pt"
    save_checkpoint(ck, _model(seed=7, levels=1), extra={"input_size": list(SIZE)})
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    base = ["predict", "--checkpoint", str(ck), "--data", str(scenes), "--quiet", "--no-overlays", "--levels", "1"]
    assert main(base + ["--out", str(tmp_path / "x"), "--engine", "onnxruntime"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs the onnxruntime package" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists() or not list((tmp_path / "x").glob("*.png"))
    assert main(base + ["--out", str(tmp_path / "y")]) == 0        # auto: winograd on one thread, else torch
    assert f"engine: {'winograd' if winograd_available() else 'torch'}" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.onnx"))
