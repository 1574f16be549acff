"""A rotating multi-beam LiDAR (Velodyne HDL-64E-like) for synthetic scenes.

The scanner lives in KITTI's Velodyne frame (x forward, y left, z up) and is
mounted like KITTI's: about 8 cm above camera 2 (1.73 m vs 1.65 m over the
road), 27 cm behind it and 6 cm to its right (camera 2 is 6 cm left of the
reference camera 0, which the LiDAR sits behind), with a fraction of a
degree of random mounting error. It fires ``beams`` lasers at fixed
elevations every ``azimuth_step`` degrees; each return is the exact hit of
the scene's ray caster plus Gaussian range noise, and some returns are lost
(random dropout, sky, beyond ``max_range``). The beam elevations follow the
HDL-64E's two laser blocks: the upper half of the beams covers the top
10.33 of the 26.8 degrees (+2 to -8.33, 1/3 degree apart), the lower half
the rest (about 1/2 degree apart).

Not modelled: the motion of the car during the sweep (KITTI's scans are
motion-compensated to one instant anyway), per-laser calibration offsets,
intensity beyond a per-material constant times the incidence cosine.

>>> import numpy as np
>>> from sneroadseg.synth import SceneConfig, sample_scene
>>> scene = sample_scene(0, SceneConfig(size=(208, 64)))
>>> pts, tr = simulate_scan(scene, np.random.default_rng(0), azimuth_range=(-10, 10))
>>> pts.dtype, pts.shape[1], tr.shape
(dtype('float32'), 4, (3, 4))
"""
from __future__ import annotations

import numpy as np

#: LiDAR origin in camera 2's frame (x right, y down, z forward), metres.
MOUNT_OFFSET = np.array([0.06, -0.08, -0.27])

#: Velodyne axes in camera axes: x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo.
VELO_TO_CAM_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

#: Fraction of the elevation range covered by the upper laser block (HDL-64E).
UPPER_BLOCK_SPAN = (2.0 + 8.33) / (2.0 + 24.8)

# Diffuse reflectivity per material id of synth.geometry (sky, road, grass, gravel, sidewalk,
# curb, wall, car, window, pedestrian, skin, pole, trunk, foliage, tire).
_REFLECTIVITY = np.array([0.0, 0.2, 0.35, 0.3, 0.3, 0.35, 0.4, 0.55, 0.08, 0.3, 0.4, 0.5, 0.3, 0.35, 0.05])


def beam_elevations(beams: int = 64, elevation: tuple[float, float] = (2.0, -24.8)) -> np.ndarray:
    """Elevations (degrees, top first) of the lasers: two blocks as on the HDL-64E."""
    if int(beams) != beams or beams < 4:
        raise ValueError(f"beams must be an integer >= 4, got {beams}")
    top, bottom = (float(e) for e in elevation)
    if not (np.isfinite(top) and np.isfinite(bottom) and -90 < bottom < top < 90):
        raise ValueError(f"elevation must be (top, bottom) degrees with -90 < bottom < top < 90, got {elevation}")
    beams = int(beams)
    upper, lower = (beams + 1) // 2, beams // 2
    split = top - (top - bottom) * UPPER_BLOCK_SPAN
    step = (top - split) / (upper - 1)
    hi = np.linspace(top, split, upper)
    lo = np.linspace(split - 1.5 * step, bottom, lower)   # HDL-64E: 0.5 deg between the blocks
    return np.concatenate([hi, lo])


def mount(rng: np.random.Generator, jitter_deg: float = 0.3) -> np.ndarray:
    """``Tr_velo_to_cam`` (3 x 4): KITTI-like axes and offset, a random mounting error of ~``jitter_deg``."""
    a, b, c = np.radians(rng.normal(0.0, jitter_deg, 3))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return np.hstack([rx @ ry @ rz @ VELO_TO_CAM_AXES, MOUNT_OFFSET[:, None]])


