"""Real appearance on synthetic geometry (workflows/appearance.py): colours by class, labels and normals kept."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import rgb_only_root, synth_root
from sneroadseg.workflows.appearance import BorrowAppearance, borrow_appearance, flip_sample, pick_real
from sneroadseg.workflows.data import RoadDataset


def sample(h: int, w: int, road_rows: int, seed: int) -> dict:
    """A sample whose bottom ``road_rows`` rows are road, with distinct random colours."""
    g = torch.Generator().manual_seed(seed)
    label = torch.zeros(h, w, dtype=torch.long)
    label[h - road_rows:] = 1
    return {"rgb": torch.rand(3, h, w, generator=g), "normals": torch.randn(3, h, w, generator=g),
            "label": label, "valid": torch.ones(h, w, dtype=torch.bool), "index": 0, "name": f"s{seed}"}


def colours(s: dict, where: torch.Tensor) -> set[tuple[float, ...]]:
    return {tuple(c) for c in s["rgb"].permute(1, 2, 0)[where].tolist()}


def test_each_pixel_takes_a_colour_of_its_own_class() -> None:
    syn, real = sample(10, 14, 6, 0), sample(10, 14, 3, 1)
    real["label"][:, :4] = 0                                         # real road: a corner only
    out = borrow_appearance(syn, real)
    road = syn["label"] == 1
    assert torch.equal(out["label"], syn["label"]) and torch.equal(out["normals"], syn["normals"])
    assert colours(out, road) <= colours(real, real["label"] == 1)
    assert colours(out, ~road) <= colours(real, real["label"] == 0)
    agree = (syn["label"] == real["label"])
    assert torch.equal(out["rgb"][:, agree], real["rgb"][:, agree])  # where the masks agree: the real pixel itself
    # a synthetic road pixel outside the real road takes the colour of the nearest real road pixel
    assert torch.equal(out["rgb"][:, 6, 13], real["rgb"][:, 7, 13])
    assert torch.equal(out["rgb"][:, 9, 0], real["rgb"][:, 9, 4])


def test_a_class_the_real_frame_lacks_keeps_the_synthetic_colours() -> None:
    syn, real = sample(6, 8, 2, 0), sample(6, 8, 0, 1)               # no real road at all
    out = borrow_appearance(syn, real)
    road = syn["label"] == 1
    assert torch.equal(out["rgb"][:, road], syn["rgb"][:, road])
    assert torch.equal(out["rgb"][:, ~road], real["rgb"][:, ~road])
    with pytest.raises(ValueError, match="real frame is"):
        borrow_appearance(syn, sample(6, 9, 2, 1))


def test_void_real_pixels_count_as_not_road() -> None:
    syn, real = sample(6, 8, 2, 0), sample(6, 8, 2, 1)
    real["valid"][:3] = False                                        # KITTI's void: not evaluated
    out = borrow_appearance(syn, real)
    assert torch.equal(out["rgb"], real["rgb"])                      # the masks agree everywhere


def test_pick_real_and_flip() -> None:
    syn = sample(8, 8, 4, 0)
    far, near, same = sample(8, 8, 1, 1), sample(8, 8, 3, 2), sample(8, 8, 4, 3)
    assert pick_real(syn, [far, near])["name"] == "s2"
    assert pick_real(syn, [far, same, near])["name"] == "s3"
    assert pick_real(syn, [same, sample(8, 8, 4, 4)])["name"] == "s3"  # the first of equals
    f = flip_sample(near)
    assert torch.equal(f["rgb"][:, :, 0], near["rgb"][:, :, -1]) and torch.equal(flip_sample(f)["rgb"], near["rgb"])


def test_borrow_appearance_in_a_dataset(tmp_path: Path) -> None:
    size = (64, 32)
    synth = synth_root(tmp_path / "s", 3, 0, size)
    real_root = rgb_only_root(tmp_path / "r", 3, 7, size)
    real = RoadDataset(real_root, size=size, rgb_only=True)
    plain = RoadDataset(synth, size=size, augment=True, seed=5)
    never = RoadDataset(synth, size=size, augment=True, seed=5, borrow=BorrowAppearance(real, 0.0))
    always = RoadDataset(synth, size=size, augment=True, seed=5, borrow=BorrowAppearance(real, 1.0))
    again = RoadDataset(synth, size=size, augment=True, seed=5, borrow=BorrowAppearance(real, 1.0))
    for i in range(3):
        a, b, c = plain[i], never[i], always[i]
        assert torch.equal(a["rgb"], b["rgb"])                       # chance 0: the same draws, the same bits
        assert torch.equal(c["label"], a["label"]) and torch.equal(c["normals"], a["normals"])
        assert not torch.equal(c["rgb"], a["rgb"]) and torch.equal(c["rgb"], again[i]["rgb"])
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="in \\[0, 1\\]"):
            BorrowAppearance(real, bad)
    for f in (real_root / "training" / "gt_image_2").glob("*.png"):
        f.unlink()
    with pytest.raises(ValueError, match="no ground truth"):
        BorrowAppearance(RoadDataset(real_root, size=size, rgb_only=True), 0.5)


@pytest.mark.slow
def test_training_with_real_appearance(tmp_path: Path) -> None:
    from sneroadseg.workflows.train import TrainConfig, train

    synth = synth_root(tmp_path / "s", 4, 0, (64, 32))
    real = rgb_only_root(tmp_path / "r", 3, 9, (64, 32))
    common = dict(data=str(synth), size=(64, 32), levels=1, epochs=1, batch_size=2, device="cpu",
                  num_threads=1, progress=False, patience=None)
    r = train(TrainConfig(**common, rgb_data=str(real), val=str(real), val_rgb_only=True,
                          allow_val_overlap=True, real_appearance=0.5,
                          normal_dropout=0.5, out=str(tmp_path / "run")))
    assert r.epochs_run == 1 and np.isfinite(r.best_maxf)
    from sneroadseg.model.checkpoint import load_checkpoint

    ck = load_checkpoint(tmp_path / "run" / "best.pt")
    assert ck["extra"]["train_config"]["real_appearance"] == 0.5
    with pytest.raises(ValueError, match="pass rgb_data"):
        train(TrainConfig(**common, real_appearance=0.5, out=str(tmp_path / "x")))
    for bad in (1.5, float("nan"), True):
        with pytest.raises(ValueError, match="real_appearance must be"):
            train(TrainConfig(**common, rgb_data=str(real), real_appearance=bad, out=str(tmp_path / "y")))
