"""Render a :class:`Scene` into a :class:`Frame`: image, exact depth, normals and labels.

One ray per pixel through the pixel's centre as the project defines it:
pixel ``(u, v)`` (zero-based) looks along ``((u - u0) / fx, (v - v0) / fy, 1)``.
With ``d_z = 1`` the ray parameter of a hit *is* its z-depth, so back-
projecting ``depth`` with ``K`` (``z * ((u - u0) / fx, (v - v0) / fy, 1)``) lands on the surface hit.

>>> from sneroadseg.synth import SceneConfig, sample_scene
>>> f = render(sample_scene(0, SceneConfig(size=(104, 32))))
>>> f.rgb.shape, f.depth.dtype, bool(f.freespace.any())
((32, 104, 3), dtype('float32'), True)

A stereo rig as KITTI's: camera 3 sits :data:`STEREO_BASELINE` to the right
of camera 2 (the rendered frame), same intrinsics and orientation (a
rectified pair); :func:`render_right` renders its image of the same scene,
so a left pixel's disparity is exactly ``fx * B / depth``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import Hits
from .scene import Scene
from .shading import shade, to_srgb8
from .textures import albedo

#: Baseline of the synthetic stereo rig (m): KITTI's colour cameras 2 and 3 sit about 0.54 m apart.
STEREO_BASELINE = 0.54


@dataclass
class Frame:
    """A rendered frame. Arrays are ``H x W`` (``x 3``); depth and normals are 0 where ``~valid``."""

    rgb: np.ndarray        # uint8 H x W x 3
    depth: np.ndarray      # float32 z (m), exact, 0 for sky
    normals: np.ndarray    # float32 unit normals, camera frame, facing the camera; 0 for sky
    freespace: np.ndarray  # bool, drivable road surface
    valid: np.ndarray      # bool, pixels that see a surface
    material: np.ndarray   # int8 material ids (see synth.geometry)
    K: np.ndarray          # 3 x 3 float64
    calib: dict            # P2, P3 (3x4), R0_rect (3x3), Tr_cam_to_road (3x4)
    meta: dict


def pixel_rays(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Camera-frame ray directions ``(H*W) x 3``, row-major, with ``d_z = 1``."""
    w, h = size
    u = (np.arange(w) - K[0, 2]) / K[0, 0]
    v = (np.arange(h) - K[1, 2]) / K[1, 1]
    d = np.empty((h, w, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    return d.reshape(-1, 3)


def calib_of(scene: Scene) -> dict[str, np.ndarray]:
    """KITTI calib matrices: ``P2 = [K | 0]``, ``P3 = K [I | -B e_x]``, ``R0_rect = I``, ``Tr_cam_to_road = [R | T]``.

    ``P3[0, 3] = -fx B``: camera 3 is :data:`STEREO_BASELINE` to the right (as in KITTI's files).
    """
    return {"P2": np.hstack([scene.K, np.zeros((3, 1))]),
            "P3": scene.K @ np.hstack([np.eye(3), [[-STEREO_BASELINE], [0.0], [0.0]]]),
            "R0_rect": np.eye(3), "Tr_cam_to_road": scene.tr_cam_to_road}


def _image(scene: Scene, origin: np.ndarray, noise_seed) -> tuple[np.ndarray, np.ndarray, Hits]:
    """``(rgb, rays, hits)`` of the camera at ``origin`` (camera-2 frame, same orientation and K)."""
    w, h = scene.config.size
    d = pixel_rays(scene.K, (w, h))
    hits = scene.cast(origin, d)
    idx = np.nonzero(hits.hit)[0]
    alb = np.zeros((len(d), 3), np.float32)
    if idx.size:
        assert hits.local_point is not None and hits.tint is not None  # Scene.cast fills both
        alb[idx] = albedo(hits.local_point[idx], hits.material[idx], hits.tint[idx], scene)
    radiance = shade(scene, hits, d, alb)
    rng = np.random.default_rng(noise_seed)
    radiance += rng.standard_normal(radiance.shape, np.float32) * np.float32(0.004)
    return to_srgb8(radiance).reshape(h, w, 3), d, hits


def render(scene: Scene) -> Frame:
    """Ray-cast ``scene`` at its config's size (see the module docstring).

    The RGB image carries a little sensor noise drawn from the scene's own
    seed, so the whole frame is a pure function of the scene.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a synth.Scene, got {type(scene).__name__}")
    w, h = scene.config.size
    rgb, d, hits = _image(scene, np.zeros(3), scene.looks["sensor_seed"])
    valid = hits.hit
    depth = np.where(valid, hits.point[:, 2], 0.0).astype(np.float32).reshape(h, w)
    normals = hits.normal.astype(np.float32).reshape(h, w, 3)
    material = hits.material.reshape(h, w)
    meta = dict(scene.meta)
    meta["freespace_fraction"] = float(hits.freespace.mean())
    meta["sky_fraction"] = float(1.0 - valid.mean())
    return Frame(rgb=rgb, depth=depth, normals=normals, freespace=hits.freespace.reshape(h, w),
                 valid=valid.reshape(h, w), material=material, K=scene.K.copy(),
                 calib=calib_of(scene), meta=meta)


def render_right(scene: Scene) -> np.ndarray:
    """The image (``H x W x 3`` uint8) of the right camera of the stereo rig (camera 3).

    Same scene, light and sensor model as :func:`render`, the camera moved
    :data:`STEREO_BASELINE` along +x; its sensor noise is drawn independently
    (from the scene's seed).

    >>> from sneroadseg.synth import SceneConfig, sample_scene
    >>> render_right(sample_scene(0, SceneConfig(size=(104, 32)))).shape
    (32, 104, 3)
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a synth.Scene, got {type(scene).__name__}")
    rgb, _, _ = _image(scene, np.array([STEREO_BASELINE, 0.0, 0.0]), [scene.looks["sensor_seed"], 3])
    return rgb


__all__ = ["Frame", "render", "render_right", "pixel_rays", "calib_of", "STEREO_BASELINE"]
