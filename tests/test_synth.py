"""Synthetic scenes: exact geometry, consistent labels, determinism, variety, API checks."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg.synth import SceneConfig, apply_depth_noise, pixel_rays, raycast, render, sample_scene
from sneroadseg.synth import geometry as g

SMALL = SceneConfig(size=(320, 96))


def _backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-projection z * ((u - u0)/fx, (v - v0)/fy, 1) of every pixel (zero-based u, v), float64, (H*W) x 3."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1).reshape(-1, 3)


def _residuals(scene, frame) -> np.ndarray:
    """Distance of each valid pixel's back-projected point to the surface its ray hit."""
    w, h = scene.config.size
    hits = scene.cast(np.zeros(3), pixel_rays(scene.K, (w, h)))
    assert np.array_equal(hits.hit, frame.valid.ravel())
    ok = np.nonzero(hits.hit)[0]
    p = scene.to_road(_backproject(frame.depth, frame.K)[ok])
    res = np.empty(ok.size)
    for k in np.unique(hits.prim[ok]):
        m = hits.prim[ok] == k
        res[m] = scene.primitives[k].residual(p[m], hits.part[ok][m])
    return res


def _road_normal_cam(scene) -> np.ndarray:
    return np.array([0.0, -1.0, 0.0]) @ scene.R  # road frame -> camera frame


@pytest.fixture(scope="module")
def frames():
    return [(s, render(s)) for s in (sample_scene(i, SMALL) for i in range(8))]


def test_every_pixel_lies_on_the_surface_it_hit(frames):
    for scene, frame in frames:
        assert frame.valid.mean() > 0.3
        assert _residuals(scene, frame).max() < 1e-4


