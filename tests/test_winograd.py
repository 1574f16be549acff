"""The winograd engine: NNPACK's 3 x 3 convolutions equal PyTorch's, at every level, for any thread count."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from helpers import model_inputs
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.model.engine import load_predictor
from sneroadseg.model.export import ProbabilityModel
from sneroadseg.model.winograd import SliceMaxPool2d, WinogradConv2d, to_winograd, winograd_available

pytestmark = pytest.mark.skipif(not winograd_available(),
                                reason="PyTorch's NNPACK does not run on this CPU (needs AVX2 or NEON)")

REPO = Path(__file__).resolve().parents[1]


def _model(levels: int = 5, seed: int = 0) -> RoadSegPlus:
    torch.manual_seed(seed)
    m = RoadSegPlus("resnet18", levels=levels).train()
    with torch.no_grad():  # BN statistics of real activations, so folding is exercised
        m(torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64) * 2 - 1)
    return m.eval()


@pytest.mark.parametrize("c_in,c_out,h,w,padding,bias", [(3, 8, 5, 7, 1, True), (64, 64, 24, 78, 1, False),
                                                         (16, 4, 9, 9, 0, True), (5, 2, 40, 3, 1, True)])
def test_winograd_conv_equals_pytorch(c_in, c_out, h, w, padding, bias) -> None:
    torch.manual_seed(c_in + c_out)
    conv = nn.Conv2d(c_in, c_out, 3, padding=padding, bias=bias).eval()
    x = torch.randn(2, c_in, h, w)
    with torch.no_grad():
        want, got = conv(x), WinogradConv2d(conv)(x)
    assert got.shape == want.shape
    assert float((got - want).abs().max()) <= 1e-5 * float(want.abs().max())


def test_winograd_conv_refuses_other_convolutions() -> None:
    for conv in (nn.Conv2d(4, 4, 3, stride=2, padding=1), nn.Conv2d(4, 4, 1), nn.Conv2d(4, 4, 3, groups=2, padding=1),
                 nn.Conv2d(4, 4, 3, padding=1, padding_mode="reflect")):
        with pytest.raises(ValueError, match="3 x 3, stride-1"):
            WinogradConv2d(conv)


@pytest.mark.parametrize("h,w", [(8, 8), (7, 12), (1, 5), (33, 2)])
def test_slice_max_pool_is_the_same_values(h: int, w: int) -> None:
    x = torch.randn(2, 3, h, w, generator=torch.Generator().manual_seed(h * w)) - 5  # all negative: padding must be -inf
    assert torch.equal(SliceMaxPool2d()(x), F.max_pool2d(x, 3, 2, 1))


@pytest.mark.parametrize("size", [(96, 64), (160, 96)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_winograd_equals_pytorch_at_every_level(size) -> None:
    model = _model()
    w, h = size
    rgb, nrm = model_inputs(1, h, w, seed=3)
    for levels in range(1, 6):
        fast = to_winograd(ProbabilityModel(model, levels))
        assert not any(type(m) is nn.Conv2d and m.kernel_size == (3, 3) and m.stride == (1, 1)
                       for m in fast.modules())  # every 3 x 3 stride-1 convolution was swapped
        with torch.no_grad():
            got = fast(rgb, nrm)
        want = model.predict(rgb, nrm, levels=levels)
        assert got.shape == want.shape == (1, h, w)
        assert float((got - want).abs().max()) <= 1e-4, levels


def test_predictor_with_the_winograd_engine(tmp_path: Path) -> None:
    model = _model(levels=3)
    save_checkpoint(tmp_path / "ck.pt", model, extra={"input_size": [96, 64]})
    p = load_predictor(tmp_path / "ck.pt", engine="winograd")
    assert p.engine == "winograd" and "NNPACK" in p.describe()
    rgb, nrm = model_inputs(1, 64, 96, seed=4)
    assert float((p(rgb, nrm) - model.predict(rgb, nrm)).abs().max()) <= 1e-4
    assert not list(tmp_path.glob("*.onnx"))  # nothing exported or cached
    with pytest.raises(ValueError, match="multiple of 32"):
        p(torch.rand(1, 3, 60, 96), torch.rand(1, 3, 60, 96))


_BITS = """
import sys, torch
torch.set_num_threads(int(sys.argv[1]))
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.export import ProbabilityModel
from sneroadseg.model.winograd import to_winograd
torch.manual_seed(0)
m = RoadSegPlus("resnet18", levels=3).eval()
g = torch.Generator().manual_seed(1)
rgb, nrm = torch.rand(1, 3, 96, 224, generator=g), torch.rand(1, 3, 96, 224, generator=g) * 2 - 1
with torch.no_grad():
    p = to_winograd(ProbabilityModel(m))(rgb, nrm)
sys.stdout.write(p.numpy().tobytes().hex())
"""


def test_same_bits_for_one_and_two_threads() -> None:
    # NNPACK sizes its thread pool once per process: each thread count runs in its own.
    env = {**os.environ, "PYTHONPATH": str(REPO / "python")}
    outs = [subprocess.run([sys.executable, "-c", _BITS, str(t)], capture_output=True, text=True, env=env,
                           check=True, timeout=300).stdout for t in (1, 2)]
    assert len(outs[0]) == 2 * 4 * 96 * 224 and outs[0] == outs[1]
