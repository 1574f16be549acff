"""Synthetic scene sets on disk: KITTI layout, byte-for-byte determinism, calib and BEV consistency, CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sneroadseg.calib import Calibration, parse_calib
from sneroadseg.cli import main
from sneroadseg.io import read_depth_u16, read_rgb
from sneroadseg.kitti.groundtruth import read_gt
from sneroadseg.synth import SceneConfig, render, sample_scene, write_dataset

CONFIG = SceneConfig(size=(208, 64))


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    write_dataset(out, 4, seed=3, config=CONFIG, progress=False)
    return out


def test_layout_and_names(dataset):
    split = dataset / "training"
    names = sorted(p.stem for p in (split / "image_2").glob("*.png"))
    assert len(names) == 4
    for name in names:
        cat, idx = name.split("_")
        assert cat in ("um", "umm", "uu") and len(idx) == 6
        for rel in (f"depth_u16/{name}.png", f"gt_image_2/{cat}_road_{idx}.png", f"calib/{name}.txt",
                    f"normal_gt/{name}.npy", f"meta/{name}.json"):
            assert (split / rel).is_file(), rel
        n = np.load(split / "normal_gt" / f"{name}.npy")
        assert n.shape == (64, 208, 3) and n.dtype == np.float32
        assert read_rgb(split / "image_2" / f"{name}.png").shape == (64, 208, 3)
    summary = json.loads((split / "scenes.json").read_text())
    assert [f["name"] for f in summary["frames"]] == names or \
        sorted(f["name"] for f in summary["frames"]) == names
    assert summary["config"]["size"] == [208, 64]


def test_same_seed_gives_identical_files_also_in_parallel(dataset, tmp_path):
    write_dataset(tmp_path / "again", 4, seed=3, config=CONFIG, progress=False, workers=2)
    assert _files(dataset) == _files(tmp_path / "again")
    write_dataset(tmp_path / "other", 4, seed=4, config=CONFIG, progress=False)
    a, b = _files(dataset), _files(tmp_path / "other")
    images = [k for k in a if k.startswith("training/image_2")]
    assert all(a[k] != b.get(k) for k in images)


def test_written_calib_maps_freespace_to_the_road_plane(dataset):
    split = dataset / "training"
    for calib_path in sorted((split / "calib").glob("*.txt")):
        name = calib_path.stem
        cat, idx = name.split("_")
        c = parse_calib(calib_path)
        K = c["P2"][:, :3]
        assert np.array_equal(c["R0_rect"], np.eye(3)) and np.all(c["P2"][:, 3] == 0)
        z = read_depth_u16(split / "depth_u16" / f"{name}.png").astype(np.float64)
        road, valid = read_gt(split / "gt_image_2" / f"{cat}_road_{idx}.png")
        assert valid.all() and road.any()
        v, u = np.nonzero(road)
        q = np.stack([(u - K[0, 2]) * z[v, u] / K[0, 0], (v - K[1, 2]) * z[v, u] / K[1, 1], z[v, u]], 1)
        keep = z[v, u] > 0  # depth_u16 holds no depth beyond 65.535 m
        p = q[keep] @ c["Tr_cam_to_road"][:, :3].T + c["Tr_cam_to_road"][:, 3]
        assert np.abs(p[:, 1]).max() < 1e-3
        meta = json.loads((split / "meta" / f"{name}.json").read_text())
        assert abs(c["Tr_cam_to_road"][1, 3] + meta["camera"]["height"]) < 1e-9


def test_bev_of_the_freespace_mask_is_the_road_region(tmp_path):
    from sneroadseg.kitti.bev import to_bev

    config = SceneConfig(size=(416, 128), obstacles=False)
    scene = sample_scene(8, config)
    scene.layout.a = 0.0  # straight: nothing beside the road can hide it, so all of it is visible
    frame = render(scene)
    calib = Calibration(P2=frame.calib["P2"], R0_rect=frame.calib["R0_rect"],
                        Tr_cam_to_road=frame.calib["Tr_cam_to_road"])
    calib.write(tmp_path / "c.txt")
    bev = to_bev(frame.freespace.astype(np.uint8) * 255, Calibration.from_file(tmp_path / "c.txt"))
    inside = to_bev(np.full(frame.freespace.shape, 255, np.uint8), calib) > 0
    # Which pixel each cell samples (the devkit's rule, docs/kitti.md: float32 centres, 1-based u, v), and where
    # that pixel's ray meets the road plane, computed here from the calib alone.
    X = (-10 + 0.025 + 0.05 * np.arange(400)).astype(np.float32).astype(np.float64)
    Z = (46 - 0.025 - 0.05 * np.arange(800)).astype(np.float32).astype(np.float64)
    XX, ZZ = np.meshgrid(X, Z)
    a, b, c = np.einsum("ij,jrc->irc", calib.road_to_image, np.stack([XX, ZZ, np.ones_like(XX)]))
    col, row = np.floor(a / c).astype(int) - 1, np.floor(b / c).astype(int) - 1
    K, tr = frame.K, frame.calib["Tr_cam_to_road"]
    ray = np.stack([(col - K[0, 2]) / K[0, 0], (row - K[1, 2]) / K[1, 1], np.ones(col.shape)], -1)
    ray_road = ray @ tr[:, :3].T
    t = -tr[1, 3] / ray_road[..., 1]
    ground = tr[:, 3] + t[..., None] * ray_road
    s = ground[..., 0] - scene.layout.centre(ground[..., 2])
    half = scene.layout.width / 2
    expected = np.abs(s) < half
    clear = inside & (np.abs(np.abs(s) - half) > 1e-6)
    assert inside.sum() > 50000 and (expected & inside).sum() > 20000
    assert np.array_equal((bev > 0)[clear], expected[clear])

def test_lidar_scans_are_written_with_their_calibration(tmp_path, monkeypatch):
    import sys
    import types

    def simulate_scan(scene, rng, range_noise=0.02):  # stands in for the dense-depth area's simulator
        pts = np.column_stack([rng.normal(size=(50, 3)), rng.uniform(size=50)]).astype(np.float32)
        return pts, np.hstack([np.eye(3), np.zeros((3, 1))])

    monkeypatch.setitem(sys.modules, "sneroadseg.synth.lidar",
                        types.SimpleNamespace(simulate_scan=simulate_scan))
    names = write_dataset(tmp_path, 1, seed=0, config=SceneConfig(size=(64, 32)), lidar=True, progress=False)
    split = tmp_path / "training"
    pts = np.fromfile(split / "velodyne" / f"{names[0]}.bin", "<f4").reshape(-1, 4)
    assert pts.shape == (50, 4)
    assert parse_calib(split / "calib" / f"{names[0]}.txt")["Tr_velo_to_cam"].shape == (3, 4)


def test_noisy_depth_is_written_and_ground_truth_stays_exact(tmp_path):
    config = SceneConfig(size=(208, 64), depth_noise="stereo+dropout")
    names = write_dataset(tmp_path, 1, seed=1, config=config, progress=False)
    frame = render(sample_scene((1, 0), config))
    z = read_depth_u16(tmp_path / "training" / "depth_u16" / f"{names[0]}.png")
    assert (z == 0).mean() > (frame.depth == 0).mean() + 0.02  # holes
    both = (z > 0) & (frame.depth > 0)
    assert np.abs(z[both] - frame.depth[both]).max() > 0.01    # noise
    n = np.load(tmp_path / "training" / "normal_gt" / f"{names[0]}.npy")
    assert np.array_equal(n, frame.normals)


def test_cli_writes_a_set(tmp_path, capsys):
    rc = main(["synth", "--out", str(tmp_path), "--count", "2", "--seed", "9", "--size", "96x32", "--quiet"])
    assert rc == 0
    assert len(list((tmp_path / "training" / "image_2").glob("*.png"))) == 2
    assert "wrote 2 frames" in capsys.readouterr().out
    # --paved-verges reaches the scenes: every road-level side paved.
    rc = main(["synth", "--out", str(tmp_path / "paved"), "--count", "6", "--seed", "9", "--size", "96x32",
               "--paved-verges", "1", "--quiet"])
    written = json.loads((tmp_path / "paved" / "training" / "scenes.json").read_text())
    sides = [s for frame in written["frames"] for s in frame["sides"]]
    assert rc == 0 and written["config"]["paved_verges"] == 1.0
    assert any(s["style"] == "road_level" for s in sides)
    assert all(s["verge"] == "sidewalk" for s in sides if s["style"] == "road_level")


@pytest.mark.parametrize("argv, message", [
    (["--count", "0"], "--count"),
    (["--count", "1", "--noise-coeff", "-1"], "noise_coeff"),
    (["--count", "1", "--size", "4x4"], "size"),
    (["--count", "1", "--paved-verges", "2"], "paved_verges"),
])
def test_cli_reports_bad_arguments(tmp_path, capsys, argv, message):
    assert main(["synth", "--out", str(tmp_path)] + argv) == 2
    assert message in capsys.readouterr().err


def test_cli_rejects_a_negative_seed(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:  # refused by the parser, as every --seed (cli/_args.py)
        main(["synth", "--out", str(tmp_path), "--count", "1", "--seed", "-2"])
    assert info.value.code == 2 and "--seed" in capsys.readouterr().err


def test_cli_rejects_a_malformed_size(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["synth", "--out", str(tmp_path), "--count", "1", "--size", "big"])
    assert "1242x375" in capsys.readouterr().err


def test_scene_size_has_a_limit():
    with pytest.raises(ValueError, match="limit"):
        SceneConfig(size=(99999, 99999))


def test_absurd_counts_sizes_and_workers_are_refused_before_rendering(tmp_path, capsys):
    """A count, size or worker count far beyond any machine is a one-line error, not a job list or frame
    that fills the memory."""
    from sneroadseg.cli import main
    from sneroadseg.synth import SceneConfig

    for argv, needle in ((["--count", "2147483648"], "--count"), (["--count", "1", "--workers", "2147483648"], "--workers"),
                         (["--count", "1", "--size", "99999x99999"], "limit")):
        rc = main(["synth", "--out", str(tmp_path / "s"), *argv, "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "s").exists()
    with pytest.raises(ValueError, match="limit"):
        SceneConfig(size=(99999, 99999))
