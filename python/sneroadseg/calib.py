"""KITTI calibration files and the one type that holds them: :class:`Calibration`.

A calib file has one ``KEY: v1 v2 ...`` line per matrix. Everything that
reads one (intrinsics for SNE+, ``P2``/``P3`` for stereo, ``Tr_velo_to_cam``
for LiDAR, ``Tr_cam_to_road`` for the bird's-eye view) goes through
:class:`Calibration`, so every error names the file it came from.

>>> import numpy as np, tempfile, os
>>> P2 = np.array([[700., 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
>>> road = np.array([[1., 0, 0, 0], [0, 1, 0, -1.6], [0, 0, 1, 0]])
>>> c = Calibration(P2=P2, R0_rect=np.eye(3), Tr_cam_to_road=road)
>>> c.intrinsics
(700.0, 700.0, 600.0, 180.0)
>>> a, b, w = c.road_to_image @ np.array([0.0, 10.0, 1.0])   # 10 m ahead
>>> round(float(a / w), 3), round(float(b / w), 3)
(600.0, 292.0)
>>> p = os.path.join(tempfile.mkdtemp(), "calib.txt")
>>> c.write(p)
>>> np.allclose(Calibration.from_file(p).road_to_image, c.road_to_image)
True
>>> Calibration.from_file(p).baseline
Traceback (most recent call last):
...
ValueError: ...calib.txt: missing key P3 (has: P2, R0_rect, Tr_cam_to_road)
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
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
    non-numeric value, a known key with the wrong number of values or a key
    given twice (which of the two would be meant is anyone's guess).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calib file")
    out: dict[str, np.ndarray] = {}
    first_line: dict[str, int] = {}
    for lineno, raw in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise ValueError(f"{path}:{lineno}: malformed line (expected 'KEY: v1 v2 ...'): {raw!r}")
        if key in first_line:
            raise ValueError(f"{path}:{lineno}: duplicate key {key} (first on line {first_line[key]}); "
                             "give each matrix once")
        first_line[key] = lineno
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


def pad4(m: np.ndarray) -> np.ndarray:
    """A 3 x 3 or 3 x 4 matrix as 4 x 4, with the homogeneous row/column added (KITTI's devkit)."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


#: Largest condition number of a matrix that must be invertible (``Tr_*``, the
#: left 3 x 3 block of a ``P``); a larger one is taken as singular.
MAX_CONDITION = 1e12

#: How far ``R0_rect @ R0_rect.T`` may be from the identity (entries are
#: printed with 7 digits in KITTI's files: about 1e-7 off).
ROTATION_TOLERANCE = 1e-3


def _check_projection(p: np.ndarray, name: str, where: str) -> None:
    """A camera's 3 x 4 projection: positive focal lengths, an invertible left 3 x 3 block."""
    fx, fy = float(p[0, 0]), float(p[1, 1])
    if not (fx > 0 and fy > 0):
        raise ValueError(f"{where or 'calib: '}{name} has focal lengths fx={fx:g}, fy={fy:g}; "
                         "both must be positive")
    if not np.linalg.cond(p[:, :3]) <= MAX_CONDITION:
        raise ValueError(f"{where or 'calib: '}{name} is singular (its left 3 x 3 block is not invertible)")


def _check_rigid(m: np.ndarray, name: str, where: str) -> None:
    """A 3 x 4 transform ``[R | t]`` that can be inverted."""
    if not np.linalg.cond(pad4(m)) <= MAX_CONDITION:
        raise ValueError(f"{where or 'calib: '}{name} is singular (not a rigid transform); "
                         "an invertible one is needed")


def _check_rotation(r: np.ndarray, name: str, where: str) -> None:
    """A 3 x 3 rotation: orthonormal (within :data:`ROTATION_TOLERANCE`), determinant +1."""
    off = float(np.abs(r @ r.T - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if off > ROTATION_TOLERANCE or det <= 0:
        what = "singular" if abs(det) < 1e-6 else "not a rotation"
        raise ValueError(f"{where or 'calib: '}{name} is {what} (R R^T differs from I by {off:.3g}, "
                         f"det {det:.3g}); a rectifying rotation is needed")


#: The check of each matrix a command reads; every Calibration passes them all.
_CHECKS = {"P2": _check_projection, "P3": _check_projection, "R0_rect": _check_rotation,
           "Tr_velo_to_cam": _check_rigid, "Tr_cam_to_road": _check_rigid}


def _matrix(value, shape: tuple[int, int], name: str, where: str) -> np.ndarray:
    m = np.asarray(value, dtype=np.float64)
    if m.shape == (shape[0] * shape[1],):  # a flat row-major list, as in the file
        m = m.reshape(shape)
    if m.shape != shape:
        raise ValueError(f"{where}{name} must have shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{where}{name} has non-finite entries")
    return m


@dataclass
class Calibration:
    """The matrices of one KITTI calib file.

    ``P2`` (3x4) projects rectified camera coordinates into image 2, ``R0_rect``
    (3x3) rectifies, ``Tr_cam_to_road`` (3x4, optional) maps rectified camera to
    road coordinates (X right, Y down, road plane at Y = 0, Z forward).
    ``extra`` holds every further matrix (``P3``, ``Tr_velo_to_cam``, ...),
    kept and written back in order. ``source`` is the file it came from, named
    in every error.

    Every calibration is checked once, when it is made, whatever command
    reads it: ``P2`` and ``P3`` need positive focal lengths and an
    invertible 3 x 3 block, ``R0_rect`` must be a rotation, ``Tr_velo_to_cam``
    and ``Tr_cam_to_road`` invertible; ``ValueError`` names the file and
    the matrix otherwise.
    """

    P2: np.ndarray
    R0_rect: np.ndarray = field(default_factory=lambda: np.eye(3))
    Tr_cam_to_road: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        where = self._where()
        self.P2 = _matrix(self.P2, (3, 4), "P2", where)
        self.R0_rect = _matrix(self.R0_rect, (3, 3), "R0_rect", where)
        if self.Tr_cam_to_road is not None:
            self.Tr_cam_to_road = _matrix(self.Tr_cam_to_road, (3, 4), "Tr_cam_to_road", where)
        self.extra = {k: (_matrix(v, MATRIX_SHAPES[k], k, where) if k in MATRIX_SHAPES
                          else np.asarray(v, dtype=np.float64)) for k, v in self.extra.items()}
        for key, value in self.matrices().items():
            if key in _CHECKS:
                _CHECKS[key](value, key, where)

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    # -- reading and writing -------------------------------------------------

    @classmethod
    def from_entries(cls, entries: Mapping[str, np.ndarray], source: str | os.PathLike | None = None
                     ) -> Calibration:
        """From ``KEY -> matrix`` entries: ``P2`` required, ``R0_rect`` identity when absent."""
        src = None if source is None else str(source)
        if "P2" not in entries:
            where = f"{src}: " if src else ""
            raise ValueError(f"{where}missing key P2 (has: {', '.join(entries) or 'nothing'})")
        extra = {k: v for k, v in entries.items() if k not in ("P2", "R0_rect", "Tr_cam_to_road")}
        r0 = entries.get("R0_rect")
        return cls(P2=entries["P2"], R0_rect=np.eye(3) if r0 is None else r0,
                   Tr_cam_to_road=entries.get("Tr_cam_to_road"), extra=extra, source=src)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Calibration:
        """Read a KITTI calib file; ``ValueError`` names the file (and line) when it is wrong.

        ``R0_rect`` defaults to identity when absent (some road calib files
        written by tools omit it), ``Tr_cam_to_road`` may be absent (then
        :attr:`road_to_image` raises).
        """
        return cls.from_entries(parse_calib(path), source=path)

    @classmethod
    def of(cls, calib: Calibration | Mapping[str, np.ndarray] | str | os.PathLike) -> Calibration:
        """``calib`` itself, or the calibration of a ``KEY -> matrix`` mapping or a calib file."""
        if isinstance(calib, Calibration):
            return calib
        if isinstance(calib, Mapping):
            return cls.from_entries(calib)
        return cls.from_file(calib)

    def matrices(self) -> dict[str, np.ndarray]:
        """All matrices by KITTI key, in file order (P2, R0_rect, Tr_cam_to_road, extras)."""
        out: dict[str, np.ndarray] = {"P2": self.P2, "R0_rect": self.R0_rect}
        if self.Tr_cam_to_road is not None:
            out["Tr_cam_to_road"] = self.Tr_cam_to_road
        out.update(self.extra)
        return out

    def require(self, key: str) -> np.ndarray:
        """The matrix ``key``, or a ``ValueError`` naming the file and the missing key."""
        m = self.matrices()
        if key not in m:
            raise ValueError(f"{self._where()}missing key {key} (has: {', '.join(m)})")
        return m[key]

    def to_text(self) -> str:
        """The calib file text: one ``KEY: v1 v2 ...`` line per matrix."""
        return format_calib(self.matrices())

    def write(self, path: str | os.PathLike) -> None:
        """Write the calib file atomically."""
        write_calib(path, self.matrices())

    # -- derived geometry ----------------------------------------------------

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic part of ``P2``."""
        return self.P2[:, :3].copy()

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, u0, v0)`` of camera 2, as SNE+ needs them.

        A zero focal length projects nothing and a negative one mirrors the
        image: both are refused, naming the file.
        """
        p = self.P2
        _check_projection(p, "P2", self._where())  # checked when made; P2 may have been replaced since
        return float(p[0, 0]), float(p[1, 1]), float(p[0, 2]), float(p[1, 2])

    @property
    def baseline(self) -> tuple[float, float]:
        """``(fx, B)`` of the rectified stereo pair (camera 2, camera 3), from ``P2`` and ``P3``.

        ``P = K [I | t]`` with ``P[0, 3] = fx * t_x``, so
        ``B = (P2[0, 3] - P3[0, 3]) / fx`` (camera 3 right of camera 2).
        """
        where = self._where() or "calib: "
        p2, p3 = self.P2, self.require("P3")
        fx = float(p2[0, 0])
        if not fx > 0:
            raise ValueError(f"{where}P2 has a non-positive focal length {fx}")
        if not np.isclose(p3[0, 0], fx, rtol=1e-6):
            raise ValueError(f"{where}P2 and P3 have different focal lengths ({fx} vs {p3[0, 0]}): not rectified")
        b = float((p2[0, 3] - p3[0, 3]) / fx)
        if not b > 0:
            raise ValueError(f"{where}stereo baseline from P2/P3 is {b:.4f} m; expected camera 3 right of camera 2")
        return fx, b

    @property
    def velo_to_rect(self) -> np.ndarray:
        """``R0_rect @ Tr_velo_to_cam`` as 4 x 4: LiDAR to rectified camera coordinates."""
        return pad4(self.R0_rect) @ pad4(self.require("Tr_velo_to_cam"))

    @property
    def road_to_image(self) -> np.ndarray:
        """``Tr33``: road plane ``(X, Z, 1)`` -> homogeneous 1-based image pixels.

        ``Tr = P2 @ R0 @ inv(Tr_cam_to_road)`` with 4x4 padding, keeping the
        columns of X, Z and the translation (Y = 0 on the road plane).
        """
        if self.Tr_cam_to_road is None:
            raise ValueError(f"{self._where()}calibration has no Tr_cam_to_road; the bird's-eye view needs it")
        _check_rigid(self.Tr_cam_to_road, "Tr_cam_to_road", self._where())
        _check_projection(self.P2, "P2", self._where())
        _check_rotation(self.R0_rect, "R0_rect", self._where())
        tr = self.P2 @ pad4(self.R0_rect) @ np.linalg.inv(pad4(self.Tr_cam_to_road))
        return np.ascontiguousarray(tr[:, [0, 2, 3]])


def intrinsics_from_calib(path: str | os.PathLike) -> tuple[float, float, float, float]:
    """``(fx, fy, u0, v0)`` of camera 2 from a calib file (``Calibration.from_file(path).intrinsics``).

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "c.txt")
    >>> _ = open(p, "w").write("P2: 721.5 0 609.5 44.8 0 721.5 172.8 0.2 0 0 1 0.003\\n")
    >>> intrinsics_from_calib(p)
    (721.5, 721.5, 609.5, 172.8)
    """
    return Calibration.from_file(path).intrinsics


__all__ = ["Calibration", "MATRIX_SHAPES", "parse_calib", "format_calib", "write_calib", "pad4",
           "intrinsics_from_calib"]
