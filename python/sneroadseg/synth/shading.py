"""Light transport of a frame: sun + ambient Lambertian shading, cast shadows, sky, haze and fog.

The model is deliberately simple (no interreflection): radiance =
albedo * (ambient + sun * max(0, n.l) * visible), where ``visible`` comes
from a shadow ray per lit pixel cast through :meth:`Scene.cast` (the same
geometry as the image). Haze and fog attenuate with the distance ``r`` along
the ray, ``c * exp(-k r) + fog * (1 - exp(-k r))``; the sky fades to the
fog colour with the same density. Gamma 2 (a square root) maps linear light
to 8 bits.

>>> import numpy as np
>>> to_srgb8(np.array([[0.0, 0.25, 1.0]], np.float32)).tolist()
[[0, 128, 255]]
"""
from __future__ import annotations

import numpy as np

from .geometry import dot
from .raycast import Hits


def sun_visibility(scene, hits: Hits, lit: np.ndarray, sun_cam: np.ndarray) -> np.ndarray:
    """1 where the sun is visible from the hit point of each ray in ``lit`` (indices), else 0."""
    vis = np.zeros(len(lit), np.float32)
    if lit.size == 0:
        return vis
    p, n = hits.point[lit], hits.normal[lit]
    # Offset along the normal, growing with distance, so the ray does not re-hit its own surface.
    eps = 1e-4 + 1e-6 * np.abs(p[:, 2:3])
    vis[~scene.occluded(p + eps * n, sun_cam)] = 1.0
    return vis


def sky(scene, d_cam: np.ndarray) -> np.ndarray:
    """Sky radiance (linear RGB, float32) for camera-frame ray directions."""
    light = scene.light
    dn = d_cam / np.linalg.norm(d_cam, axis=1, keepdims=True)
    up = light.up @ scene.R  # road -> camera frame
    e = np.clip(dot(dn, up), 0.0, 1.0).astype(np.float32)
    col = light.horizon + (light.zenith - light.horizon) * np.sqrt(e)[:, None]
    sun_cam = light.sun @ scene.R
    glow = np.clip(dot(dn, sun_cam), 0.0, 1.0).astype(np.float32) ** 48
    col = col + 0.35 * glow[:, None] * light.sun_color / 2.2
    fade = np.float32(min(1.0, light.fog_density * 40.0))
    return (col * (1 - fade) + light.fog_color * fade).astype(np.float32)


def shade(scene, hits: Hits, d_cam: np.ndarray, albedo: np.ndarray) -> np.ndarray:
    """Linear radiance ``n x 3`` (float32): shaded surfaces where ``hits.hit``, sky elsewhere.

    Computed densely over all rays (most of them hit), then the sky is put in.
    """
    light = scene.light
    sun_cam = light.sun @ scene.R
    ndl = dot(hits.normal, sun_cam).astype(np.float32)  # 0 for misses: their normal is 0
    lit = np.nonzero(ndl > 0)[0]
    direct = np.zeros(len(d_cam), np.float32)
    direct[lit] = ndl[lit] * sun_visibility(scene, hits, lit, sun_cam)
    out = albedo * (light.ambient.astype(np.float32) + direct[:, None] * light.sun_color.astype(np.float32))
    if light.fog_density > 0:
        r = np.where(hits.hit, hits.t, 0.0) * np.sqrt(dot(d_cam * d_cam, (1.0, 1.0, 1.0)))
        trans = np.exp(-np.float32(light.fog_density) * r.astype(np.float32))[:, None]
        out = out * trans + light.fog_color.astype(np.float32) * (1 - trans)
    miss = np.nonzero(~hits.hit)[0]
    if miss.size:
        out[miss] = sky(scene, d_cam[miss])
    return out.astype(np.float32, copy=False)


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] to 8 bits with gamma 2 (clipped)."""
    return np.rint(np.sqrt(np.clip(linear, 0.0, 1.0)) * 255.0).astype(np.uint8)
