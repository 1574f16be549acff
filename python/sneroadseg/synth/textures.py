"""Procedural textures: the albedo (linear RGB) of each material at road-frame points.

Everything is a pure function of the point, the material's parameters in
``scene.looks`` and an integer seed, built on a hashed lattice
(:func:`hash01`) and smooth value noise (:func:`value_noise`), so textures
are deterministic and stick to the surface (they do not swim with the camera).

>>> import numpy as np
>>> x = np.array([0.25, 3.7]); y = np.array([1.5, -2.0])
>>> bool(np.all(value_noise(x, y, 1) == value_noise(x, y, 1)))
True
"""
from __future__ import annotations

import numpy as np

from . import geometry as g

_M32 = np.int64(0xFFFFFFFF)


def hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A well-mixed hash of integer lattice points, as float32 in [0, 1)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (int(seed) * 83492791)
    h &= _M32
    h = ((h ^ (h >> 15)) * 0x2C1B3C6D) & _M32
    h = ((h ^ (h >> 12)) * 0x297A2D39) & _M32
    h ^= h >> 15
    return (h & 0xFFFFFF).astype(np.float32) * np.float32(1.0 / (1 << 24))


def value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1): lattice hashes blended with a smoothstep."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    ix, iy = x0.astype(np.int64), y0.astype(np.int64)
    a, b = hash01(ix, iy, seed), hash01(ix + 1, iy, seed)
    c, d = hash01(ix, iy + 1, seed), hash01(ix + 1, iy + 1, seed)
    top = a + (b - a) * fx
    return top + (c + (d - c) * fx - top) * fy


def _grey(v: np.ndarray) -> np.ndarray:
    return np.repeat(v[:, None], 3, axis=1)


def _frac(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x)


def _road(p, scene, seed):
    looks, L = scene.looks, scene.layout
    x, z = p[:, 0], p[:, 2]
    fine = value_noise(x * 7.0, z * 7.0, seed)
    patch = value_noise(x * 0.35, z * 0.35, seed + 1)
    grain = hash01(np.floor(x * 40), np.floor(z * 40), seed + 2)
    tone = looks["asphalt"] * (0.72 + 0.22 * fine + 0.3 * patch + 0.12 * grain)
    col = _grey(tone)
    col[:, 0] *= 1 + looks["asphalt_warm"]
    lanes = looks["marking_lanes"]
    if lanes:
        s = L.lateral(p)
        half, lane_w = L.width / 2, L.width / lanes
        edge = np.abs(np.abs(s) - (half - 0.3)) < 0.06
        mark = edge
        dashed = _frac(z / 9.0) < 1.0 / 3.0
        for k in range(1, lanes):
            mark = mark | ((np.abs(s - (-half + k * lane_w)) < 0.075) & dashed)
        paint = 0.75 * (0.85 + 0.15 * fine)
        col[mark] = _grey(paint[mark])
    return col


def _verge(p, scene, seed, base):
    x, z = p[:, 0], p[:, 2]
    n = value_noise(x * 3.0, z * 3.0, seed) * 0.6 + value_noise(x * 0.5, z * 0.5, seed + 1) * 0.4
    grain = hash01(np.floor(x * 30), np.floor(z * 30), seed + 2)
    return np.asarray(base, np.float32) * (0.55 + 0.6 * n + 0.25 * grain)[:, None]


def _sidewalk(p, scene, seed):
    s, z = scene.layout.lateral(p), p[:, 2]
    tile = 0.4
    grout = (_frac(s / tile) < 0.05) | (_frac(z / tile) < 0.05)
    per_tile = hash01(np.floor(s / tile), np.floor(z / tile), seed)
    tone = scene.looks["sidewalk"] * (0.85 + 0.25 * per_tile)
    tone = np.where(grout, tone * scene.looks["tile"], tone)
    return _grey(tone)


def _wall(p, scene, seed, tint):
    along, up = p[:, 2] + p[:, 0], -p[:, 1]
    base = np.asarray(scene.looks["wall"], np.float32)[tint % 8]
    row = np.floor(up / 0.08)
    brick = _frac((along + 0.12 * (row % 2)) / 0.24) < 0.92
    mortar = (_frac(up / 0.08) < 0.12) | ~brick
    shade = 0.8 + 0.3 * hash01(np.floor((along + 0.12 * (row % 2)) / 0.24), row, seed)
    plaster = (tint % 3) == 0  # some walls are plaster with windows, the rest brick
    shade = np.where(plaster, 0.9 + 0.15 * value_noise(along * 2, up * 2, seed), shade)
    col = base * np.where(mortar & ~plaster, 0.6, shade)[:, None]
    window = plaster & (_frac(along / 3.0) > 0.35) & (_frac(up / 3.0) > 0.3) & (_frac(up / 3.0) < 0.8) & (up > 1.0)
    col[window] = np.array([0.08, 0.1, 0.13], np.float32)
    return col


def _palette(scene, key, tint):
    pal = np.asarray(scene.looks[key], np.float32)
    return pal[tint % len(pal)]


def albedo(p: np.ndarray, material: np.ndarray, tint: np.ndarray, scene) -> np.ndarray:
    """Linear-RGB albedo ``n x 3`` (float32) of road-frame points ``p`` with their materials."""
    out = np.zeros((len(p), 3), np.float32)
    seed = scene.looks["noise_seed"]
    for m in np.unique(material):
        sel = np.nonzero(material == m)[0]
        q = p[sel]
        if m == g.ROAD:
            col = _road(q, scene, seed)
        elif m == g.GRASS:
            col = _verge(q, scene, seed + 10, scene.looks["grass"])
        elif m == g.GRAVEL:
            col = _verge(q, scene, seed + 20, scene.looks["gravel"])
        elif m == g.SIDEWALK:
            col = _sidewalk(q, scene, seed + 30)
        elif m == g.CURB:
            col = _grey(0.62 * (0.85 + 0.2 * value_noise(q[:, 2] * 4, q[:, 1] * 4, seed + 40)))
        elif m == g.WALL:
            col = _wall(q, scene, seed + 50, tint[sel])
        elif m == g.CAR:
            col = _palette(scene, "paint", tint[sel])
        elif m == g.WINDOW:
            col = np.broadcast_to(np.array([0.05, 0.06, 0.08], np.float32), (len(sel), 3))
        elif m == g.PEDESTRIAN:
            legs = (-q[:, 1] < 0.85)[:, None]
            col = np.where(legs, np.array([0.08, 0.08, 0.12], np.float32), _palette(scene, "clothes", tint[sel]))
        elif m == g.SKIN:
            col = np.broadcast_to(np.array([0.55, 0.4, 0.3], np.float32), (len(sel), 3))
        elif m == g.POLE:
            col = np.broadcast_to(np.array([0.4, 0.4, 0.42], np.float32), (len(sel), 3))
        elif m == g.TRUNK:
            col = np.array([0.28, 0.19, 0.11], np.float32) * (0.7 + 0.5 * value_noise(
                q[:, 0] * 8 + q[:, 2] * 8, q[:, 1] * 2, seed + 60))[:, None]
        elif m == g.FOLIAGE:
            n = value_noise(q[:, 0] * 2.5 + q[:, 2] * 1.7, q[:, 1] * 2.5, seed + 70)
            col = np.array([0.09, 0.2, 0.05], np.float32) * (0.5 + 0.9 * n)[:, None]
        elif m == g.TIRE:
            col = np.broadcast_to(np.array([0.04, 0.04, 0.045], np.float32), (len(sel), 3))
        else:
            continue
        out[sel] = col
    return out
