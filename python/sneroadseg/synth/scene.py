"""Scene description and its random sampling.

A :class:`Scene` is everything needed to render one frame: the camera
(intrinsics, pose over the road), the road layout and its edges, the
obstacles, the light and the weather. :func:`sample_scene` draws one from a
seed; the same seed and config always give the same scene.

Frames: the camera frame is KITTI's (x right, y down, z forward); geometry
lives in road coordinates (X right, Y down, road plane Y = 0, Z forward, the
origin right below the camera), related by ``Tr_cam_to_road = [R | T]``:
``p_road = R p_cam + T``.

>>> scene = sample_scene(3, SceneConfig(size=(208, 64)))
>>> scene.K.shape, scene.category in ("um", "umm", "uu")
((3, 3), True)
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._checks import check_unit_interval
from . import geometry as g
from .raycast import Hits, cast_primitives
from .road import RoadSide, RoadSurface

#: KITTI's camera 2 at 1242 x 375 (most road frames).
KITTI_SIZE = (1242, 375)
KITTI_FX, KITTI_FY, KITTI_U0, KITTI_V0 = 721.5377, 721.5377, 609.5593, 172.854

#: Measured-depth models: exact ("none"), stereo-like noise, holes, or "lidar": the scene's
#: simulated 64-beam scan densified the way `sneroadseg depth` densifies a real one.
DEPTH_NOISE_MODELS = ("none", "stereo", "dropout", "stereo+dropout", "lidar")

#: Rays are cast in chunks of this many: every temporary array then stays in
#: the CPU cache, which makes NumPy's passes over them about twice as fast.
CHUNK = 32768


#: Largest scene (W x H pixels) the renderer accepts: 2048 x 2048, 9 KITTI frames.
MAX_SCENE_PIXELS = 2048 * 2048


@dataclass(frozen=True)
class SceneConfig:
    """What every scene of a set shares.

    ``size`` is ``(W, H)``; the KITTI intrinsics are scaled by ``W / 1242``
    and ``H / 375`` so that small frames look like shrunk KITTI frames.
    ``depth_noise`` picks the measured-depth model of :func:`apply_depth_noise`
    (the exact depth is always kept as ground truth); ``noise_coeff`` is its
    ``c`` in ``sigma = c z^2`` (0.0026 ~ a 0.54 m stereo rig with 1 px
    disparity noise at KITTI's focal length). ``lidar_range_noise`` is the
    standard deviation (m) of the simulated LiDAR's ranges (``depth_noise=
    "lidar"`` and ``--lidar`` scans). ``paved_verges`` is the chance that a
    road-level side is paved beyond its shoulder (a flush sidewalk, a plaza
    or a car park: flat like the road, not road), drawn from a stream of its
    own, so the scenes are otherwise the same as with 0.
    """

    size: tuple[int, int] = KITTI_SIZE
    depth_noise: str = "none"
    noise_coeff: float = 0.0026
    hole_fraction: float = 0.03
    max_range: float = 60.0
    obstacles: bool = True
    weather: bool = True
    lidar_range_noise: float = 0.02
    paved_verges: float = 0.0

    def __post_init__(self):
        if len(self.size) != 2 or min(int(v) for v in self.size) < 8:
            raise ValueError(f"size must be (W, H) with both >= 8, got {self.size!r}")
        if int(self.size[0]) * int(self.size[1]) > MAX_SCENE_PIXELS:
            raise ValueError(f"size {self.size[0]}x{self.size[1]} is more than the limit of {MAX_SCENE_PIXELS} "
                             "pixels (2048x2048)")
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        from ..io import check_pixels

        check_pixels(self.size[0], self.size[1], "size")  # at most sneroadseg.io.MAX_IMAGE_PIXELS
        if self.depth_noise not in DEPTH_NOISE_MODELS:
            raise ValueError(f"depth_noise must be one of {DEPTH_NOISE_MODELS}, got {self.depth_noise!r}")
        if not (np.isfinite(self.noise_coeff) and self.noise_coeff >= 0):
            raise ValueError(f"noise_coeff must be finite and >= 0, got {self.noise_coeff!r}")
        if not (0 <= self.hole_fraction < 1):
            raise ValueError(f"hole_fraction must be in [0, 1), got {self.hole_fraction!r}")
        if not (np.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range must be finite and > 0, got {self.max_range!r}")
        check_unit_interval(self.lidar_range_noise, "lidar_range_noise", "a number of metres")
        check_unit_interval(self.paved_verges, "paved_verges", "a chance")

    def intrinsics(self) -> np.ndarray:
        w, h = self.size
        sx, sy = w / KITTI_SIZE[0], h / KITTI_SIZE[1]
        return np.array([[KITTI_FX * sx, 0.0, KITTI_U0 * sx],
                         [0.0, KITTI_FY * sy, KITTI_V0 * sy],
                         [0.0, 0.0, 1.0]])


@dataclass
class Light:
    """Sun and sky. ``sun`` is the unit direction towards the sun, road frame."""

    sun: np.ndarray
    sun_elevation: float       # degrees above the (gravity) horizon
    sun_color: np.ndarray      # linear RGB, times brightness
    ambient: np.ndarray        # linear RGB sky light on every surface
    zenith: np.ndarray
    horizon: np.ndarray
    fog_density: float         # 1/m: transmittance exp(-density * distance)
    fog_color: np.ndarray
    up: np.ndarray             # gravity's up in road coordinates (the road may be sloped)


@dataclass
class Scene:
    """One frame's world. See the module docstring for the frames."""

    config: SceneConfig
    K: np.ndarray
    R: np.ndarray                  # camera -> road rotation
    T: np.ndarray                  # camera centre in road coordinates
    layout: g.Layout
    primitives: list
    light: Light
    looks: dict                    # texture parameters (colours, noise seeds)
    meta: dict = field(default_factory=dict)

    @property
    def category(self) -> str:
        return self.meta["category"]

    @property
    def tr_cam_to_road(self) -> np.ndarray:
        return np.hstack([self.R, self.T[:, None]])

    def cast(self, origins: np.ndarray, directions: np.ndarray, t_min: float = 1e-9) -> Hits:
        """Nearest hits of rays given in the **camera** frame; :class:`Hits` in the camera frame.

        ``origins`` is ``3`` (one origin for all) or ``n x 3``, ``directions``
        ``n x 3`` (need not be unit: ``t`` is the ray parameter). The camera
        render and the LiDAR simulator both go through here.
        """
        o = np.atleast_2d(np.asarray(origins, np.float64))
        d = np.atleast_2d(np.asarray(directions, np.float64))
        if o.ndim != 2 or o.shape[1] != 3 or d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"origins and directions must be (n, 3), got {o.shape} and {d.shape}")
        if o.shape[0] not in (1, d.shape[0]):
            raise ValueError(f"origins must be one point or one per ray, got {o.shape[0]} for {d.shape[0]} rays")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise ValueError("origins and directions must be finite")
        if np.any(np.all(d == 0, axis=1)):
            raise ValueError("directions must be non-zero")
        n = len(d)
        out = Hits(t=np.empty(n), point=np.empty((n, 3)), normal=np.empty((n, 3)),
                   material=np.empty(n, np.int8), freespace=np.empty(n, bool), prim=np.empty(n, np.int32),
                   part=np.empty(n, np.int8), tint=np.empty(n, np.int64), local_point=np.empty((n, 3)))
        for a in range(0, n, CHUNK):
            hits = self._cast_chunk(o if o.shape[0] == 1 else o[a:a + CHUNK], d[a:a + CHUNK], t_min)
            for f in Hits.__dataclass_fields__:
                getattr(out, f)[a:a + CHUNK] = getattr(hits, f)
        return out

    def _cast_chunk(self, o: np.ndarray, d: np.ndarray, t_min: float) -> Hits:
        hits = cast_primitives(self.primitives, g.matmul(o, self.R.T) + self.T, g.matmul(d, self.R.T), t_min)
        miss = ~hits.hit
        # Same t in both frames; o + t d in the camera frame avoids a round trip.
        point = o + np.where(miss, 0.0, hits.t)[:, None] * d
        point[miss] = 0.0
        normal = g.matmul(hits.normal, self.R)  # R is orthonormal: unit normals stay unit
        facing = g.dot(normal * d, (1.0, 1.0, 1.0))
        normal[(facing > 0) | ((facing == 0) & (normal[:, 2] > 0))] *= -1.0
        hits.local_point, hits.point, hits.normal = hits.point, point, normal
        return hits

    def occluded(self, origins: np.ndarray, direction: np.ndarray, t_min: float = 1e-6) -> np.ndarray:
        """Whether each ray from ``origins`` (camera frame, ``n x 3``) along one ``direction`` hits anything.

        The shadow-ray query: any hit will do, so a ray leaves the loop over
        primitives at its first hit.
        """
        o = np.atleast_2d(np.asarray(origins, np.float64))
        d = np.asarray(direction, np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != (3,):
            raise ValueError(f"origins must be (n, 3) and direction (3,), got {o.shape} and {d.shape}")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.any(d != 0)):
            raise ValueError("origins and direction must be finite, direction non-zero")
        o = g.matmul(o, self.R.T) + self.T
        d = d @ self.R.T
        out = np.zeros(len(o), bool)
        for a in range(0, len(o), CHUNK):
            chunk = o[a:a + CHUNK]
            out[a:a + CHUNK] = cast_primitives(self.primitives, chunk, np.broadcast_to(d, chunk.shape),
                                               t_min, any_hit=True).hit
        return out

    def to_road(self, p_cam: np.ndarray) -> np.ndarray:
        return g.matmul(np.atleast_2d(p_cam), self.R.T) + self.T


