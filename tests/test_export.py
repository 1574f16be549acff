"""ONNX / TorchScript export of a pruned RoadSeg+, checked against PyTorch; the export CLI."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import model_inputs

torch = pytest.importorskip("torch")

from sneroadseg.cli import main  # noqa: E402
from sneroadseg.model import RoadSegPlus  # noqa: E402
from sneroadseg.model.checkpoint import save_checkpoint  # noqa: E402
from sneroadseg.model.export import export_onnx, export_torchscript  # noqa: E402

torch.set_num_threads(1)  # 2 spin-waiting threads cost more than they save on a shared machine


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = RoadSegPlus("resnet18", levels=3, normalize="imagenet")
    m.train()
    with torch.no_grad():  # non-trivial BN statistics
        m(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32) * 2 - 1)
    return m.eval()


def _inputs(h, w, seed=3):
    return model_inputs(2, h, w, seed=seed)


def test_onnx_matches_pytorch(model, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    path = tmp_path / "m.onnx"
    err = export_onnx(model, path, levels=2, size=(32, 32))
    assert err is not None and err <= 1e-4
    assert not model.training  # exporting leaves the caller's model as it was
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["rgb", "normals"]
    # dynamic batch and size: another multiple of 32, batch 2
    rgb, nrm = _inputs(64, 96)
    (got,) = sess.run(["prob"], {"rgb": rgb.numpy(), "normals": nrm.numpy()})
    want = model.predict(rgb, nrm, levels=2).numpy()
    assert got.shape == (2, 64, 96)
    assert np.max(np.abs(got - want)) <= 1e-4
    # the level-2 graph holds no level-3 weights
    import onnx
    n_weights = sum(int(np.prod(t.dims)) for t in onnx.load(str(path)).graph.initializer)
    from sneroadseg.model import count_parameters
    assert n_weights < count_parameters(model, levels=3)


def test_onnx_matches_pytorch_for_frames_without_normals(model, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    state = {k: v.clone() for k, v in model.state_dict().items()}
    skip = RoadSegPlus.from_state_dict({**model.config, "missing_normals": "skip"}, state).eval()
    path = tmp_path / "skip.onnx"
    assert export_onnx(skip, path, levels=2, size=(32, 32)) <= 1e-4
    rgb, nrm = _inputs(64, 96)
    nrm[1] = 0  # the second frame has no depth
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (got,) = sess.run(["prob"], {"rgb": rgb.numpy(), "normals": nrm.numpy()})
    want = skip.predict(rgb, nrm, levels=2).numpy()
    assert np.max(np.abs(got - want)) <= 1e-4
    # and it differs from the paper's network exactly on the frame without normals
    zeros = model.predict(rgb, nrm, levels=2).numpy()
    assert np.max(np.abs(got[0] - zeros[0])) <= 1e-4 < np.max(np.abs(got[1] - zeros[1]))


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
def test_torchscript_matches_pytorch(model, tmp_path):
    path = tmp_path / "m.pt"
    assert export_torchscript(model, path, levels=1, size=(32, 32)) <= 1e-5
    loaded = torch.jit.load(str(path))
    rgb, nrm = _inputs(32, 96)
    torch.testing.assert_close(loaded(rgb, nrm), model.predict(rgb, nrm, levels=1))


def test_export_cli(model, tmp_path, capsys):
    ck = tmp_path / "best.pt"
    save_checkpoint(ck, model, extra={"input_size": [64, 32]})  # W x H
    onnx_path, ts_path = tmp_path / "out" / "r.onnx", tmp_path / "out" / "r.pt"
    rc = main(["export", "--checkpoint", str(ck), "--levels", "1", "--onnx", str(onnx_path),
               "--torchscript", str(ts_path)])
    assert rc == 0 and onnx_path.is_file() and ts_path.is_file()
    out = capsys.readouterr().out
    assert "level 1, 64x32 example" in out and "max |onnxruntime - PyTorch|" in out


@pytest.mark.parametrize("args,match", [
    (["--levels", "4", "--onnx", "x.onnx"], "--levels must be in 1..3"),
    (["--levels", "0", "--onnx", "x.onnx"], "--levels must be in 1..3"),
    (["--levels", "2"], "nothing to do"),
    (["--levels", "2", "--onnx", "x.onnx", "--size", "100x64"], "nearest valid size is 96 x 64"),
])
def test_export_cli_errors(model, tmp_path, capsys, args, match):
    ck = tmp_path / "best.pt"
    save_checkpoint(ck, model)
    assert main(["export", "--checkpoint", str(ck), *args]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_export_cli_missing_checkpoint(tmp_path, capsys):
    assert main(["export", "--checkpoint", str(tmp_path / "no.pt"), "--onnx", str(tmp_path / "x.onnx")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
