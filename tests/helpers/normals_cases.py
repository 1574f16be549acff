"""Depth images with known geometry for the normals tests (planes, spheres,
smooth random surfaces, holes) and the comparison helper of the parity tests."""
from __future__ import annotations

import numpy as np

K_SMALL = (60.0, 55.0, 15.3, 11.7)  # fx, fy, u0, v0 of the small test images


def unit(n) -> np.ndarray:
    n = np.asarray(n, dtype=np.float64)
    return n / np.linalg.norm(n)


def plane_depth(n, d: float, shape, K=K_SMALL) -> np.ndarray:
    """float64 depth of the plane n . q + d = 0 (0 where the ray misses it)."""
    fx, fy, u0, v0 = K
    n = unit(n)
    v, u = np.indices(shape, dtype=np.float64)
    inv = -((u - u0) * n[0] / fx + (v - v0) * n[1] / fy + n[2]) / d
    with np.errstate(divide="ignore"):
        return np.where(inv > 1e-3, 1.0 / np.where(inv > 1e-3, inv, 1.0), 0.0)


def facing(n, shape, K=K_SMALL) -> np.ndarray:
    """The plane normal n oriented towards the camera at every pixel."""
    fx, fy, u0, v0 = K
    n = unit(n)
    v, u = np.indices(shape, dtype=np.float64)
    s = n[0] * (u - u0) / fx + n[1] * (v - v0) / fy + n[2]
    sign = np.where(s > 0, -1.0, 1.0)
    return sign[..., None] * n


def sphere_depth(centre, radius: float, shape, K=K_SMALL) -> np.ndarray:
    """float64 depth of the near side of a sphere (0 where the ray misses it)."""
    fx, fy, u0, v0 = K
    v, u = np.indices(shape, dtype=np.float64)
    ray = np.stack([(u - u0) / fx, (v - v0) / fy, np.ones(shape)], -1)  # z = 1
    c = np.asarray(centre, dtype=np.float64)
    a = np.einsum("hwc,hwc->hw", ray, ray)
    b = -2 * ray @ c
    disc = b * b - 4 * a * (c @ c - radius**2)
    with np.errstate(invalid="ignore"):
        z = (-b - np.sqrt(disc)) / (2 * a)
    return np.where((disc > 0) & (z > 0), z, 0.0)


def smooth_depth(seed: int, shape, base: float = 4.0, amplitude: float = 0.3) -> np.ndarray:
    """A random smooth surface: a tilted plane plus a few low-frequency waves."""
    rng = np.random.default_rng(seed)
    v, u = np.indices(shape, dtype=np.float64)
    h, w = shape
    z = base + rng.uniform(-1, 1) * u / max(w, 1) + rng.uniform(-1, 1) * v / max(h, 1)
    for _ in range(3):
        fu, fv = rng.uniform(0.02, 0.25, size=2)
        ph = rng.uniform(0, 2 * np.pi)
        z += amplitude * rng.uniform(0.2, 1.0) * np.sin(fu * u + fv * v + ph)
    return z


def punch_holes(z: np.ndarray, seed: int, fraction: float = 0.2) -> np.ndarray:
    """Replace a random fraction of pixels by the invalid values 0, -1, NaN, +-inf."""
    rng = np.random.default_rng(seed)
    z = z.copy()
    holes = rng.random(z.shape) < fraction
    bad = np.array([0.0, -1.0, np.nan, np.inf, -np.inf])
    z[holes] = bad[rng.integers(0, len(bad), holes.sum())]
    return z


def valid_mask(n: np.ndarray) -> np.ndarray:
    return np.any(n != 0, axis=2)


def max_angle_deg(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Largest directed angle between a and b over mask (0 for an empty mask)."""
    if not mask.any():
        return 0.0
    x, y = a[mask].astype(np.float64), b[mask].astype(np.float64)
    cos = np.sum(x * y, 1) / (np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1))
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())


def assert_parity(cpp: np.ndarray, ref: np.ndarray, tol_deg: float = 1e-3, what: str = "") -> None:
    """Identical validity masks and directed agreement within tol_deg where valid."""
    assert cpp.shape == ref.shape and cpp.dtype == ref.dtype == np.float32
    mc, mr = valid_mask(cpp), valid_mask(ref)
    diff = np.argwhere(mc != mr)
    assert diff.size == 0, f"{what}: masks differ at {len(diff)} pixels, e.g. {diff[:5].tolist()}"
    worst = max_angle_deg(cpp, ref, mc)
    assert worst <= tol_deg, f"{what}: C++ and NumPy differ by {worst:.3g} deg"