# ---------------------------------------------------------------- sampling

def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, s], [0, -s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rng(seed) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed))


def _sample_light(rng: np.random.Generator, grade: float, weather: bool) -> Light:
    elev = np.radians(rng.uniform(8.0, 70.0))
    az = rng.uniform(0, 2 * np.pi)
    world = np.array([np.cos(elev) * np.sin(az), -np.sin(elev), np.cos(elev) * np.cos(az)])
    tilt = _rot_x(grade)  # world (gravity) -> road coordinates
    brightness = rng.uniform(0.6, 1.35)
    warm = np.clip(1.0 - np.degrees(elev) / 40.0, 0.0, 1.0)  # low sun is warmer
    sun_color = brightness * np.array([1.0, 0.95 - 0.15 * warm, 0.88 - 0.35 * warm]) * 2.2
    overcast = rng.uniform(0, 1)
    zenith = (1 - overcast) * np.array([0.18, 0.32, 0.75]) + overcast * np.array([0.55, 0.58, 0.62])
    horizon = (1 - overcast) * np.array([0.62, 0.72, 0.88]) + overcast * np.array([0.75, 0.76, 0.78])
    sun_color = sun_color * (1 - 0.6 * overcast)
    ambient = rng.uniform(0.15, 0.45) * (0.6 * horizon + 0.4 * zenith) * (0.8 + 0.6 * overcast)
    if weather:
        kind = rng.choice(3, p=[0.5, 0.3, 0.2])
        density = [rng.uniform(0.0005, 0.003), rng.uniform(0.004, 0.012), rng.uniform(0.015, 0.045)][kind]
    else:
        density = 0.0
    fog_color = horizon * rng.uniform(0.85, 1.05)
    return Light(sun=tilt @ world, sun_elevation=float(np.degrees(elev)), sun_color=sun_color,
                 ambient=ambient, zenith=zenith, horizon=horizon, fog_density=float(density),
                 fog_color=fog_color, up=tilt @ np.array([0.0, -1.0, 0.0]))


