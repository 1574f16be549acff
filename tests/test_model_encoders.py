"""ResNet encoders: torchvision key names, loading torchvision-format weights from a local file."""
from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from sneroadseg.model import ENCODERS, build_encoder, load_pretrained  # noqa: E402

torch.set_num_threads(1)  # 2 spin-waiting threads cost more than they save on a shared machine


def _skeleton(name, **kw):
    """An encoder with uninitialised storage: building deep ones without paying for random init."""
    with torch.device("meta"):
        enc = build_encoder(name, **kw)
    return enc.to_empty(device="cpu")


def _torchvision_format(name):
    """A state dict shaped like torchvision's resnetXX().state_dict(), with the fc classifier.

    Every tensor gets its own constant (its index), so a key loaded into the
    wrong place, or not loaded, shows up in the comparison.
    """
    state = _skeleton(name).state_dict()
    for i, v in enumerate(state.values()):
        v.fill_(i + 1)
    state["fc.weight"] = torch.ones(1000, ENCODERS[name].widths[4])
    state["fc.bias"] = torch.zeros(1000)
    return state


@pytest.mark.parametrize("name", ["resnet18", "resnet34", "resnet50", "resnet101", "resnet152"])
def test_torchvision_state_dict_loads_into_each_encoder(tmp_path, name):
    state = _torchvision_format(name)
    path = tmp_path / f"{name}.pth"
    torch.save(state, path)
    target = _skeleton(name)
    for v in target.state_dict().values():
        v.zero_()  # loading must overwrite every tensor
    target = load_pretrained(target, path)
    got = target.state_dict()
    assert set(got) == set(state) - {"fc.weight", "fc.bias"}
    for k, v in got.items():
        assert torch.equal(v, state[k]), k


def test_key_names_and_counts_are_torchvision_s():
    # Facts about torchvision's ResNets: 122 / 320 state-dict entries including fc.weight, fc.bias.
    with torch.device("meta"):  # names and shapes only
        r18 = build_encoder("resnet18").state_dict()
        r50 = build_encoder("resnet50").state_dict()
    assert len(r18) + 2 == 122 and len(r50) + 2 == 320
    assert tuple(r18["conv1.weight"].shape) == (64, 3, 7, 7)
    assert tuple(r18["layer1.0.conv1.weight"].shape) == (64, 64, 3, 3)
    assert tuple(r18["layer2.0.downsample.0.weight"].shape) == (128, 64, 1, 1)
    assert tuple(r18["layer4.1.bn2.running_var"].shape) == (512,)
    assert "layer1.0.downsample.0.weight" not in r18
    assert tuple(r50["layer1.0.conv1.weight"].shape) == (64, 64, 1, 1)
    assert tuple(r50["layer1.0.downsample.0.weight"].shape) == (256, 64, 1, 1)
    assert tuple(r50["layer2.0.conv2.weight"].shape) == (128, 128, 3, 3)  # stride on the 3x3 (v1.5)
    assert tuple(r50["layer4.2.conv3.weight"].shape) == (2048, 512, 1, 1)
    assert _skeleton("resnet50").layer2[0].conv2.stride == (2, 2)


def test_feature_widths_and_strides():
    for name, spec in ENCODERS.items():
        with torch.device("meta"):  # shape propagation only
            feats = build_encoder(name).eval().levels(torch.zeros(1, 3, 32, 32))
        assert [f.shape[1] for f in feats] == list(spec.widths)
        assert [f.shape[2] for f in feats] == [16, 8, 4, 2, 1]


def test_three_channel_weights_into_a_one_channel_stem(tmp_path):
    rgb = build_encoder("resnet18", num_levels=2)
    path = tmp_path / "r18.pth"
    torch.save(rgb.state_dict(), path)
    depth = load_pretrained(build_encoder("resnet18", in_channels=1, num_levels=2), path)
    torch.testing.assert_close(depth.conv1.weight, rgb.conv1.weight.sum(dim=1, keepdim=True))
    # a grey image gives the same response as the RGB stem on R = G = B
    grey = torch.rand(1, 1, 32, 32)
    rgb.eval(), depth.eval()
    torch.testing.assert_close(depth.level(0, grey), rgb.level(0, grey.repeat(1, 3, 1, 1)), atol=1e-5, rtol=1e-5)


def test_full_weights_into_a_pruned_encoder(tmp_path):
    full = build_encoder("resnet18")
    path = tmp_path / "r18.pth"
    torch.save(full.state_dict(), path)
    small = load_pretrained(build_encoder("resnet18", num_levels=3), path)
    assert torch.equal(small.layer2[0].conv1.weight, full.layer2[0].conv1.weight)


def test_wrong_weights_fail_with_what_differs(tmp_path):
    path = tmp_path / "r18.pth"
    torch.save(build_encoder("resnet18").state_dict(), path)
    with pytest.raises(ValueError, match="missing keys|shape mismatches"):
        load_pretrained(build_encoder("resnet50"), path)
    with pytest.raises(FileNotFoundError):
        load_pretrained(build_encoder("resnet18"), tmp_path / "nope.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(ValueError, match="expected a state dict"):
        load_pretrained(build_encoder("resnet18"), tmp_path / "list.pth")
