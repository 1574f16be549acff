"""RoadSeg+ architecture: shapes, exact pruning, what each level computes, gradients, bad input."""
from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

from helpers import model_inputs  # noqa: E402
from sneroadseg.model import (  # noqa: E402
    RoadSegPlus,
    check_input_shape,
    count_macs,
    count_parameters,
    level_of,
)

torch.set_num_threads(1)  # 2 spin-waiting threads cost more than they save on a shared machine
H, W = 32, 32


def _inputs(b=1, h=H, w=W, c=3, seed=0):
    return model_inputs(b, h, w, normal_channels=c, seed=seed)


def _with_bn_stats(model, seed=1):
    """Random BN running statistics (not the trivial 0 / 1), so copying them is tested too."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    return model.eval()


@pytest.fixture(scope="module")
def r18():
    torch.manual_seed(0)
    return _with_bn_stats(RoadSegPlus("resnet18"))


def _leaves(model):
    containers = (torch.nn.ModuleDict, torch.nn.ModuleList)
    return {n for n, m in model.named_modules()
            if n and not list(m.children()) and not isinstance(m, containers)}


def test_forward_gives_one_logit_map_per_head(r18):
    rgb, nrm = _inputs(b=2)
    with torch.no_grad():
        ys = r18(rgb, nrm)
    assert len(ys) == 5
    assert all(tuple(y.shape) == (2, 2, H, W) for y in ys)
    # five distinct heads, not one head repeated
    assert all((ys[0] - y).abs().max() > 1e-6 for y in ys[1:])


@pytest.mark.parametrize("backbone", ["resnet18", "resnet50"])
def test_pruning_is_exact(backbone, r18):
    torch.manual_seed(1)
    model = r18 if backbone == "resnet18" else _with_bn_stats(RoadSegPlus(backbone))
    rgb, nrm = _inputs()
    with torch.no_grad():
        heads = [torch.softmax(y, dim=1)[:, 1] for y in model(rgb, nrm)]
    for L in range(1, 6):
        want = torch.stack(heads[:L]).mean(0)
        got = model.predict(rgb, nrm, levels=L)
        torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
        small = model.prune(L)
        assert small.levels == L and small.config["backbone"] == backbone
        assert sum(p.numel() for p in small.parameters()) == count_parameters(model, levels=L)
        if backbone == "resnet18" or L == 3:  # ResNet-50: the paper's level only, to stay fast
            torch.testing.assert_close(small.predict(rgb, nrm), want, atol=1e-6, rtol=0)
    assert count_parameters(model, 1) < count_parameters(model, 3) < count_parameters(model, 5)
    assert count_parameters(model) == sum(p.numel() for p in model.parameters())


def test_modules_beyond_level_are_never_called(r18):
    fired: set[str] = set()
    handles = [m.register_forward_hook(lambda mod, i, o, n=n: fired.add(n))
               for n, m in r18.named_modules() if n]
    try:
        rgb, nrm = _inputs(b=1)
        for L in range(1, 6):
            fired.clear()
            r18.predict(rgb, nrm, levels=L)
            beyond = sorted(n for n in fired if level_of(n) > L)
            assert not beyond, f"level {L} ran {beyond[:5]}"
            # ... and everything within level L did run (the level map is not vacuous)
            within = {n for n in _leaves(r18) if level_of(n) <= L}
            assert within <= fired, sorted(within - fired)[:5]
    finally:
        for h in handles:
            h.remove()


def test_pruned_model_owns_only_its_levels(r18):
    for L in range(1, 6):
        small = r18.prune(L)
        assert _leaves(small) == {n for n in _leaves(r18) if level_of(n) <= L}
    assert sorted(r18.prune(3).decoder.nodes) == ["0_1", "0_2", "1_1"]
    assert not hasattr(r18.prune(2).rgb_encoder, "layer2")


def test_every_head_gets_gradients():
    torch.manual_seed(2)
    model = RoadSegPlus("resnet18", levels=5).train()
    rgb, nrm = _inputs(b=2)
    label = (torch.rand(2, H, W) > 0.5).long()
    loss = sum(F.cross_entropy(y, label) for y in model(rgb, nrm))
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
    for j, head in enumerate(model.heads):
        assert head.conv.weight.grad.abs().sum() > 0, f"head {j + 1}"
    # the encoders learn through every level's head, including the deepest stage
    assert model.rgb_encoder.layer4[0].conv1.weight.grad.abs().sum() > 0
    assert model.normal_encoder.layer4[0].conv1.weight.grad.abs().sum() > 0


def test_imagenet_normalisation_happens_inside_the_model(r18):
    plain = r18
    imnet = RoadSegPlus.from_state_dict({**plain.config, "normalize": "imagenet"}, plain.state_dict()).eval()
    rgb, nrm = _inputs(b=1)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    torch.testing.assert_close(imnet.predict(rgb, nrm, 2), plain.predict((rgb - mean) / std, nrm, 2))
    assert imnet.config["normalize"] == "imagenet"


def test_one_channel_normal_stream():
    model = RoadSegPlus("resnet18", levels=2, normal_channels=1).eval()
    rgb, depth = _inputs(b=1, c=1)
    assert tuple(model.predict(rgb, depth).shape) == (1, H, W)
    with pytest.raises(ValueError, match="normals must have 1 channels"):
        model.predict(*_inputs(b=1, c=3))


def test_macs_match_the_analytic_count_at_level_1(r18):
    h, w = 32, 64
    stem = (h // 2) * (w // 2) * 64 * 3 * 7 * 7  # each stream's 7x7 stride-2 conv1
    head = h * w * 2 * 64 * 3 * 3                # conv3x3 64 -> 2 at full size
    assert count_macs(r18, 1, size=(w, h)) == 2 * stem + head
    macs = [count_macs(r18, L, size=(w, h)) for L in range(1, 6)]
    assert macs == sorted(macs) and len(set(macs)) == 5
    # convolutions scale with the pixel count
    assert count_macs(r18, 3, size=(2 * w, 2 * h)) == 4 * macs[2]


def test_predict_pads_when_asked(r18):
    rgb, nrm = _inputs(b=1, h=20, w=40)
    prob = r18.predict(rgb, nrm, 2, pad=True)
    assert tuple(prob.shape) == (1, 20, 40)
    big = F.pad(rgb, (0, 24, 0, 12), mode="replicate"), F.pad(nrm, (0, 24, 0, 12), mode="replicate")
    assert tuple(big[0].shape[2:]) == (32, 64)
    torch.testing.assert_close(prob, r18.predict(*big, 2)[:, :20, :40])
    assert float(prob.min()) >= 0 and float(prob.max()) <= 1


def test_check_input_shape_names_the_nearest_valid_size():
    assert check_input_shape(size=(1248, 384)) == (1248, 384)
    with pytest.raises(ValueError, match="nearest valid size is 1248 x 384"):
        check_input_shape(size=(1242, 375))
    with pytest.raises(ValueError, match="height must be a positive integer"):
        check_input_shape(size=(64, 0))


@pytest.mark.parametrize("rgb_shape,nrm_shape,match", [
    ((1, 4, 64, 64), (1, 3, 64, 64), "rgb must have 3 channels"),
    ((1, 3, 64, 64), (1, 2, 64, 64), "normals must have 3 channels"),
    ((3, 64, 64), (1, 3, 64, 64), "rgb must be B x 3 x H x W"),
    ((1, 3, 64, 64), (1, 3, 64, 96), "rgb and normals differ"),
    ((2, 3, 64, 64), (1, 3, 64, 64), "rgb and normals differ"),
    ((1, 3, 50, 64), (1, 3, 50, 64), "nearest valid size is 64 x 64"),
    ((1, 3, 0, 64), (1, 3, 0, 64), "empty"),
])
def test_bad_inputs_raise_clear_errors(r18, rgb_shape, nrm_shape, match):
    with pytest.raises(ValueError, match=match):
        r18.predict(torch.rand(rgb_shape), torch.rand(nrm_shape))
    with pytest.raises(ValueError, match=match):
        r18(torch.rand(rgb_shape), torch.rand(nrm_shape))


def test_bad_values_and_levels(r18):
    rgb, nrm = _inputs(b=1)
    with pytest.raises(ValueError, match="floating-point"):
        r18.predict((rgb * 255).to(torch.uint8), nrm)
    bad = rgb.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        r18.predict(bad, nrm)
    for L in (0, 6, -1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="levels must be an integer in 1..5"):
            r18.predict(rgb, nrm, levels=L)
        with pytest.raises(ValueError, match="levels"):
            r18.prune(L)
    with pytest.raises(ValueError, match="levels"):
        RoadSegPlus("resnet18", levels=6)
    small = r18.prune(2)
    with pytest.raises(ValueError, match="in 1..2"):
        small.predict(rgb, nrm, levels=3)
    with pytest.raises(ValueError, match="backbone must be one of"):
        RoadSegPlus("resnet19")
    with pytest.raises(ValueError, match="normalize"):
        RoadSegPlus("resnet18", normalize="zscore")
    with pytest.raises(ValueError, match="size"):
        count_macs(r18, 2, size=(65, 64))


def test_folding_batchnorm_keeps_the_outputs(r18):
    rgb, nrm = _inputs(b=2)
    for L in (1, 3, 5):
        small = r18.prune(L)
        fast = small.fold_batchnorm()
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
        assert any(isinstance(m, torch.nn.BatchNorm2d) for m in small.modules())  # copy, not in place
        torch.testing.assert_close(fast.predict(rgb, nrm), small.predict(rgb, nrm), atol=1e-5, rtol=0)
    with pytest.raises(RuntimeError, match="inference only"):
        fast.train()
    with pytest.raises(RuntimeError, match="prune the unfolded model"):
        fast.prune(2)


@pytest.mark.parametrize("backbone", ["resnet18", "resnet34", "resnet50", "resnet101", "resnet152"])
def test_prune_keeps_exactly_the_level_weights_for_every_backbone(backbone):
    with torch.device("meta"):  # structure only; values are covered by test_pruning_is_exact
        full = RoadSegPlus(backbone)
    keys = list(full.state_dict())
    for L in (2, 4):  # every L is covered for resnet18/50 by test_pruning_is_exact
        small = full.prune(L)
        assert list(small.state_dict()) == [k for k in keys if level_of(k) <= L]
        assert sum(p.numel() for p in small.parameters()) == count_parameters(full, levels=L)


# ------------------------------------------------------------------ frames without normals


def _skipping(model):
    state = {k: v.clone() for k, v in model.state_dict().items()}  # from_state_dict assigns, not copies
    return RoadSegPlus.from_state_dict({**model.config, "missing_normals": "skip"}, state).eval()


def _rgb_stream_only(model, rgb, levels):
    """What the network computes with no normal-stream term at all, by hand."""
    x, fused = rgb, []
    for i in range(levels):
        x = model.rgb_encoder.level(i, x)
        fused.append(x)
    top = model.decoder(fused, levels)
    return [model.heads[j](f) for j, f in enumerate(top)]


def test_skip_mode_drops_the_normal_stream_only_for_samples_without_normals(r18):
    skip = _skipping(r18)
    assert skip.config["missing_normals"] == "skip" and r18.config["missing_normals"] == "zeros"
    rgb, nrm = _inputs(b=2)
    nrm[1] = 0
    with torch.no_grad():
        got = skip(rgb, nrm, levels=3)
        same = r18(rgb, nrm, levels=3)              # with normals: exactly the paper's network
        alone = _rgb_stream_only(r18, rgb[1:], 3)   # without: the RGB stream alone
        zeros = r18(rgb[1:], nrm[1:], levels=3)     # ... which is not what "zeros" computes
    for g, s, a, z in zip(got, same, alone, zeros):
        assert torch.equal(g[:1], s[:1])
        torch.testing.assert_close(g[1:], a, rtol=1e-5, atol=1e-5)
        assert (g[1:] - z).abs().max() > 1e-3


def test_skip_mode_keeps_samples_without_normals_out_of_the_normal_bn_statistics(r18):
    rgb, nrm = _inputs(b=3, seed=3)
    nrm[1] = 0
    a, b = _skipping(r18).train(), _skipping(r18).train()
    a(rgb, nrm, levels=2)
    b(rgb[[0, 2]], nrm[[0, 2]], levels=2)
    bn_a = dict(a.normal_encoder.named_buffers())
    bn_b = dict(b.normal_encoder.named_buffers())
    for name in bn_a:
        torch.testing.assert_close(bn_a[name], bn_b[name], rtol=1e-5, atol=1e-6)
    assert not torch.equal(dict(r18.normal_encoder.named_buffers())["bn1.running_mean"],
                           bn_a["bn1.running_mean"])  # the statistics did move
    # a batch with no normals at all runs (the normal stream is not used) and trains the RGB stream
    c = _skipping(r18).train()
    ys = c(rgb, torch.zeros_like(nrm), levels=2)
    sum(y.sum() for y in ys).backward()
    assert all(p.grad is None for p in c.normal_encoder.parameters())
    assert any(p.grad is not None for p in c.rgb_encoder.parameters())


def test_missing_normals_is_checked_and_kept_by_checkpoints(tmp_path, r18):
    from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint

    with pytest.raises(ValueError, match="missing_normals must be one of"):
        RoadSegPlus("resnet18", levels=1, missing_normals="drop")
    save_checkpoint(tmp_path / "s.pt", _skipping(r18.prune(2)))
    assert model_from_checkpoint(tmp_path / "s.pt").missing_normals == "skip"
    # a checkpoint written before the option existed means "zeros"
    ckpt = load_checkpoint(tmp_path / "s.pt")
    del ckpt["config"]["missing_normals"]
    assert model_from_checkpoint(ckpt).missing_normals == "zeros"