def _sample_road(rng):
    marked = rng.uniform() < 0.6
    if marked and rng.uniform() < 0.35:
        lanes = int(rng.integers(3, 5))
        lane_w = rng.uniform(3.0, 3.5)
        category = "umm"
    elif marked:
        lanes, lane_w, category = 2, rng.uniform(3.0, 3.6), "um"
    else:
        lanes, lane_w, category = 1, rng.uniform(6.0, 8.5), "uu"
    width = float(np.clip(lanes * lane_w, 6.0, 14.0))
    if marked:
        s_cam = width / 2 - lane_w / 2 + rng.normal(0, 0.15)
    else:
        s_cam = rng.uniform(0.0, width / 2 - 1.5)
    curved = rng.uniform() < 0.6
    k = rng.choice([-1, 1]) * rng.uniform(1 / 400, 1 / 120) if curved else 0.0
    layout = g.Layout(a=k / 2, b=float(rng.normal(0, 0.02)), c=-float(s_cam), width=width)
    return layout, category, lanes, marked


def _sample_sides(rng, width):
    style = rng.choice(["curb", "road_level", "mixed"], p=[0.4, 0.35, 0.25])
    styles = {"curb": ("curb", "curb"), "road_level": ("road_level", "road_level")}.get(
        style, tuple(rng.permutation(["curb", "road_level"])))
    sides = []
    for sign, st in zip((-1, 1), styles):
        side = RoadSide(sign=sign, verge=int(rng.choice([g.GRASS, g.GRAVEL], p=[0.65, 0.35])))
        if st == "curb":
            side.raised = True
            side.curb = rng.uniform(0.10, 0.20)
            side.sidewalk = rng.uniform(1.5, 4.0)
            if rng.uniform() < 0.75:
                side.wall = width / 2 + side.sidewalk + rng.uniform(0.0, 2.0)
        else:
            side.shoulder = rng.uniform(0.0, 1.5)
            if rng.uniform() < 0.45:
                side.wall = width / 2 + rng.uniform(2.0, 6.0)
        sides.append(side)
    return str(style), sides