def simulate_scan(scene, rng: np.random.Generator, *, beams: int = 64, elevation: tuple[float, float] = (2.0, -24.8),
                  azimuth_step: float = 0.16, azimuth_range: tuple[float, float] = (-180.0, 180.0),
                  range_noise: float = 0.02, dropout: float = 0.03, max_range: float = 120.0,
                  min_range: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """One sweep over ``scene``: ``(points, Tr_velo_to_cam)``.

    ``points`` is ``N x 4`` float32 ``(x, y, z, reflectance)`` in the LiDAR
    frame, azimuth-major (each firing's beams top to bottom), as in a KITTI
    ``.bin``; ``Tr_velo_to_cam`` (3 x 4) maps it into camera 2 (the scene's
    calib has ``P2 = [K | 0]``, ``R0_rect = I``). Azimuths are degrees from
    the x axis towards y (left), within ``azimuth_range``. ``range_noise`` is
    the standard deviation (m) of the range; ``dropout`` the chance that a
    return is lost. Returns nearer than ``min_range`` are lost too.
    """
    if not hasattr(scene, "cast"):
        raise ValueError(f"scene must have a cast(origins, directions) method, got {type(scene).__name__}")
    if not (np.isfinite(azimuth_step) and 0.01 <= azimuth_step <= 10):
        raise ValueError(f"azimuth_step must be in [0.01, 10] degrees, got {azimuth_step}")
    a0, a1 = (float(a) for a in azimuth_range)
    if not (-180 <= a0 < a1 <= 180):
        raise ValueError(f"azimuth_range must be (start, stop) within [-180, 180], got {azimuth_range}")
    if not (np.isfinite(range_noise) and range_noise >= 0):
        raise ValueError(f"range_noise must be >= 0 m, got {range_noise}")
    if not (0 <= dropout < 1):
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    if not (0 <= min_range < max_range):
        raise ValueError(f"need 0 <= min_range < max_range, got {min_range}, {max_range}")
    tr = mount(rng)
    elev = np.radians(beam_elevations(beams, elevation))
    az = np.radians(np.arange(a0, a1, azimuth_step))
    ce, se = np.cos(elev)[None, :], np.sin(elev)[None, :]
    dirs = np.stack([np.cos(az)[:, None] * ce, np.sin(az)[:, None] * ce,
                     np.broadcast_to(se, (len(az), len(elev)))], axis=-1).reshape(-1, 3)
    rot, origin = tr[:, :3], tr[:, 3]
    hits = scene.cast(origin, dirs @ rot.T)          # unit directions: t is the range
    rng_m = hits.t + rng.normal(0.0, range_noise, len(dirs))
    keep = hits.hit & np.isfinite(hits.t) & (rng.random(len(dirs)) >= dropout)
    keep &= (rng_m > min_range) & (rng_m < max_range)
    idx = np.nonzero(keep)[0]
    xyz = dirs[idx] * rng_m[idx, None]
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal[idx], dirs[idx] @ rot.T))
    mat = np.clip(hits.material[idx].astype(np.int64), 0, len(_REFLECTIVITY) - 1)
    refl = np.clip(_REFLECTIVITY[mat] * (0.3 + 0.7 * cos_inc) + rng.normal(0, 0.02, len(idx)), 0.0, 1.0)
    points = np.column_stack([xyz, refl]).astype(np.float32)
    return points, tr


def scan_to_camera(points: np.ndarray, tr_velo_to_cam: np.ndarray) -> np.ndarray:
    """LiDAR-frame points (``N x 3|4``) in camera 2's frame (``N x 3``, float64)."""
    p = np.asarray(points, np.float64)[:, :3]
    return p @ tr_velo_to_cam[:, :3].T + tr_velo_to_cam[:, 3]


__all__ = ["simulate_scan", "beam_elevations", "mount", "scan_to_camera", "MOUNT_OFFSET", "VELO_TO_CAM_AXES"]


def scan_depth(points: np.ndarray, calib, shape: tuple[int, int]) -> np.ndarray:
    """The depth map (H x W float32 m, 0 = none) that ``sneroadseg depth`` makes of a scan.

    The scan is projected into camera 2 and densified like a real Velodyne
    scan (Delaunay-linear, with the top clip and the border margin of
    :mod:`sneroadseg.depth.densify`), so training on it sees the holes, the
    smoothing and the blind area above the top beam of real KITTI depth.
    ``calib`` needs ``P2`` and ``Tr_velo_to_cam``.
    """
    from ..depth.densify import MARGIN, densify_projection
    from ..depth.velodyne import project_points

    proj = project_points(points, calib, shape, margin=MARGIN)
    return densify_projection(proj, shape)
