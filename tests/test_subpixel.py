"""The heads' sub-pixel form equals upsample-then-convolve, border lines included."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from sneroadseg.model import RoadSegPlus
from sneroadseg.model.decoder import Head
from sneroadseg.model.export import ProbabilityModel
from sneroadseg.model.inference import road_softmax
from sneroadseg.model.subpixel import BLEND, SubpixelHead, phase_kernels, subpixel_heads, subpixel_probability


def _head(channels: int, seed: int) -> Head:
    g = torch.Generator().manual_seed(seed)
    head = Head(channels).eval()
    with torch.no_grad():
        head.conv.weight.copy_(torch.randn(head.conv.weight.shape, generator=g))
        head.conv.bias.copy_(torch.randn(2, generator=g))
    return head


@pytest.mark.parametrize("shape", [(1, 1, 2, 2), (2, 3, 2, 5), (1, 8, 7, 3), (2, 16, 12, 20), (1, 64, 24, 78)])
def test_logit_difference_equals_the_original_head_everywhere(shape) -> None:
    head = _head(shape[1], seed=sum(shape))
    x = torch.randn(*shape, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y = head(x)
        want = (y[:, 1] - y[:, 0]).double()
        got = SubpixelHead(head)(x).double()
    assert got.shape == want.shape == (shape[0], 2 * shape[2], 2 * shape[3])
    scale = float(want.abs().max())
    assert float((got - want).abs().max()) <= 1e-5 * scale
    # the border lines are where the phase form alone would be wrong: check them on their own
    for k in (0, 1, -2, -1):
        for line in (got[:, k] - want[:, k], got[..., k] - want[..., k]):
            assert float(line.abs().max()) <= 1e-5 * scale


def test_sigmoid_of_the_difference_is_the_road_softmax() -> None:
    head = _head(8, seed=3)
    x = torch.randn(2, 8, 6, 10, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert torch.allclose(torch.sigmoid(SubpixelHead(head)(x)), road_softmax(head(x)), atol=1e-6, rtol=0)


def test_exact_values_on_a_constant_map() -> None:
    # F = 1 everywhere upsamples to 1 everywhere; the 3 x 3 sum then sees 9 taps inside, 6 on an edge,
    # 4 in a corner (zero padding). Kernel difference = 1 per tap and bias difference 0.5.
    head = Head(1).eval()
    with torch.no_grad():
        head.conv.weight.zero_()
        head.conv.weight[1] = 1.0
        head.conv.bias.copy_(torch.tensor([0.0, 0.5]))
    with torch.no_grad():
        got = SubpixelHead(head)(torch.ones(1, 1, 3, 4))[0]
    assert got.shape == (6, 8)
    assert float(got[2, 3]) == pytest.approx(9.5, abs=1e-6)
    assert float(got[0, 3]) == pytest.approx(6.5, abs=1e-6)
    assert float(got[3, -1]) == pytest.approx(6.5, abs=1e-6)
    assert float(got[0, 0]) == pytest.approx(4.5, abs=1e-6)
    assert float(got[-1, -1]) == pytest.approx(4.5, abs=1e-6)


def test_blend_rows_are_bilinear_weights() -> None:
    # every up-sampled row is a convex blend of two neighbouring low-resolution rows
    assert torch.allclose(BLEND.sum(dim=2), torch.ones(2, 3, dtype=torch.float64))
    # phase a, tap t reads up-sampled row 2i + a + t - 1: the same row for (a=0, t=1) and (a=1, t=0)
    assert torch.equal(BLEND[0, 1], BLEND[1, 0]) and torch.equal(BLEND[0, 2], BLEND[1, 1])


def test_phase_kernels_reproduce_upsample_then_convolve_inside() -> None:
    g = torch.Generator().manual_seed(4)
    w = torch.randn(3, 5, 3, 3, generator=g, dtype=torch.float64)
    x = torch.randn(1, 5, 6, 7, generator=g, dtype=torch.float64)
    want = F.conv2d(F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False), w, padding=1)
    got = F.pixel_shuffle(F.conv2d(x, phase_kernels(w), padding=1), 2)
    assert torch.allclose(got[..., 2:-2, 2:-2], want[..., 2:-2, 2:-2], atol=1e-12)
    for k in (0, 1, -2, -1):  # hence the border strips
        assert not torch.allclose(got[..., k, :], want[..., k, :], atol=1e-6)


def test_bad_heads_and_kernels_are_refused() -> None:
    with pytest.raises(ValueError, match="O x C x 3 x 3"):
        phase_kernels(torch.zeros(2, 4, 5, 5))
    with pytest.raises(ValueError, match="two-class"):
        SubpixelHead(Head(4, num_classes=3))


@pytest.mark.parametrize("levels", [1, 2, 3, 5])
def test_inference_form_equals_predict(levels: int) -> None:
    torch.manual_seed(levels)
    model = RoadSegPlus("resnet18", levels=5).eval()
    for m in model.modules():  # trained-looking BN statistics so folding is not the identity
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    g = torch.Generator().manual_seed(0)
    rgb, nrm = torch.rand(2, 3, 64, 96, generator=g), torch.rand(2, 3, 64, 96, generator=g) * 2 - 1
    want = model.predict(rgb, nrm, levels=levels)
    with torch.no_grad():
        got = ProbabilityModel(model, levels)(rgb, nrm)
        unfolded = ProbabilityModel(model, levels, fold=False)(rgb, nrm)
    assert got.shape == want.shape == (2, 64, 96)
    assert float((got - want).abs().max()) <= 1e-5
    assert float((unfolded - want).abs().max()) <= 1e-5


def test_subpixel_probability_is_the_mean_over_heads() -> None:
    heads = [_head(4, seed=s) for s in range(3)]
    feats = [torch.randn(1, 4, 5, 6, generator=torch.Generator().manual_seed(s)) for s in range(3)]
    with torch.no_grad():
        want = sum(road_softmax(h(f)) for h, f in zip(heads, feats)) / 3
        got = subpixel_probability(subpixel_heads(heads), feats)
    assert torch.allclose(got, want, atol=1e-6, rtol=0)
