"""The LiDAR simulator on synthetic scenes: projection onto exact depth, densification accuracy, SNE+."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg.depth import densify, project_points
from sneroadseg.depth.reference import griddata_reference
from sneroadseg.synth import SceneConfig, render, sample_scene
from sneroadseg.synth.lidar import beam_elevations, simulate_scan

NOISE = 0.02


@pytest.fixture(scope="module")
def frame():
    return render(sample_scene(1, SceneConfig()))


def _scan(frame, noise, dropout, seed=1):
    scene = sample_scene(1, SceneConfig())
    pts, tr = simulate_scan(scene, np.random.default_rng(seed), azimuth_range=(-50, 50),
                            range_noise=noise, dropout=dropout)
    calib = dict(frame.calib, Tr_velo_to_cam=tr)
    return pts, tr, project_points(pts, calib, frame.depth.shape)


@pytest.fixture(scope="module")
def exact_scan(frame):
    return _scan(frame, 0.0, 0.0)


@pytest.fixture(scope="module")
def noisy_scan(frame):
    return _scan(frame, NOISE, 0.03)


def _expected_depth(frame, u, v):
    """Exact depth at sub-pixel (u, v): bilinear in 1/z (exact on planes) where the 2x2 pixels
    around the point see one smooth surface; NaN elsewhere (depth edges, sky)."""
    c0, r0 = np.floor(u).astype(int), np.floor(v).astype(int)
    h, w = frame.depth.shape
    ok = (c0 >= 0) & (r0 >= 0) & (c0 + 1 < w) & (r0 + 1 < h)
    c0, r0 = np.where(ok, c0, 0), np.where(ok, r0, 0)
    zs = np.stack([frame.depth[r0 + i, c0 + j] for i in (0, 1) for j in (0, 1)]).astype(np.float64)
    ms = np.stack([frame.material[r0 + i, c0 + j] for i in (0, 1) for j in (0, 1)])
    ok &= np.all(zs > 0, axis=0) & np.all(ms == ms[0], axis=0) & (zs.max(0) < 1.05 * zs.min(0))
    fu, fv = u - c0, v - r0
    wts = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    inv = np.sum(wts / np.where(zs > 0, zs, 1.0), axis=0)
    return np.where(ok, 1.0 / inv, np.nan)


def test_beam_layout_is_hdl64_like():
    e = beam_elevations()
    assert len(e) == 64 and e[0] == 2.0 and e[-1] == pytest.approx(-24.8)
    assert np.all(np.diff(e) < 0)
    assert np.diff(e)[:31] == pytest.approx(np.full(31, -(2 + 8.33) / 31))    # upper block: 1/3 deg
    assert e[31] - e[32] == pytest.approx(0.5, abs=0.01)


def test_scan_is_in_the_lidar_frame_and_deterministic(frame, exact_scan):
    pts, tr, _ = exact_scan
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    # Ranges and elevations: every return lies on one of the beams.
    r = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
    elev = np.degrees(np.arcsin(pts[:, 2] / r))
    beams = beam_elevations()
    assert np.abs(elev[:, None] - beams[None, :]).min(axis=1).max() < 1e-3
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    # Mounted like KITTI's: ~8 cm above and ~27 cm behind camera 2, axes permuted.
    assert tr[:, 3] == pytest.approx([0.06, -0.08, -0.27])
    np.testing.assert_allclose(tr[:, :3], [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=0.05)
    again, tr2, _ = _scan(frame, 0.0, 0.0)
    assert again.tobytes() == pts.tobytes() and np.array_equal(tr, tr2)


def test_exact_scan_projects_onto_matching_exact_depth(frame, exact_scan):
    _, _, p = exact_scan
    assert p.z.size > 15000                         # a 64-beam scan: ~20k points in a KITTI image
    want = _expected_depth(frame, p.u, p.v)
    ok = np.isfinite(want)
    assert ok.mean() > 0.9
    err = np.abs(p.z[ok] - want[ok])
    assert np.median(err) < 1e-4 and np.quantile(err, 0.99) < 0.01


def test_noisy_scan_matches_exact_depth_within_the_range_noise(frame, noisy_scan):
    _, _, p = noisy_scan
    want = _expected_depth(frame, p.u, p.v)
    ok = np.isfinite(want)
    err = p.z[ok] - want[ok]
    # Depth noise is the range noise times the ray's cosine with the optical axis (<= 1).
    # Robust statistics: ~1 % of returns see past an edge that the camera,
    # 27 cm ahead and 8 cm lower, does not (parallax), in exact scans too.
    assert abs(np.median(err)) < 0.002
    sigma = 1.4826 * np.median(np.abs(err - np.median(err)))
    assert 0.6 * NOISE < sigma < 1.1 * NOISE
    assert np.mean(np.abs(err) < 3 * NOISE) > 0.97


def _mae(depth, exact, mask):
    return float(np.mean(np.abs(depth[mask] - exact[mask])))


def test_linear_is_as_accurate_as_griddata(frame, noisy_scan):
    _, _, p = noisy_scan
    shape = frame.depth.shape
    exact = frame.depth
    ours_full = densify(p.u, p.v, p.z, shape, top_window=None)        # griddata's coverage
    ours = densify(p.u, p.v, p.z, shape)                              # default: top clip
    ref = griddata_reference(p.u, p.v, p.z, shape)
    m_ref = (ref > 0) & (exact > 0)
    m_full = (ours_full > 0) & (exact > 0)
    assert abs(m_full.sum() - m_ref.sum()) <= 0.0005 * m_ref.sum()
    assert _mae(ours_full, exact, m_full) <= 1.01 * _mae(ref, exact, m_ref)
    common = (ours > 0) & m_ref
    assert _mae(ours, exact, common) <= 1.01 * _mae(ref, exact, common)
    # The top clip removes only pixels whose depth griddata guessed badly.
    m_ours = (ours > 0) & (exact > 0)
    assert m_ours.sum() > 0.95 * m_ref.sum()
    assert _mae(ours, exact, m_ours) < _mae(ref, exact, m_ref)


def test_sne_plus_on_densified_depth_keeps_road_normals(frame, exact_scan, noisy_scan):
    from sneroadseg.normals import angular_error, sne_plus

    shape = frame.depth.shape
    errs = {}
    for name, (_, _, p) in (("exact", exact_scan), ("noisy", noisy_scan)):
        d = densify(p.u, p.v, p.z, shape)
        road = frame.freespace & (d > 0)
        assert road.sum() > 0.8 * frame.freespace.sum()
        errs[name] = angular_error(sne_plus(d, frame.K), frame.normals, mask=road)
    # Measured: ~1.7 deg from exact ranges, ~8 deg with 2 cm range noise
    # (SNE+'s 3x3 window spans 1-3 cm on the road: the noise dominates).
    assert errs["exact"] < 3.0
    assert errs["noisy"] < 12.0


def test_scene_config_sets_the_lidar_range_noise(tmp_path) -> None:
    from sneroadseg import io as sio
    from sneroadseg.synth import SceneConfig, write_dataset

    depths = {}
    for noise in (0.02, 0.0):
        root = tmp_path / f"n{noise}"
        write_dataset(root, 1, 4, SceneConfig(size=(160, 48), depth_noise="lidar", lidar_range_noise=noise),
                      progress=False)
        (png,) = sorted((root / "training" / "depth_u16").glob("*.png"))
        depths[noise] = sio.read_depth_u16(png)
    exact_like, noisy = depths[0.0], depths[0.02]
    both = (exact_like > 0) & (noisy > 0)
    assert both.mean() > 0.3 and np.abs(noisy[both] - exact_like[both]).mean() > 0.002
    for bad in (-0.01, float("nan"), True, 2.0):
        with pytest.raises(ValueError, match="lidar_range_noise"):
            SceneConfig(lidar_range_noise=bad)
