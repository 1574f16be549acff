"""What training for real roads needs: LiDAR-like synthetic depth, RGB-only frames, normal dropout."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import rgb_only_root, synth_root
from sneroadseg import io as sio
from sneroadseg.synth import SceneConfig, write_dataset
from sneroadseg.workflows.data import Augment, MixedDataset, RoadDataset

SIZE = (160, 48)


@pytest.fixture(scope="module")
def lidar_set(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lidar")
    write_dataset(root, 2, 3, SceneConfig(size=SIZE, depth_noise="lidar"), lidar=True, progress=False)
    return root


def test_lidar_depth_is_the_densified_scan(lidar_set: Path) -> None:
    from sneroadseg.calib import Calibration
    from sneroadseg.synth.lidar import scan_depth

    train = lidar_set / "training"
    for png in sorted((train / "depth_u16").glob("*.png")):
        z = sio.read_depth_u16(png)
        scan = np.fromfile(train / "velodyne" / f"{png.stem}.bin", "<f4").reshape(-1, 4)
        want = scan_depth(scan, Calibration.from_file(train / "calib" / f"{png.stem}.txt"), z.shape)
        want = np.where(want <= 65.535, want, 0)
        # depth_u16 holds millimetres: the densified scan to within half a millimetre
        assert np.all(np.abs(z - want) <= 0.0005 + 1e-5) and np.array_equal(z > 0, want >= 0.0005)
        assert 0.3 < (z > 0).mean() < 0.95 and scan.shape[1] == 4   # holes and the blind top, like KITTI's
        exact = np.load(train / "normal_gt" / f"{png.stem}.npy")
        assert exact.shape == z.shape + (3,)                          # exact normals stay available


def test_lidar_depth_does_not_need_the_scan_files(tmp_path: Path, lidar_set: Path) -> None:
    write_dataset(tmp_path, 2, 3, SceneConfig(size=SIZE, depth_noise="lidar"), progress=False)
    assert not (tmp_path / "training" / "velodyne").exists()
    for png in sorted((tmp_path / "training" / "depth_u16").glob("*.png")):
        assert png.read_bytes() == (lidar_set / "training" / "depth_u16" / png.name).read_bytes()


def test_rgb_only_frames_have_zero_normals_and_their_labels(tmp_path: Path) -> None:
    root = synth_root(tmp_path / "d", 2, 1, (64, 32))
    victim = sorted((root / "training" / "depth_u16").glob("*.png"))[0]
    victim.unlink()
    with pytest.raises(FileNotFoundError, match="missing depth file"):
        RoadDataset(root, size=(64, 32))
    ds = RoadDataset(root, size=(64, 32), rgb_only=True)
    i = ds.names.index(victim.stem)
    s = ds[i]
    assert not s["normals"].any() and s["valid"].all() and s["label"].any()
    other = ds[1 - i]
    assert other["normals"].abs().sum() > 0


def test_normal_dropout_and_camera_effects_leave_the_other_draws_alone() -> None:
    sample = {"rgb": torch.rand(3, 8, 12, generator=torch.Generator().manual_seed(0)),
              "normals": torch.ones(3, 8, 12), "label": torch.zeros(8, 12, dtype=torch.long),
              "valid": torch.ones(8, 12, dtype=torch.bool)}
    base = Augment()(sample, np.random.default_rng(4))
    same = Augment(normal_dropout=0.0)(sample, np.random.default_rng(4))
    assert torch.equal(base["rgb"], same["rgb"])
    dropped = Augment(normal_dropout=1.0)(sample, np.random.default_rng(4))
    assert torch.equal(dropped["rgb"], base["rgb"]) and not dropped["normals"].any()
    cam = Augment(colour=0.1, noise=0.05, blur=1.0)(sample, np.random.default_rng(4))
    assert not torch.equal(cam["rgb"], base["rgb"]) and 0 <= cam["rgb"].min() and cam["rgb"].max() <= 1
    again = Augment(colour=0.1, noise=0.05, blur=1.0)(sample, np.random.default_rng(4))
    assert torch.equal(cam["rgb"], again["rgb"])                     # seeded


def test_mixed_dataset(tmp_path: Path) -> None:
    a = RoadDataset(synth_root(tmp_path / "a", 2, 1, (64, 32)), size=(64, 32))
    b = RoadDataset(synth_root(tmp_path / "b", 3, 2, (64, 32)), size=(64, 32))
    m = MixedDataset(a, b)
    assert len(m) == 5 and m.names == a.names + b.names
    assert torch.equal(m[3]["rgb"], b[1]["rgb"])
    with pytest.raises(IndexError):
        m[5]
    with pytest.raises(ValueError, match="input size"):
        MixedDataset(a, RoadDataset(tmp_path / "b", size=(96, 32)))


@pytest.mark.slow
def test_training_with_rgb_only_frames(tmp_path: Path) -> None:
    from sneroadseg.workflows.train import TrainConfig, train

    synth = synth_root(tmp_path / "s", 6, 0, (64, 32))
    real = rgb_only_root(tmp_path / "r", 3, 9, (64, 32))
    r = train(TrainConfig(data=str(synth), rgb_data=str(real), val=str(real), val_rgb_only=True,
                          allow_val_overlap=True, size=(64, 32),
                          levels=1, epochs=1, batch_size=3, out=str(tmp_path / "run"), device="cpu",
                          num_threads=1, progress=False, patience=None, normal_dropout=0.5, appearance="camera"))
    assert r.epochs_run == 1 and np.isfinite(r.best_maxf)
    with pytest.raises(ValueError, match="appearance"):
        train(TrainConfig(data=str(synth), out=str(tmp_path / "x"), appearance="fancy", device="cpu"))