def test_full_size_frame_is_exact_and_has_kitti_intrinsics():
    scene = sample_scene(11)
    frame = render(scene)
    assert frame.rgb.shape == (375, 1242, 3) and frame.rgb.dtype == np.uint8
    assert np.allclose(frame.K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    assert _residuals(scene, frame).max() < 1e-4
    assert frame.depth[~frame.valid].max(initial=0) == 0 and np.all(frame.depth[frame.valid] > 0)


def test_normals_face_the_camera_and_are_unit(frames):
    for scene, frame in frames:
        q = _backproject(frame.depth, frame.K)
        n = frame.normals.reshape(-1, 3).astype(np.float64)
        valid = frame.valid.ravel()
        assert np.all(np.einsum("ij,ij->i", n[valid], q[valid]) <= 0)
        assert np.allclose(np.linalg.norm(n[valid], axis=1), 1.0, atol=1e-6)
        assert np.all(n[~valid] == 0)


def test_planar_surfaces_have_constant_analytic_normals(frames):
    boxes = 0
    for scene, frame in frames:
        n = frame.normals.reshape(-1, 3)
        mat = frame.material.ravel()
        up = _road_normal_cam(scene).astype(np.float32)
        for m in (g.ROAD, g.SIDEWALK):
            sel = mat == m
            if sel.any():
                assert np.all(n[sel] == n[sel][0])          # constant, bit for bit
                assert np.abs(n[sel][0] - up).max() < 1e-6  # and the analytic one
        # Box faces (car bodies, cabins, axles): every normal is one of the box's six face normals.
        hits = scene.cast(np.zeros(3), pixel_rays(scene.K, scene.config.size))
        for k, prim in enumerate(scene.primitives):
            sel = hits.prim == k
            if isinstance(prim, g.Box) and sel.any():
                faces = np.concatenate([prim.rotation.T, -prim.rotation.T]) @ scene.R  # road -> camera
                dist = np.abs(n[sel][:, None, :] - faces[None].astype(np.float32)).max(axis=2)
                assert dist.min(axis=1).max() < 1e-6
                boxes += 1
    assert boxes >= 3
    # A straight road: its curbs and walls are planes too, with normal +-X of the road frame.
    scene = next(s for s in (sample_scene(i, SMALL) for i in range(40))
                 if s.layout.a == 0 and s.meta["edge_style"] == "curb")
    frame = render(scene)
    n = frame.normals.reshape(-1, 3)
    side = np.array([1.0, 0.0, -scene.layout.b]) / np.hypot(1.0, scene.layout.b) @ scene.R
    for m in (g.CURB, g.WALL):
        sel = frame.material.ravel() == m
        if sel.any():
            assert np.abs(np.abs(n[sel] @ side) - 1).max() < 1e-6


def test_sne_plus_recovers_the_road_normal_on_exact_depth(frames):
    from scipy.ndimage import binary_erosion

    from sneroadseg.normals import angular_error_map, sne_plus
    for scene, frame in frames[:4]:
        patch = binary_erosion(frame.freespace, np.ones((3, 3), bool))  # whole 3x3 window on the road
        err = angular_error_map(sne_plus(frame.depth, frame.K), frame.normals, mask=patch)
        assert patch.sum() > 1000
        assert np.nanmax(err) < 1e-3


def test_freespace_is_the_road_surface_only(frames):
    for scene, frame in frames:
        p = scene.to_road(_backproject(frame.depth, frame.K))
        fs = frame.freespace.ravel()
        assert fs.any()
        assert np.abs(p[fs, 1]).max() < 1e-3                                  # on Y = 0
        assert np.abs(scene.layout.lateral(p[fs])).max() < scene.layout.width / 2 + 1e-6
        n = frame.normals.reshape(-1, 3)
        assert np.abs(n[fs] - _road_normal_cam(scene)).max() < 1e-6
        # Conversely: a visible point on the road plane, inside the road, facing up, is freespace.
        valid = frame.valid.ravel()
        on_road = valid & (np.abs(p[:, 1]) < 1e-6) & \
            (np.abs(scene.layout.lateral(p)) < scene.layout.width / 2 - 1e-6) & \
            (np.abs(n - _road_normal_cam(scene)).max(1) < 1e-6)
        assert np.array_equal(on_road, on_road & fs)


def test_texture_only_edges_share_the_road_plane():
    scene = next(s for s in (sample_scene(i, SMALL) for i in range(40)) if s.meta["edge_style"] == "road_level")
    frame = render(scene)
    n = frame.normals.reshape(-1, 3)
    verge = np.isin(frame.material.ravel(), [g.GRASS, g.GRAVEL])
    assert verge.any()
    assert np.abs(n[verge] - _road_normal_cam(scene)).max() < 1e-6  # geometry cannot tell them apart
    assert not frame.freespace.ravel()[verge].any()


def test_paved_verges_are_flat_like_the_road_and_not_road():
    paved = SceneConfig(size=SMALL.size, paved_verges=1.0)
    seed = next(i for i in range(40) if sample_scene(i, SMALL).meta["edge_style"] == "road_level")
    plain, scene = sample_scene(seed, SMALL), sample_scene(seed, paved)
    # A stream of its own: only the verges change.
    assert {k: v for k, v in plain.meta.items() if k != "sides"} == {k: v for k, v in scene.meta.items() if k != "sides"}
    for a, b in zip(plain.meta["sides"], scene.meta["sides"]):
        assert b["verge"] == ("sidewalk" if b["style"] == "road_level" else a["verge"])
        assert {k: v for k, v in a.items() if k != "verge"} == {k: v for k, v in b.items() if k != "verge"}
    frame = render(scene)
    n, mat = frame.normals.reshape(-1, 3), frame.material.ravel()
    p = scene.to_road(_backproject(frame.depth, frame.K))
    at_grade = (mat == g.SIDEWALK) & (np.abs(p[:, 1]) < 1e-6)
    assert at_grade.sum() > 100
    assert np.abs(n[at_grade] - _road_normal_cam(scene)).max() < 1e-6  # geometry cannot tell them apart
    assert not frame.freespace.ravel()[at_grade].any()
    assert sample_scene(seed, SceneConfig(size=SMALL.size, paved_verges=0.0)).meta == plain.meta
    for bad in (-0.1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="paved_verges"):
            SceneConfig(paved_verges=bad)


def test_same_seed_same_frame_and_different_seeds_differ():
    a, b = render(sample_scene(5, SMALL)), render(sample_scene(5, SMALL))
    for field in ("rgb", "depth", "normals", "freespace", "valid"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert a.meta == b.meta
    c = render(sample_scene(6, SMALL))
    assert not np.array_equal(a.rgb, c.rgb) and not np.array_equal(a.depth, c.depth)


def test_culling_never_changes_a_hit(monkeypatch):
    scene = sample_scene(2, SMALL)
    d = pixel_rays(scene.K, scene.config.size)
    fast = scene.cast(np.zeros(3), d)
    rng = np.random.default_rng(0)
    origins = rng.normal(0, 0.3, (d.shape[0], 3))
    fast_o = scene.cast(origins, d)
    monkeypatch.setattr(raycast.RayBlocks, "touching",
                        lambda self, spheres: np.ones((len(spheres), len(self.axis)), bool))
    slow = scene.cast(np.zeros(3), d)
    slow_o = scene.cast(origins, d)
    for x, y in ((fast, slow), (fast_o, slow_o)):
        assert np.array_equal(x.t, y.t) and np.array_equal(x.prim, y.prim)
        assert np.array_equal(x.normal, y.normal) and np.array_equal(x.material, y.material)


def test_cast_from_a_lidar_position_all_around():
    scene = sample_scene(4, SMALL)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20000, 3))
    d[:, 1] = np.abs(d[:, 1]) * 0.3  # mostly level and downwards, like a LiDAR
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([0.0, -0.08, -0.3])
    hits = scene.cast(o, d)
    ok = hits.hit
    assert ok.mean() > 0.5 and (d[ok, 2] < 0).any()  # the world continues behind the camera
    assert np.allclose(hits.point[ok], o + hits.t[ok, None] * d[ok])
    assert np.all(np.einsum("ij,ij->i", hits.normal[ok], d[ok]) <= 0)
    assert np.all(np.isinf(hits.t[~ok])) and np.all(hits.material[~ok] == g.SKY)
    assert np.array_equal(hits.freespace, hits.material == g.ROAD)


