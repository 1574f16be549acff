"""Every checkpoint and cache is verified before use; loading is bounded whatever a file holds.

Each test drives one failure a hostile user found: it failed before the fix.
"""
from __future__ import annotations

import os
import signal
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.reliability import make_dataset
from sneroadseg.cli import main

SIZE = (64, 32)  # W x H of the fixture checkpoint


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three 64 x 32 frames with ground truth and calib."""
    return make_dataset(tmp_path_factory.mktemp("relc") / "data", 3)


def _save(path: Path, seed: int = 0, levels: int = 1) -> Path:
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint

    torch.manual_seed(seed)
    save_checkpoint(path, RoadSegPlus("resnet18", levels=levels), extra={"input_size": list(SIZE)})
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return _save(tmp_path_factory.mktemp("ckc") / "best.pt")


def _one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def _copy(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes())
    return dst


def _resave(ckpt: dict, path: Path, rehash: bool = True) -> Path:
    """Write a crafted checkpoint dict, its stored hash recomputed (a careful forger) or kept."""
    from sneroadseg.model.checkpoint import HASH_KEY, content_hash

    if rehash:
        ckpt[HASH_KEY] = content_hash(ckpt)
    torch.save(ckpt, path)
    return path


@contextmanager
def _deadline(seconds: float):
    """Fail (rather than hang) when the block runs longer than ``seconds``."""
    def expired(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert time.perf_counter() - t0 < seconds


# --------------------------------------------------------------------------- checkpoints


def _zero_tensor_blocks(path: Path, blocks: int = 6, size: int = 4096) -> None:
    """Zero ``blocks`` blocks of ``size`` bytes of tensor data in place (the zip and the pickle stay valid)."""
    with zipfile.ZipFile(path) as z:
        entries = sorted((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: -i.file_size)
    with open(path, "r+b") as fh:
        done = 0
        for info in entries:
            fh.seek(info.header_offset + 26)
            n, m = np.frombuffer(fh.read(4), "<u2")
            start = info.header_offset + 30 + int(n) + int(m)
            for off in range(0, info.file_size - size + 1, size):
                fh.seek(start + off)
                fh.write(b"\0" * size)
                done += 1
                if done == blocks:
                    return


def test_predict_refuses_a_corrupted_checkpoint(checkpoint, data, tmp_path, capsys):
    from sneroadseg.model.engine import load_predictor

    bad = _copy(checkpoint, tmp_path / "bad.pt")
    _zero_tensor_blocks(bad)
    torch.load(bad, weights_only=True)                  # still unpickles: only the hash can tell
    for engine in ("torch", "onnxruntime"):
        rc = main(["predict", "--checkpoint", str(bad), "--data", str(data), "--levels", "1", "--engine", engine,
                   "--out", str(tmp_path / "p"), "--quiet"])
        _one_line_error(capsys, rc, str(bad), "hash")
    with pytest.raises(ValueError, match="hash"):
        load_predictor(bad, levels=1, engine="torch")
    assert not list(tmp_path.glob("bad.pt.*.onnx"))     # nothing was exported from it


def test_predict_never_relays_torch_advice(checkpoint, data, tmp_path, capsys):
    from sneroadseg.model.engine import load_predictor

    legacy = tmp_path / "legacy.pt"
    torch.save(torch.nn.Linear(2, 2), legacy)           # a whole pickled module
    rc = main(["predict", "--checkpoint", str(legacy), "--data", str(data), "--levels", "1", "--engine", "torch",
               "--out", str(tmp_path / "p"), "--quiet"])
    err = _one_line_error(capsys, rc, str(legacy), "could run code")
    assert "weights_only" not in err, err
    with pytest.raises(ValueError, match="could run code") as info:
        load_predictor(legacy, engine="torch")
    assert "weights_only" not in str(info.value)


def _dag(depth: int = 40):
    node: object = 0
    for _ in range(depth):
        node = [node, node]                             # pickled once per level: 2**depth paths
    return node


def test_hash_walk_of_a_crafted_checkpoint_is_bounded(checkpoint, data, tmp_path, capsys):
    from sneroadseg.model.checkpoint import load_checkpoint

    ckpt = torch.load(checkpoint, weights_only=True)
    ckpt["extra"]["x"] = _dag()
    crafted = _resave(ckpt, tmp_path / "dag.pt", rehash=False)   # the stored hash kept
    assert crafted.stat().st_size < checkpoint.stat().st_size + 4096
    with _deadline(5):
        with pytest.raises(ValueError, match="crafted"):
            load_checkpoint(crafted)
    for argv in (["predict", "--checkpoint", str(crafted), "--data", str(data), "--levels", "1",
                  "--engine", "torch", "--out", str(tmp_path / "p"), "--quiet"],
                 ["predict", "--checkpoint", str(crafted), "--data", str(data), "--levels", "1",
                  "--engine", "torch", "--normals", "sne_plus", "--out", str(tmp_path / "p"), "--quiet"],
                 ["export", "--checkpoint", str(crafted), "--torchscript", str(tmp_path / "m.pt")]):
        with _deadline(5):
            rc = main(argv)
        _one_line_error(capsys, rc, str(crafted), "crafted")
    run = tmp_path / "run"
    _copy(crafted, run / "last.pt")
    with _deadline(5):
        rc = main(["train", "--data", str(data), "--out", str(run), "--resume", "--levels", "1", "--size", "64x32",
                   "--device", "cpu", "--quiet"])
    _one_line_error(capsys, rc, str(run / "last.pt"), "crafted")
    # A container holding itself, and one nested too deep, are refused the same way.
    cyclic: list = []
    cyclic.append(cyclic)
    deep: object = 0
    for _ in range(200):
        deep = [deep]
    for name, value in (("cycle", cyclic), ("deep", deep)):
        ckpt = torch.load(checkpoint, weights_only=True)
        ckpt["extra"]["x"] = value
        torch.save(ckpt, tmp_path / f"{name}.pt")
        with _deadline(5), pytest.raises(ValueError, match="crafted"):
            load_checkpoint(tmp_path / f"{name}.pt")
    # The same data shared by many references counts once per reference.
    ckpt = torch.load(checkpoint, weights_only=True)
    big = "x" * (1 << 20)
    ckpt["extra"]["x"] = [big] * 200
    torch.save(ckpt, tmp_path / "strings.pt")
    with _deadline(5), pytest.raises(ValueError, match="would read"):
        load_checkpoint(tmp_path / "strings.pt")


def test_tensors_larger_than_their_storage_are_refused_before_allocating(checkpoint, tmp_path):
    from sneroadseg.model.checkpoint import load_checkpoint
    from sneroadseg.model.encoders import build_encoder, load_pretrained

    cases = {"stride0": torch.zeros(1).expand(4096, 4096),                    # 64 MB from 4 bytes
             "small": torch.zeros(1).expand(1000),
             "huge": torch.zeros(2).as_strided((1 << 40,), (0,))}             # 4 TB declared
    for name, tensor in cases.items():
        ckpt = torch.load(checkpoint, weights_only=True)
        ckpt["extra"]["x"] = tensor
        path = _resave(ckpt, tmp_path / f"{name}.pt", rehash=False)
        with _deadline(5), pytest.raises(ValueError, match="storage in the file holds"):
            load_checkpoint(path)
    # in the state dict, too, and in pretrained weights (the same loader)
    ckpt = torch.load(checkpoint, weights_only=True)
    key = next(iter(ckpt["state_dict"]))
    ckpt["state_dict"][key] = torch.zeros(1).expand(ckpt["state_dict"][key].shape)
    with pytest.raises(ValueError, match="storage in the file holds"):
        load_checkpoint(_resave(ckpt, tmp_path / "sd.pt"))
    enc = build_encoder("resnet18")
    state = enc.state_dict()
    state["conv1.weight"] = torch.zeros(1).expand(state["conv1.weight"].shape)
    torch.save(state, tmp_path / "r18.pth")
    with pytest.raises(ValueError, match="storage in the file holds"):
        load_pretrained(build_encoder("resnet18"), tmp_path / "r18.pth")
    # views of one storage (each within it) still load
    ckpt = torch.load(checkpoint, weights_only=True)
    base = torch.arange(12.0)
    ckpt["extra"]["views"] = [base[:6], base[6:], base.view(3, 4).t()]
    views = load_checkpoint(_resave(ckpt, tmp_path / "views.pt"))["extra"]["views"]
    assert torch.equal(views[2], torch.arange(12.0).view(3, 4).t())


def test_crafted_config_and_dtypes_give_one_line(checkpoint, data, tmp_path, capsys):
    ckpt = torch.load(checkpoint, weights_only=True)
    crafted = {}
    crafted["list_backbone"] = _resave(dict(ckpt, config=dict(ckpt["config"], backbone=["resnet18"])),
                                       tmp_path / "list_backbone.pt")
    crafted["bool_levels"] = _resave(dict(ckpt, config=dict(ckpt["config"], levels=True)),
                                     tmp_path / "bool_levels.pt")
    int32 = {k: (v.to(torch.int32) if v.is_floating_point() else v) for k, v in ckpt["state_dict"].items()}
    crafted["int32"] = _resave(dict(ckpt, state_dict=int32), tmp_path / "int32.pt")
    needles = {"list_backbone": "backbone", "bool_levels": "levels", "int32": "int32"}
    for name, path in crafted.items():
        for argv in (["predict", "--checkpoint", str(path), "--data", str(data), "--levels", "1",
                      "--engine", "torch", "--out", str(tmp_path / "p"), "--quiet"],
                     ["export", "--checkpoint", str(path), "--torchscript", str(tmp_path / "m.pt")]):
            _one_line_error(capsys, main(argv), str(path), needles[name])
    assert not (tmp_path / "m.pt").exists()


# --------------------------------------------------------------------------- the ONNX cache


def _flip_middle_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10                        # inside the weights: still a loadable model
    path.write_bytes(bytes(data))


def test_onnx_cache_is_verified_and_rebuilt(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    from helpers import model_inputs
    from sneroadseg.model.checkpoint import model_from_checkpoint
    from sneroadseg.model.engine import load_predictor

    ck = _save(tmp_path / "best.pt", seed=5)
    want_model = model_from_checkpoint(ck)
    rgb, nrm = model_inputs(1, SIZE[1], SIZE[0], seed=3)
    want = want_model.predict(rgb, nrm)
    first = load_predictor(ck, levels=1, engine="onnxruntime")
    path = first.onnx_path
    assert first.exported and path.is_file()
    capsys.readouterr()

    _flip_middle_byte(path)
    again = load_predictor(ck, levels=1, engine="onnxruntime")
    err = capsys.readouterr().err
    assert again.exported and again.onnx_path == path, err
    assert len(err.strip().splitlines()) == 1 and "does not match its hash" in err and str(path) in err, err
    assert float((again(rgb, nrm) - want).abs().max()) <= 1e-4

    # another checkpoint's model copied over the cache file
    other = load_predictor(_save(tmp_path / "other.pt", seed=6), levels=1, engine="onnxruntime")
    path.write_bytes(other.onnx_path.read_bytes())
    capsys.readouterr()
    third = load_predictor(ck, levels=1, engine="onnxruntime")
    err = capsys.readouterr().err
    assert third.exported and "does not match its hash" in err, err
    assert float((third(rgb, nrm) - want).abs().max()) <= 1e-4
    # a verified file is served as it is, without a word
    fourth = load_predictor(ck, levels=1, engine="onnxruntime")
    assert not fourth.exported and fourth.onnx_path == path and capsys.readouterr().err == ""


def test_onnx_cache_clean_up_keeps_user_files(checkpoint, data, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    ck = _copy(checkpoint, tmp_path / "run" / "best.pt")
    user = [ck.parent / n for n in ("best.pt.L1-64x32-my_export_for_deploy.onnx", "best.pt.L1-64x32-0123.onnx",
                                    ".best.pt.L1-64x32-mine.onnx.sneroadseg-tmp.abcd1234.onnx")]
    for p in user:
        p.write_bytes(b"user data")
    stale_tmp = ck.parent / f".best.pt.L1-64x32-{'a' * 20}-{'b' * 16}.onnx.sneroadseg-tmp.k2j4h5g6.onnx"
    stale_tmp.write_bytes(b"partial")
    argv = ["predict", "--checkpoint", str(ck), "--data", str(data), "--levels", "1", "--engine", "onnxruntime",
            "--out", str(tmp_path / "p"), "--quiet"]
    assert main(argv) == 0, capsys.readouterr().err
    _save(ck, seed=7)                                   # retrained: the next run removes its old model
    assert main(argv) == 0, capsys.readouterr().err
    assert all(p.read_bytes() == b"user data" for p in user)
    assert not stale_tmp.exists()
    assert len([p for p in ck.parent.glob("best.pt.L1-*.onnx") if p not in user]) == 1


def test_onnxruntime_engine_does_not_need_tmpdir(checkpoint, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    import tempfile

    from sneroadseg.model.engine import load_predictor

    ck = _copy(checkpoint, tmp_path / "ck" / "best.pt")
    missing = tmp_path / "no-such-tmp"
    monkeypatch.setenv("TMPDIR", str(missing))
    monkeypatch.setattr(tempfile, "tempdir", str(missing))   # what gettempdir() answers, as a full TMPDIR would fail
    p = load_predictor(ck, levels=1, engine="onnxruntime")
    assert p.exported and p.onnx_path.is_file() and not missing.exists()


def test_onnx_engine_and_exported_graph_refuse_wrong_sizes(checkpoint, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from sneroadseg.model.checkpoint import model_from_checkpoint
    from sneroadseg.model.engine import OnnxRuntimeRunner, onnx_bytes

    model = onnx_bytes(model_from_checkpoint(checkpoint), 1, SIZE)
    runner = OnnxRuntimeRunner(model)
    assert tuple(runner(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)).shape) == (1, 32, 64)
    assert tuple(runner(torch.rand(2, 3, 64, 32), torch.rand(2, 3, 64, 32)).shape) == (2, 64, 32)
    for rgb, nrm, match in ((torch.rand(1, 3, 64, 127), torch.rand(1, 3, 64, 127), "multiple of 32"),
                            (torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 96), "differ"),
                            (torch.rand(1, 4, 64, 128), torch.rand(1, 3, 64, 128), "rgb must be"),
                            (torch.rand(3, 64, 128), torch.rand(3, 64, 128), "rgb must be")):
        with pytest.raises(ValueError, match=match):
            runner(rgb, nrm)
    # the file itself, run by onnxruntime directly: an error rather than a 64 x 128 map
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, 64, 127), dtype=np.float32)
    with pytest.raises(Exception, match="Reshape"):
        sess.run(["prob"], {"rgb": x, "normals": x})


# --------------------------------------------------------------------------- export leftovers and errors


def test_export_removes_its_own_stale_temp_files(checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    stale = [out / ".m.pt.sneroadseg-tmp.abcd1234.pt"]
    keep = [out / ".m.pt.sneroadseg-tmp.notes", out / ".other.pt.sneroadseg-tmp.abcd1234.pt",
            out / "m.pt.sneroadseg-tmp.abcd1234.pt", out / ".m.pt.sneroadseg-tmp.abcd1234.pt.bak"]
    formats = [("--torchscript", "m.pt")]
    try:
        import onnx  # noqa: F401
        formats.append(("--onnx", "m.onnx"))
        stale.append(out / ".m.onnx.sneroadseg-tmp.q1w2e3r4.onnx")
    except ImportError:
        pass
    for p in stale + keep:
        p.write_bytes(b"partial")
    for flag, name in formats:
        rc = main(["export", "--checkpoint", str(checkpoint), flag, str(out / name), "--no-check"])
        assert rc == 0, capsys.readouterr().err
    assert not any(p.exists() for p in stale)
    assert all(p.read_bytes() == b"partial" for p in keep)


def test_export_opset_and_out_of_memory_errors(checkpoint, tmp_path, capsys, monkeypatch):
    pytest.importorskip("onnx")
    for opset in ("99999999999", "-1", "0", "8"):
        rc = main(["export", "--checkpoint", str(checkpoint), "--onnx", str(tmp_path / "m.onnx"), "--opset", opset])
        _one_line_error(capsys, rc, "--opset", opset)
    from sneroadseg.model.export import ONNX_OPSETS, check_opset

    assert check_opset(ONNX_OPSETS[0]) == ONNX_OPSETS[0]
    with pytest.raises(ValueError, match="opset"):
        check_opset(True)

    def no_memory(*args, **kwargs):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] data. DefaultCPUAllocator: not enough memory: "
                           "you tried to allocate 68719476736 bytes.")

    monkeypatch.setattr(torch.onnx, "export", no_memory)
    monkeypatch.setattr(torch.jit, "trace", no_memory)
    for flag, name in (("--onnx", "m.onnx"), ("--torchscript", "m.pt")):
        rc = main(["export", "--checkpoint", str(checkpoint), flag, str(tmp_path / name)])
        _one_line_error(capsys, rc, str(tmp_path / name), "out of memory", "--size")
        assert not (tmp_path / name).exists()


# --------------------------------------------------------------------------- the normals cache


def test_normals_cache_entries_are_verified(data, tmp_path, capsys):
    from sneroadseg.kitti.dataset import KittiRoad
    from sneroadseg.workflows.data import frame_normals, load_frame

    frame = KittiRoad(data, "training").frames[0]
    cache = tmp_path / "cache"
    sample = load_frame(frame, cache_dir=cache)
    (entry,) = cache.glob(f"{frame.name}.*.npy")
    want = np.load(entry)
    assert np.array_equal(want, sample.normals)
    capsys.readouterr()
    raw = bytearray(entry.read_bytes())
    for i in range(len(raw) - 64, len(raw) - 4, 7):     # flip exponent bits of a few normals
        raw[i] ^= 0x7F
    entry.write_bytes(bytes(raw))
    killed = cache / f".{entry.name}.sneroadseg-tmp.abcd1234.tmp"   # a killed writer's temporary file
    killed.write_bytes(b"partial")
    got = frame_normals(frame, sample.depth, sample.K, cache)
    err = capsys.readouterr().err
    assert np.array_equal(got, want), err
    assert len(err.strip().splitlines()) == 1 and "do not match their hash" in err and str(entry) in err, err
    assert np.array_equal(np.load(entry), want)         # rebuilt under the same name
    assert not killed.exists()
    # a verified entry is served without a word, a foreign file of another name is left alone
    user = cache / f"{frame.name}.notes.npy"
    np.save(user, np.zeros(3))
    assert np.array_equal(frame_normals(frame, sample.depth, sample.K, cache), want)
    assert capsys.readouterr().err == "" and user.exists()
    # another frame's entry copied over this one is caught too
    other = KittiRoad(data, "training").frames[1]
    load_frame(other, cache_dir=cache)
    (other_entry,) = cache.glob(f"{other.name}.*.npy")
    if np.load(other_entry).shape == want.shape:
        entry.write_bytes(other_entry.read_bytes())
        assert np.array_equal(frame_normals(frame, sample.depth, sample.K, cache), want)
        assert "do not match their hash" in capsys.readouterr().err
    assert os.listdir(cache)
