"""Test-time augmentation: the views, their exact means, and the option through predict."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import synth_root
from sneroadseg import io as sio
from sneroadseg.cli import main
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.model.inference import level_probabilities
from sneroadseg.model.tta import TTA_MODES, check_tta, flip_normals, tta_mean, views


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(2, 3, 4, 6, generator=g), torch.rand(2, 3, 4, 6, generator=g) * 2 - 1


def test_modes_and_their_views() -> None:
    rgb, nrm = _inputs()
    assert [len(views(rgb, nrm, m)) for m in TTA_MODES] == [1, 2, 2, 4]
    # a frame without normals has one RGB-only view: zeroing them again adds nothing
    assert len(views(rgb, torch.zeros_like(nrm), "normals")) == 1
    assert len(views(rgb, torch.zeros_like(nrm), "flip+normals")) == 2
    with pytest.raises(ValueError, match="tta must be one of none, flip, normals, flip\\+normals"):
        check_tta("mirror")
    with pytest.raises(ValueError, match="3-channel normal map; this input has 1"):
        views(rgb, nrm[:, :1], "normals")
    assert len(views(rgb, nrm[:, :1], "flip")) == 2  # a depth channel is mirrored, not negated


def test_flip_negates_the_x_component_only() -> None:
    _, nrm = _inputs()
    f = flip_normals(nrm)
    assert torch.equal(f[:, 0], -nrm[:, 0].flip(-1))
    assert torch.equal(f[:, 1:], nrm[:, 1:].flip(-1))
    assert torch.equal(flip_normals(f), nrm)
    assert torch.equal(flip_normals(nrm[:, :1]), nrm[:, :1].flip(-1))


def test_exact_means() -> None:
    rgb, nrm = _inputs()
    # a per-pixel function of the image is mirror-symmetric: flipping changes nothing
    red = lambda r, n: r[:, 0]  # noqa: E731
    assert torch.allclose(tta_mean(red, rgb, nrm, "flip"), rgb[:, 0])
    # the normals' x component changes sign under a mirror: its mean over both views is 0
    assert torch.equal(tta_mean(lambda r, n: n[:, 0], rgb, nrm, "flip"), torch.zeros_like(nrm[:, 0]))
    # zeroed normals: the mean of the plain and the RGB-only prediction
    ny = lambda r, n: n[:, 1]  # noqa: E731
    assert torch.equal(tta_mean(ny, rgb, nrm, "normals"), nrm[:, 1] / 2)
    # a position-dependent prediction, left column 1: mirrored back, half of it on each side
    def left(r, n):
        p = torch.zeros(r.shape[0], r.shape[2], r.shape[3])
        p[..., 0] = 1.0
        return p
    want = torch.zeros(2, 4, 6)
    want[..., 0] = want[..., -1] = 0.5
    assert torch.equal(tta_mean(left, rgb, nrm, "flip+normals"), want)
    # none returns the prediction itself; lists (one map per level) are averaged level by level
    assert tta_mean(red, rgb, nrm, "none") is not None
    two = tta_mean(lambda r, n: [r[:, 0], n[:, 1]], rgb, nrm, "normals")
    assert torch.equal(two[0], rgb[:, 0]) and torch.equal(two[1], nrm[:, 1] / 2)


def test_the_network_with_and_without_normals() -> None:
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=2, missing_normals="skip").eval()
    rgb, nrm = torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64) * 2 - 1
    probs = lambda r, n: level_probabilities(model(r, n))  # noqa: E731
    with torch.no_grad():
        got = tta_mean(probs, rgb, nrm, "normals")
        plain, bare = probs(rgb, nrm), probs(rgb, torch.zeros_like(nrm))
        flipped = tta_mean(probs, rgb, nrm, "flip")
    assert len(got) == 2
    for g, a, b in zip(got, plain, bare):
        assert torch.allclose(g, (a + b) / 2)
    assert not torch.allclose(got[1], plain[1])  # the RGB-only view does change the map
    assert all(0 <= float(f.min()) and float(f.max()) <= 1 for f in flipped)


def test_the_cli_offers_every_mode() -> None:
    # the parser names the modes itself (building it imports no torch): they must stay the same
    from sneroadseg.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.choices and "predict" in a.choices)
    tta = next(a for a in sub.choices["predict"]._actions if "--tta" in a.option_strings)
    assert tuple(tta.choices) == TTA_MODES and tta.default == "none"


def test_predict_option(tmp_path: Path, capsys) -> None:
    synth_root(tmp_path / "data", 2, 5, (96, 32))
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "ck.pt", RoadSegPlus("resnet18", levels=2), extra={"input_size": [96, 32]})
    args = ["predict", "--checkpoint", str(tmp_path / "ck.pt"), "--data", str(tmp_path / "data"), "--levels", "2",
            "--quiet", "--no-overlays", "--engine", "torch"]
    assert main(args + ["--out", str(tmp_path / "plain")]) == 0
    assert main(args + ["--out", str(tmp_path / "flip"), "--tta", "flip"]) == 0
    assert "test-time augmentation: flip" in capsys.readouterr().out
    names = sorted(p.name for p in (tmp_path / "plain").glob("*.png"))
    assert len(names) == 2 and names == sorted(p.name for p in (tmp_path / "flip").glob("*.png"))
    a, b = (sio.read_gray8(tmp_path / d / names[0]).astype(int) for d in ("plain", "flip"))
    assert a.shape == b.shape and np.abs(a - b).max() > 0
    with pytest.raises(SystemExit):
        main(args + ["--out", str(tmp_path / "x"), "--tta", "both"])
    assert "argument --tta: invalid choice: 'both'" in capsys.readouterr().err