def test_set_statistics_show_the_variety_that_matters():
    metas = [sample_scene(i, SMALL).meta for i in range(80)]
    style = [m["edge_style"] for m in metas]
    curb = np.mean([s in ("curb", "mixed") for s in style])
    road_level = np.mean([s == "road_level" for s in style])
    on_road = np.mean([m["obstacles_on_road"] > 0 for m in metas])
    assert curb > 0.3 and road_level > 0.2 and on_road > 0.3
    sun = np.array([m["sun_elevation_deg"] for m in metas])
    assert sun.min() < 20 and sun.max() > 55
    fog = np.array([m["fog_density"] for m in metas])
    assert (fog < 0.003).mean() > 0.2 and (fog > 0.015).mean() > 0.08
    bright = np.array([m["brightness"] for m in metas])
    assert bright.max() / bright.min() > 1.5
    curv = np.array([m["road"]["curvature"] for m in metas])
    assert (curv == 0).mean() > 0.2 and (np.abs(curv) > 1 / 300).mean() > 0.2
    cats = {m["category"] for m in metas}
    assert cats == {"um", "umm", "uu"}
    widths = [m["road"]["width"] for m in metas]
    assert min(widths) >= 6 and max(widths) <= 14


def test_stereo_noise_grows_with_z_squared_and_dropout_makes_holes():
    z = np.concatenate([np.full((200, 200), 10.0), np.full((200, 200), 20.0)], axis=1).astype(np.float32)
    noisy = apply_depth_noise(z, "stereo", np.random.default_rng(0), coeff=0.002)
    s10, s20 = (noisy - z)[:, :200].std(), (noisy - z)[:, 200:].std()
    assert abs(s10 - 0.2) < 0.01 and abs(s20 / s10 - 4.0) < 0.2
    holes = apply_depth_noise(z, "dropout", np.random.default_rng(0), hole_fraction=0.05, max_range=15.0)
    assert np.all(holes[:, 200:] == 0)  # beyond max_range
    assert 0.03 < np.mean(holes[:, :200] == 0) < 0.12
    kept = holes > 0
    assert np.array_equal(holes[kept], z[kept])
    again = apply_depth_noise(z, "stereo+dropout", np.random.default_rng(3))
    assert np.array_equal(again, apply_depth_noise(z, "stereo+dropout", np.random.default_rng(3)))
    assert np.array_equal(apply_depth_noise(z, "none"), z)