def _pave_verges(rng, sides: list[RoadSide], chance: float) -> None:
    """Pave each road-level side beyond its shoulder with ``chance``: at-grade surfaces that are
    not road, which the normals cannot tell from the road and the image must."""
    for side in sides:
        if rng.uniform() < chance and not side.raised:
            side.verge = g.SIDEWALK


def _sample_walls(rng, sides: list[RoadSide]) -> list[dict]:
    """Building fronts along the sides that have walls: segments with gaps, random heights."""
    walls, tint = [], 0
    for side in sides:
        if side.wall is None:
            continue
        z = rng.uniform(-5.0, 15.0)
        while z < 140.0:
            length, height = rng.uniform(15.0, 70.0), rng.uniform(2.5, 15.0)
            side.segments.append((z, z + length, height, tint))
            walls.append({"side": side.sign, "z": [z, z + length], "height": height})
            tint += 1
            z += length + rng.uniform(0.0, 12.0) * (rng.uniform() < 0.5)
    return walls


def _place(L, s, z, ground=0.0):
    """Road-frame point at lateral offset ``s``, distance ``z``, on a surface at height ``ground``."""
    return np.array([L.centre(np.array(z)) + s, ground, z], np.float64)


class _Spots:
    """Free places for obstacles: a spot is drawn on the road, at its edge or further out, and
    kept only where the obstacle's circle (radius ``r`` in the road plane) overlaps no earlier
    one and stays 4 m clear of the camera."""

    def __init__(self, rng: np.random.Generator, L: g.Layout, sides: list[RoadSide], s_cam: float):
        self.rng, self.half, self.sides, self.s_cam = rng, L.width / 2, sides, s_cam
        self.taken: list[tuple[float, float, float]] = []

    def _free(self, s: float, z: float, r: float) -> bool:
        return all((s - s2) ** 2 + (z - z2) ** 2 > (r + r2) ** 2 for s2, z2, r2 in self.taken) and \
            (s - self.s_cam) ** 2 + z ** 2 > (r + 4.0) ** 2

    def _lateral(self, where: str, side: RoadSide, r: float) -> float | None:
        """The lateral offset drawn for ``where`` on ``side``, or None where no room is left there."""
        half = self.half
        if where == "road":
            return self.rng.uniform(-half + r, half - r)
        if where == "edge":  # beside the road: sidewalk or verge
            reach = side.sidewalk if side.raised else side.shoulder + 2.0
            if side.wall is not None:
                reach = min(reach, side.wall - half - 2 * r)
            if reach < 2 * r:
                return None
            return side.sign * (half + self.rng.uniform(r, reach - r) + 0.05)
        # further out, short of a wall
        far = (side.wall - half - r) if side.wall is not None else 12.0
        near = (side.sidewalk if side.raised else 1.0) + r
        if far <= near:
            return None
        return side.sign * (half + self.rng.uniform(near, far))

    def find(self, where: str, r: float, zr: tuple[float, float] = (6.0, 60.0)) -> tuple[float, float, float] | None:
        """``(s, z, ground)`` of a free spot (30 tries; ground: the surface's height there), or None."""
        for _ in range(30):
            z = self.rng.uniform(*zr)
            side = self.sides[int(self.rng.integers(0, 2))]
            s = self._lateral(where, side, r)
            if s is None or not self._free(s, z, r):
                continue
            self.taken.append((s, z, r))
            on_side = self.sides[1] if s > 0 else self.sides[0]
            ground = -on_side.curb if (abs(s) - self.half > 0 and on_side.raised) else 0.0
            return s, z, ground
        return None


