"""KITTI calibration text files: ``KEY: v1 v2 ...`` per line.

This module only parses; :mod:`sneroadseg.kitti` builds the road geometry
(``Tr_cam_to_road``, the road-to-image homography) on top of it.

>>> import tempfile, os
>>> p = os.path.join(tempfile.mkdtemp(), "c.txt")
>>> _ = open(p, "w").write("P2: 721.5 0 609.5 44.8 0 721.5 172.8 0.2 0 0 1 0.003\\n")
>>> intrinsics_from_calib(p)
(721.5, 721.5, 609.5, 172.8)
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: Shapes of the matrices this project reads; other keys are kept as flat arrays.
MATRIX_SHAPES: dict[str, tuple[int, int]] = {
    "P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
    "R0_rect": (3, 3), "R_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4), "Tr_cam_to_road": (3, 4),
}


def parse_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All entries of a calib file as float64 arrays, reshaped for known keys.

    Raises ``ValueError`` naming the file and line for a malformed line, a
    non-numeric value or a known key with the wrong number of values.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calib file")
    out: dict[str, np.ndarray] = {}
    for lineno, raw in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise ValueError(f"{path}:{lineno}: malformed line (expected 'KEY: v1 v2 ...'): {raw!r}")
        try:
            values = np.array([float(t) for t in rest.split()], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-numeric value in {key}") from None
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{path}:{lineno}: non-finite value in {key}")
        if key in MATRIX_SHAPES:
            shape = MATRIX_SHAPES[key]
            if values.size != shape[0] * shape[1]:
                raise ValueError(
                    f"{path}:{lineno}: {key} needs {shape[0] * shape[1]} values, got {values.size}")
            values = values.reshape(shape)
        out[key] = values
    return out


def require(calib: dict[str, np.ndarray], key: str, path: str | os.PathLike) -> np.ndarray:
    """``calib[key]``, or a ``ValueError`` naming the file and the missing key."""
    if key not in calib:
        raise ValueError(f"{path}: missing key {key} (has: {', '.join(calib) or 'nothing'})")
    return calib[key]


def intrinsics_from_calib(path: str | os.PathLike) -> tuple[float, float, float, float]:
    """``(fx, fy, u0, v0)`` of camera 2, from ``P2``."""
    p2 = require(parse_calib(path), "P2", path)
    check_focal(p2, path)
    return float(p2[0, 0]), float(p2[1, 1]), float(p2[0, 2]), float(p2[1, 2])


def check_focal(p2: np.ndarray, path: str | os.PathLike = "calib") -> None:
    """``ValueError`` naming the file unless P2's focal lengths ``fx``, ``fy`` are positive.

    A zero focal length projects nothing and a negative one mirrors the image.
    """
    fx, fy = float(p2[0, 0]), float(p2[1, 1])
    if not (fx > 0 and fy > 0):
        raise ValueError(f"{path}: P2 has focal lengths fx={fx:g}, fy={fy:g}; both must be positive")


def format_calib(matrices: dict[str, np.ndarray]) -> str:
    """KITTI calib text for ``matrices`` (key -> array), one ``KEY: v ...`` line each, in order."""
    lines = []
    for key, value in matrices.items():
        flat = np.asarray(value, dtype=np.float64).ravel()
        if flat.size == 0 or not np.all(np.isfinite(flat)):
            raise ValueError(f"calib entry {key} is empty or not finite")
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in flat))
    return "\n".join(lines) + "\n"


def write_calib(path: str | os.PathLike, matrices: dict[str, np.ndarray]) -> None:
    """Write a KITTI calib file atomically (temporary file + rename)."""
    from .io import atomic_path

    text = format_calib(matrices)
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)