@pytest.mark.parametrize("kwargs", [dict(size=(4, 4)), dict(size=(100,)), dict(depth_noise="gauss"),
                                    dict(noise_coeff=-1.0), dict(hole_fraction=1.0),
                                    dict(max_range=float("nan"))])
def test_bad_config_raises_value_error(kwargs):
    with pytest.raises(ValueError):
        SceneConfig(**kwargs)


def test_bad_arguments_raise_value_error():
    scene = sample_scene(0, SceneConfig(size=(32, 16)))
    with pytest.raises(ValueError, match="directions"):
        scene.cast(np.zeros(3), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="origins"):
        scene.cast(np.zeros((2, 3)), np.ones((5, 3)))
    with pytest.raises(ValueError, match="finite"):
        scene.cast(np.zeros(3), np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="non-zero"):
        scene.cast(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="direction"):
        scene.occluded(np.zeros((2, 3)), np.zeros(3))
    empty = scene.cast(np.zeros(3), np.zeros((0, 3)))
    assert empty.t.shape == (0,) and empty.point.shape == (0, 3)
    assert scene.occluded(np.zeros((0, 3)), np.array([0.0, -1.0, 0.0])).shape == (0,)
    with pytest.raises(ValueError, match="depth"):
        apply_depth_noise(np.zeros(5), "none")
    with pytest.raises(ValueError, match="model"):
        apply_depth_noise(np.ones((2, 2)), "lidar", np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        apply_depth_noise(np.ones((2, 2)), "stereo")
    with pytest.raises(ValueError, match="scene"):
        render("not a scene")
    with pytest.raises(ValueError, match="config"):
        sample_scene(0, {"size": (32, 16)})


def _road_as_pieces(road):
    """The same road built from generic primitives, each intersected on its own (brute force)."""
    L, half = road.layout, road.layout.width / 2
    pieces = [g.PlaneY(material=0, y0=0.0,
                       keep=lambda p: road._in_z(p[:, 2]) & (np.abs(L.lateral(p)) < L.s_far)
                       & ~road._raised_at(L.lateral(p)))]
    parts = [0]
    for j, side in enumerate(road.sides):
        if side.raised:
            sg = side.sign
            pieces.append(g.PlaneY(material=0, y0=-side.curb, keep=lambda p, sg=sg: road._in_z(p[:, 2])
                                   & (sg * L.lateral(p) >= half) & (sg * L.lateral(p) < L.s_far)))
            pieces.append(g.LateralSurface(material=0, layout=L, s0=sg * half, y_top=-side.curb, y_bottom=0.0,
                                           z_lo=road.z_lo, z_hi=L.z_far))
            parts += [1 + j, 3 + j]
    for k, (sg, z0, z1, height, _) in enumerate(road.segments):
        side = road.sides[0 if sg < 0 else 1]
        pieces.append(g.LateralSurface(material=0, layout=L, s0=sg * side.wall, y_top=side.base - height,
                                       y_bottom=side.base, z_lo=z0, z_hi=z1))
        parts.append(5 + k)
    return pieces, np.array(parts)


def test_road_surface_equals_its_pieces_intersected_one_by_one():
    rng = np.random.default_rng(7)
    checked = 0
    for seed in range(40):
        scene = sample_scene(seed, SMALL)
        road = scene.primitives[0]
        if not any(s.raised for s in road.sides) or not road.segments:
            continue
        pieces, parts = _road_as_pieces(road)
        cam = np.zeros((1, 3)) @ scene.R.T + scene.T
        d_cam = pixel_rays(scene.K, SMALL.size) @ scene.R.T
        o_rand = rng.uniform([-8, -3, -5], [8, 0.05, 60], (20000, 3))  # above, on and just below the road
        d_rand = rng.normal(size=(20000, 3))
        for o, d in ((cam, d_cam), (o_rand, d_rand)):
            t, part = road.intersect(o, d, 1e-9)
            ref = raycast.cast_primitives(pieces, o, d, 1e-9)
            assert np.array_equal(np.isfinite(t), ref.hit)
            hit = ref.hit
            assert np.allclose(t[hit], ref.t[hit], rtol=1e-9, atol=1e-9)
            assert np.array_equal(part[hit], parts[ref.prim[hit]])
        checked += 1
        if checked == 4:
            break
    assert checked == 4