def _vehicle(rng: np.random.Generator, L: g.Layout, s: float, z: float, ground: float) -> tuple[int, list[g.Box]]:
    """A car at ``(s, z)`` along the road: its paint and boxes (body, cabin, two axles)."""
    length, width = rng.uniform(3.8, 4.8), rng.uniform(1.6, 1.9)
    yaw = L.heading(z) + rng.normal(0, 0.06)
    rot = g.yaw_rotation(yaw)
    base = _place(L, s, z, ground)
    paint = int(rng.integers(0, 1 << 30))
    body_top, clearance = 0.95, 0.28
    boxes = [g.Box(material=g.CAR, tint=paint, center=tuple(base + rot @ [0, -(clearance + body_top) / 2, 0]),
                   half=(width / 2, (body_top - clearance) / 2, length / 2), rotation=rot)]
    cab_len = length * rng.uniform(0.45, 0.6)
    boxes.append(g.Box(material=g.WINDOW, center=tuple(base + rot @ [0, -(body_top + 0.25), -0.1 * length]),
                       half=(width * 0.43, 0.25, cab_len / 2), rotation=rot))
    for wz in (-1, 1):  # an axle's pair of wheels as one dark box: cheaper than four cylinders
        c = base + rot @ [0, -0.3, wz * (length / 2 - 0.75)]
        boxes.append(g.Box(material=g.TIRE, center=tuple(c), half=(width / 2 - 0.12, 0.3, 0.3), rotation=rot))
    return paint, boxes


def _pedestrian(rng: np.random.Generator, L: g.Layout, s: float, z: float, ground: float) -> list[g.Primitive]:
    """A person at ``(s, z)``: a body cylinder and a head."""
    height = rng.uniform(1.5, 1.85)
    radius = rng.uniform(0.18, 0.25)
    base = _place(L, s, z, ground)
    return [g.Cylinder(material=g.PEDESTRIAN, tint=int(rng.integers(0, 1 << 30)), base=tuple(base),
                       axis=(0, -1, 0), radius=radius, height=height - 0.24),
            g.Sphere(material=g.SKIN, center=tuple(base + [0, -(height - 0.12), 0]), radius=0.12)]


def _pole(rng: np.random.Generator, L: g.Layout, s: float, z: float, ground: float) -> g.Cylinder:
    return g.Cylinder(material=g.POLE, base=tuple(_place(L, s, z, ground)), axis=(0, -1, 0),
                      radius=rng.uniform(0.05, 0.12), height=rng.uniform(3.0, 8.0))


def _tree(rng: np.random.Generator, L: g.Layout, s: float, z: float, ground: float,
          crown: float) -> list[g.Primitive]:
    """A tree at ``(s, z)`` with a crown of radius ``crown``: trunk and crown."""
    trunk = rng.uniform(1.8, 3.2)
    base = _place(L, s, z, ground)
    return [g.Cylinder(material=g.TRUNK, base=tuple(base), axis=(0, -1, 0),
                       radius=rng.uniform(0.1, 0.25), height=trunk + 0.5 * crown),
            g.Sphere(material=g.FOLIAGE, center=tuple(base + [0, -(trunk + crown), 0]), radius=crown)]


def _sample_objects(rng: np.random.Generator, L: g.Layout, sides: list[RoadSide],
                    s_cam: float) -> tuple[list[g.Primitive], list[dict], int]:
    """Obstacles ``(primitives, their meta, how many stand on the road)``.

    The draws, in this order, fix every scene of a seed (tests/test_synth_golden.py): per kind
    (vehicles, pedestrians, poles, trees) the count, then per object its draws before the spot,
    the spot's, and the object's own.
    """
    spots = _Spots(rng, L, sides, s_cam)
    prims: list[g.Primitive] = []
    objects: list[dict] = []
    n_on_road = 0
    for _ in range(int(rng.integers(0, 6))):  # vehicles
        got = spots.find("road" if rng.uniform() < 0.65 else "edge", 2.6)
        if got is None:
            continue
        s, z, ground = got
        paint, boxes = _vehicle(rng, L, s, z, ground)
        prims += boxes
        n_on_road += abs(s) < spots.half
        objects.append({"kind": "vehicle", "s": s, "z": z, "on_road": bool(abs(s) < spots.half), "paint": paint})
    for _ in range(int(rng.integers(0, 4))):  # pedestrians
        got = spots.find("road" if rng.uniform() < 0.3 else "edge", 0.35, (5.0, 40.0))
        if got is None:
            continue
        s, z, ground = got
        prims += _pedestrian(rng, L, s, z, ground)
        n_on_road += abs(s) < spots.half
        objects.append({"kind": "pedestrian", "s": s, "z": z, "on_road": bool(abs(s) < spots.half)})
    for _ in range(int(rng.integers(0, 5))):  # poles
        got = spots.find("edge", 0.15, (5.0, 80.0))
        if got is None:
            continue
        s, z, ground = got
        prims.append(_pole(rng, L, s, z, ground))
        objects.append({"kind": "pole", "s": s, "z": z, "on_road": False})
    for _ in range(int(rng.integers(0, 7))):  # trees
        crown = rng.uniform(1.0, 2.5)
        got = spots.find("far" if rng.uniform() < 0.7 else "edge", 0.3, (5.0, 90.0))
        if got is None:
            continue
        s, z, ground = got
        prims += _tree(rng, L, s, z, ground, crown)
        objects.append({"kind": "tree", "s": s, "z": z, "on_road": False})
    return prims, objects, n_on_road


