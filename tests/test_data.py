"""RoadDataset: layout, normals (and their cache), labels, resizing, augmentation, splits, errors.

The frames here are written by hand (a flat road seen from 1.65 m, so the
SNE+ normals of the road are known: straight up, (0, -1, 0) in camera
coordinates) to keep the tests independent of the renderer.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from sneroadseg import io as sio
from sneroadseg.calib import write_calib
from sneroadseg.workflows.data import (
    Augment,
    RoadDataset,
    check_size,
    list_frames,
    resize_mask,
    resize_normals,
    resize_rgb,
    split_frames,
)

FX, U0, V0, CAM_H = 100.0, 63.5, 20.0, 1.65


def _calib(root: Path, name: str) -> None:
    p2 = np.array([[FX, 0, U0, 0], [0, FX, V0, 0], [0, 0, 1, 0]], float)
    tr = np.hstack([np.eye(3), [[0], [-CAM_H], [0]]])  # camera -> road: y shifted to the road plane
    write_calib(root / "calib" / f"{name}.txt", {"P2": p2, "R0_rect": np.eye(3), "Tr_cam_to_road": tr})


def make_frame(root: Path, name: str, w: int = 128, h: int = 48, seed: int = 0,
               gt: bool = True, depth: bool = True, calib: bool = True) -> None:
    """One frame: random RGB, a flat road below the horizon (row V0), road = the lower half."""
    rng = np.random.default_rng(seed)
    sio.write_png(root / "image_2" / f"{name}.png", rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    v = np.arange(h, dtype=np.float64)[:, None] + np.zeros((1, w))
    z = np.where(v > V0 + 0.5, FX * CAM_H / np.maximum(v - V0, 1e-9), 0.0)
    if depth:
        sio.write_depth_u16(root / "depth_u16" / f"{name}.png", np.minimum(z, 60.0))
    if calib:
        _calib(root, name)
    if gt:
        g = np.zeros((h, w, 3), np.uint8)
        g[h // 2:] = (255, 0, 0)
        g[h // 2:, w // 4: 3 * w // 4] = (255, 0, 255)
        cat, _, fid = name.rpartition("_")
        sio.write_png(root / "gt_image_2" / f"{cat}_road_{fid}.png", g)


@pytest.fixture
def root(tmp_path: Path) -> Path:
    for i, name in enumerate(["um_000000", "um_000001", "uu_000000", "uu_000001"]):
        make_frame(tmp_path / "training", name, seed=i)
    return tmp_path


def test_sample_shapes_labels_and_normals(root: Path) -> None:
    ds = RoadDataset(root, size=(64, 32))
    assert len(ds) == 4 and ds.names[0] == "um_000000"
    s = ds[0]
    assert s["rgb"].shape == (3, 32, 64) and s["rgb"].dtype == torch.float32
    assert 0 <= s["rgb"].min() and s["rgb"].max() <= 1
    assert s["normals"].shape == (3, 32, 64) and s["label"].shape == (32, 64) and s["label"].dtype == torch.int64
    # ground truth: lower half valid, its middle half road; upper half not evaluated
    assert not s["valid"][:16].any() and s["valid"][16:].all()
    assert s["label"][16:, 16:48].all() and not s["label"][16:, :16].any() and not s["label"][:16].any()
    # the flat road's normals point up (-y, towards the camera side of the plane)
    road_n = s["normals"][:, 20:, :]
    assert torch.allclose(road_n, torch.tensor([0.0, -1.0, 0.0]).view(3, 1, 1), atol=2e-2)
    # sky has no depth: its normals are 0, not NaN
    assert torch.isfinite(s["normals"]).all() and (s["normals"][:, :8] == 0).all()
    nat = ds.load_native(0)
    assert nat.rgb.shape == (48, 128, 3) and nat.road.shape == (48, 128)


def test_default_size_is_the_first_frame_rounded_to_32(root: Path) -> None:
    assert RoadDataset(root).size == (128, 64)  # 128 x 48 -> 48 / 32 = 1.5 rounds to 2


def test_normals_cache_is_used_and_keyed_by_content(root: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    a = RoadDataset(root, size=(64, 32), cache_dir=cache)[1]["normals"]
    files = sorted(cache.glob("um_000001.*.npy"))
    assert len(files) == 1
    # A poisoned cache entry, renamed to the tag of its content, is what the dataset serves:
    # proof that it reads the cache (an entry whose name does not match is computed again).
    from sneroadseg.workflows.data import _normals_tag

    n = np.load(files[0])
    frame, key, _, _ = files[0].name.split(".")
    poisoned = np.full_like(n, 0.5)
    files[0].unlink()
    np.save(cache / f"{frame}.{key}.{_normals_tag(key, poisoned)}.npy", poisoned)
    b = RoadDataset(root, size=(64, 32), cache_dir=cache)[1]["normals"]
    assert not torch.allclose(a, b)
    # Editing the depth map changes the key: fresh normals, a second cache file.
    d = sio.read_depth_u16(root / "training/depth_u16/um_000001.png")
    sio.write_depth_u16(root / "training/depth_u16/um_000001.png", d * 1.01)
    c = RoadDataset(root, size=(64, 32), cache_dir=cache)[1]["normals"]
    assert torch.allclose(a, c, atol=1e-3) and len(list(cache.glob("um_000001.*.npy"))) == 2


def test_flip_mirrors_everything_and_negates_normal_x(root: Path) -> None:
    plain = RoadDataset(root, size=(64, 32))[2]
    flip = Augment(flip=1.0, brightness=0, contrast=0, saturation=0)(plain, np.random.default_rng(0))
    assert torch.equal(flip["rgb"], plain["rgb"].flip(-1))
    assert torch.equal(flip["label"], plain["label"].flip(-1)) and torch.equal(flip["valid"], plain["valid"].flip(-1))
    assert torch.equal(flip["normals"][0], -plain["normals"][0].flip(-1))
    assert torch.equal(flip["normals"][1:], plain["normals"][1:].flip(-1))


def test_zoom_crops_every_part_of_the_sample_alike(root: Path) -> None:
    plain = RoadDataset(root, size=(64, 32))[2]
    still = dict(flip=0.0, brightness=0, contrast=0, saturation=0)
    zoomed = Augment(**still, zoom=1.0)(plain, np.random.default_rng(5))
    # The same draws by hand: the factor, then the crop's corner.
    rng = np.random.default_rng(5)
    rng.random()                                       # the flip's draw
    f = 1.0 + rng.uniform(0.0, 1.0)
    cw, ch = round(64 / f), round(32 / f)
    x0, y0 = int(rng.integers(0, 64 - cw + 1)), int(rng.integers(0, 32 - ch + 1))
    assert (cw, ch) != (64, 32)
    crop = (slice(None), slice(y0, y0 + ch), slice(x0, x0 + cw))
    assert torch.equal(zoomed["rgb"], resize_rgb(plain["rgb"][crop], 64, 32))
    assert torch.equal(zoomed["normals"], resize_normals(plain["normals"][crop], 64, 32))
    assert torch.equal(zoomed["label"], resize_mask(plain["label"][crop[1:]], 64, 32))
    assert torch.equal(zoomed["valid"], resize_mask(plain["valid"][crop[1:]], 64, 32))
    assert zoomed["label"].dtype == plain["label"].dtype and zoomed["valid"].dtype == torch.bool
    # Labels stay labels (nearest): a zoom makes no values that were not there.
    assert set(zoomed["label"].unique().tolist()) <= set(plain["label"].unique().tolist())
    # Off (the default) it draws nothing: the other draws stay as they were.
    a = Augment()(plain, np.random.default_rng(9))
    b = Augment(zoom=0.0)(plain, np.random.default_rng(9))
    assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["label"], b["label"])
    assert not torch.equal(Augment(zoom=0.3)(plain, np.random.default_rng(9))["rgb"], a["rgb"])


def test_augmentation_is_seeded_by_seed_epoch_and_index(root: Path) -> None:
    ds = RoadDataset(root, size=(64, 32), augment=True, seed=3)
    plain = RoadDataset(root, size=(64, 32))[1]
    a, b = ds[1]["rgb"], RoadDataset(root, size=(64, 32), augment=True, seed=3)[1]["rgb"]
    assert torch.equal(a, b)                       # same seed, epoch, index: same bytes
    assert not torch.equal(a, plain["rgb"]) and 0 <= a.min() and a.max() <= 1
    ds.set_epoch(1)
    assert not torch.equal(ds[1]["rgb"], a)        # another epoch, other draws
    # jitter touches RGB only: normals are either unchanged or exactly mirrored
    n = ds[1]["normals"]
    assert torch.equal(n, plain["normals"]) or torch.equal(n[1:], plain["normals"][1:].flip(-1))


def test_resize_normals_stays_unit_or_zero() -> None:
    rng = np.random.default_rng(0)
    n = torch.from_numpy(rng.normal(size=(3, 40, 60)).astype(np.float32))
    n = n / torch.linalg.vector_norm(n, dim=0, keepdim=True)
    n[:, :10] = 0
    r = resize_normals(n, 32, 32)
    norm = torch.linalg.vector_norm(r, dim=0)
    assert torch.allclose(norm[norm > 0], torch.ones(()), atol=1e-5)
    assert (r[:, :4] == 0).all()  # cells over invalid pixels only stay invalid


def test_split_is_deterministic_disjoint_stratified_and_order_free() -> None:
    names = [f"um_{i:06d}" for i in range(20)] + [f"uu_{i:06d}" for i in range(10)]
    tr, va = split_frames(names, 0.2, seed=0)
    assert sorted(tr + va) == sorted(names) and not set(tr) & set(va)
    assert len([n for n in va if n.startswith("um")]) == 4 and len([n for n in va if n.startswith("uu")]) == 2
    assert split_frames(list(reversed(names)), 0.2, seed=0) == (tr, va)
    assert split_frames(names, 0.2, seed=1) != (tr, va)
    with pytest.raises(ValueError, match="val_fraction"):
        split_frames(names, 1.0)


def test_frames_subset_and_gt_names(root: Path) -> None:
    ds = RoadDataset(root, size=(64, 32), frames=["uu_000001"])
    assert ds.names == ["uu_000001"] and ds.frames[0].gt_file == "uu_road_000001.png"
    with pytest.raises(ValueError, match="unknown frames"):
        RoadDataset(root, frames=["um_999999"])


def test_frames_without_ground_truth_have_no_valid_pixels(tmp_path: Path) -> None:
    make_frame(tmp_path / "testing", "um_000000", gt=False)
    s = RoadDataset(tmp_path, split="testing", size=(64, 32))[0]
    assert not s["valid"].any() and not s["label"].any()


# ------------------------------------------------------------------ errors


def test_empty_root(tmp_path: Path) -> None:
    (tmp_path / "training" / "image_2").mkdir(parents=True)
    with pytest.raises(ValueError, match="empty"):
        RoadDataset(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such data folder"):
        RoadDataset(tmp_path / "nowhere")


@pytest.mark.parametrize("missing", ["depth", "calib"])
def test_missing_depth_or_calib_names_the_file(tmp_path: Path, missing: str) -> None:
    make_frame(tmp_path / "training", "um_000007", **{missing: False})
    expected = "depth_u16/um_000007.png" if missing == "depth" else "calib/um_000007.txt"
    with pytest.raises(FileNotFoundError, match=expected):
        RoadDataset(tmp_path)


def test_image_and_depth_of_different_sizes(tmp_path: Path) -> None:
    make_frame(tmp_path / "training", "um_000000")
    sio.write_depth_u16(tmp_path / "training/depth_u16/um_000000.png", np.ones((40, 128), np.float32))
    with pytest.raises(ValueError, match=r"depth is 128x40 but image um_000000.png is 128x48"):
        RoadDataset(tmp_path)


def test_sizes_that_are_not_multiples_of_32(root: Path) -> None:
    with pytest.raises(ValueError, match="nearest valid size is 320x96"):
        RoadDataset(root, size=(321, 100))
    with pytest.raises(ValueError, match="multiple of 32"):
        check_size((0, 32))


def test_broken_calib_is_a_clear_error(root: Path) -> None:
    (root / "training/calib/um_000000.txt").write_text("P2: 1 2 3\n")
    ds = RoadDataset(root, size=(64, 32))
    with pytest.raises(ValueError, match="um_000000.txt.*P2 needs 12 values"):
        ds[0]


def test_list_frames_paths(root: Path) -> None:
    frames = list_frames(root)
    assert [f.name for f in frames] == ["um_000000", "um_000001", "uu_000000", "uu_000001"]
    assert all(f.depth.is_file() and f.calib.is_file() and f.gt is not None for f in frames)
    assert os.path.basename(frames[0].gt) == "um_road_000000.png"


# ------------------------------------------------------------------ real KITTI frames


def test_real_kitti_rgbd_frames(kitti_root: Path) -> None:
    """The two real training frames with depth: labels as the benchmark reads them, sane normals."""
    from sneroadseg.kitti import read_gt

    names = ["uu_000000", "uu_000001"]
    ds = RoadDataset(kitti_root, frames=names)
    assert ds.size == (1248, 384)          # 1242 x 375 rounded to multiples of 32
    for i, name in enumerate(names):
        nat = ds.load_native(i)
        road, valid = read_gt(kitti_root / f"training/gt_image_2/uu_road_{name[3:]}.png")
        assert (nat.road == road).all() and (nat.valid == valid).all()
        n = nat.normals
        norm = np.linalg.norm(n, axis=2)
        has = nat.depth > 0
        assert np.isfinite(n).all() and np.allclose(norm[has & (norm > 0)], 1, atol=1e-4)
        # the road faces up: most road pixels with depth have a normal with y < -0.8
        on_road = road & valid & has & (norm > 0)
        assert on_road.sum() > 1000 and np.mean(n[on_road][:, 1] < -0.8) > 0.8
        s = ds[i]
        assert s["rgb"].shape == (3, 384, 1248) and s["label"].float().mean() > 0.05
    # the other frames have no depth: asking for all of them names the first missing file
    with pytest.raises(FileNotFoundError, match="depth_u16/um_000000.png"):
        RoadDataset(kitti_root)
    t = RoadDataset(kitti_root, split="testing")[0]
    assert not t["valid"].any() and t["normals"].shape == (3, 384, 1248)
