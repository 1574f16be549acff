"""Render a :class:`Scene` into a :class:`Frame`: image, exact depth, normals and labels.

One ray per pixel through the pixel's centre as the project defines it:
pixel ``(u, v)`` (zero-based) looks along ``((u - u0) / fx, (v - v0) / fy, 1)``.
With ``d_z = 1`` the ray parameter of a hit *is* its z-depth, so back-
projecting ``depth`` with ``K`` (surface_normals.md) lands on the surface hit.

>>> from sneroadseg.synth import SceneConfig, sample_scene
>>> f = render(sample_scene(0, SceneConfig(size=(104, 32))))
>>> f.rgb.shape, f.depth.dtype, bool(f.freespace.any())
((32, 104, 3), dtype('float32'), True)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene
from .shading import shade, to_srgb8
from .textures import albedo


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
    calib: dict            # P2 (3x4), R0_rect (3x3), Tr_cam_to_road (3x4)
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
    """KITTI calib matrices: ``P2 = [K | 0]``, ``R0_rect = I``, ``Tr_cam_to_road = [R | T]``."""
    return {"P2": np.hstack([scene.K, np.zeros((3, 1))]), "R0_rect": np.eye(3),
            "Tr_cam_to_road": scene.tr_cam_to_road}


def render(scene: Scene) -> Frame:
    """Ray-cast ``scene`` at its config's size (see the module docstring).

    The RGB image carries a little sensor noise drawn from the scene's own
    seed, so the whole frame is a pure function of the scene.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a synth.Scene, got {type(scene).__name__}")
    w, h = scene.config.size
    d = pixel_rays(scene.K, (w, h))
    hits = scene.cast(np.zeros(3), d)
    valid = hits.hit
    idx = np.nonzero(valid)[0]
    alb = np.zeros((len(d), 3), np.float32)
    if idx.size:
        alb[idx] = albedo(hits.local_point[idx], hits.material[idx], hits.tint[idx], scene)
    radiance = shade(scene, hits, d, alb)
    rng = np.random.default_rng(scene.looks["sensor_seed"])
    radiance += rng.standard_normal(radiance.shape, np.float32) * np.float32(0.004)
    rgb = to_srgb8(radiance).reshape(h, w, 3)
    depth = np.where(valid, hits.point[:, 2], 0.0).astype(np.float32).reshape(h, w)
    normals = hits.normal.astype(np.float32).reshape(h, w, 3)
    material = hits.material.reshape(h, w)
    meta = dict(scene.meta)
    meta["freespace_fraction"] = float(hits.freespace.mean())
    meta["sky_fraction"] = float(1.0 - valid.mean())
    return Frame(rgb=rgb, depth=depth, normals=normals, freespace=hits.freespace.reshape(h, w),
                 valid=valid.reshape(h, w), material=material, K=scene.K.copy(),
                 calib=calib_of(scene), meta=meta)


__all__ = ["Frame", "render", "pixel_rays", "calib_of"]