def sample_scene(seed: int | Sequence[int], config: SceneConfig | None = None) -> Scene:
    """A random road scene, a pure function of ``seed`` (int or tuple of ints) and ``config``.

    >>> a, b = sample_scene(7), sample_scene(7)
    >>> a.meta == b.meta
    True
    """
    config = config or SceneConfig()
    if not isinstance(config, SceneConfig):
        raise ValueError(f"config must be a SceneConfig, got {type(config).__name__}")
    rng = _rng(seed)
    height = rng.uniform(1.55, 1.75)
    pitch = float(np.clip(rng.normal(0.0, 0.01), -0.025, 0.025))
    roll = float(np.clip(rng.normal(0.0, 0.006), -0.015, 0.015))
    grade = float(rng.uniform(-0.04, 0.04))
    R = _rot_x(pitch) @ _rot_z(roll)
    T = np.array([0.0, -height, 0.0])
    layout, category, lanes, marked = _sample_road(rng)
    edge_style, sides = _sample_sides(rng, layout.width)
    if config.paved_verges > 0:
        _pave_verges(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,))), sides,
                     config.paved_verges)
    walls = _sample_walls(rng, sides)
    prims: list[g.Primitive] = [RoadSurface(material=g.ROAD, layout=layout, sides=tuple(sides))]
    objects: list[dict] = []
    n_on_road = 0
    if config.obstacles:
        obj_prims, objects, n_on_road = _sample_objects(rng, layout, sides, -layout.c)
        prims += obj_prims
    light = _sample_light(rng, grade, config.weather)
    looks = {
        "asphalt": rng.uniform(0.16, 0.36), "asphalt_warm": rng.uniform(-0.02, 0.03),
        "sidewalk": rng.uniform(0.45, 0.7), "tile": rng.uniform(0.3, 0.6),
        "grass": np.array([0.16, 0.32, 0.08]) * rng.uniform(0.7, 1.3, 3),
        "gravel": np.array([0.42, 0.38, 0.32]) * rng.uniform(0.8, 1.2),
        "wall": [rng.uniform(0.25, 0.8, 3) for _ in range(8)],
        "paint": [rng.uniform(0.05, 0.9, 3) for _ in range(16)],
        "clothes": [rng.uniform(0.05, 0.7, 3) for _ in range(8)],
        "marking_lanes": lanes if marked else 0,
        "noise_seed": int(rng.integers(0, 1 << 30)),
        "sensor_seed": int(rng.integers(0, 1 << 30)),
    }
    meta = {
        "category": category,
        "camera": {"height": height, "pitch_deg": float(np.degrees(pitch)), "roll_deg": float(np.degrees(roll))},
        "grade": grade,
        "road": {"width": layout.width, "curvature": 2 * layout.a, "heading": layout.b,
                 "lanes": lanes, "lane_markings": bool(marked)},
        "edge_style": edge_style,
        "sides": [{"side": "left" if s.sign < 0 else "right", "style": "curb" if s.raised else "road_level",
                   "curb_height": s.curb,
                   "sidewalk": s.sidewalk, "shoulder": s.shoulder, "verge": g.MATERIAL_NAMES[s.verge],
                   "wall": s.wall} for s in sides],
        "walls": walls,
        "objects": objects,
        "obstacles_on_road": int(n_on_road),
        "sun_elevation_deg": light.sun_elevation,
        "brightness": float(np.max(light.sun_color) / 2.2),
        "ambient": float(np.mean(light.ambient)),
        "fog_density": light.fog_density,
    }
    return Scene(config=config, K=config.intrinsics(), R=R, T=T, layout=layout, primitives=prims,
                 light=light, looks=looks, meta=meta)
