"""Image files: PNG reading and atomic writing, KITTI ``depth_u16`` maps.

Writers go through a temporary file in the destination folder and an atomic
rename, so an interrupted run never leaves a half-written PNG behind.

>>> import numpy as np, tempfile, os
>>> d = tempfile.mkdtemp()
>>> z = np.array([[1.5, 0.0], [2.25, 10.0]], np.float32)
>>> write_depth_u16(os.path.join(d, "z.png"), z)
>>> read_depth_u16(os.path.join(d, "z.png")).tolist()
[[1.5, 0.0], [2.25, 10.0]]
"""
from __future__ import annotations

import contextlib
import functools
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image

PathLike = str | os.PathLike

#: KITTI's depth_u16 maps hold millimetres.
DEPTH_U16_SCALE = 1000.0


def _open(path: PathLike) -> Image.Image:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        img = Image.open(path)
        img.load()
    except Exception as exc:  # PIL raises many types for broken files
        raise ValueError(f"{path}: not a readable image ({exc})") from exc
    return img


def read_rgb(path: PathLike) -> np.ndarray:
    """An 8-bit image as ``H x W x 3`` uint8 RGB (grey and RGBA are converted)."""
    img = _open(path)
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.asarray(img, dtype=np.uint8)


def read_gray8(path: PathLike) -> np.ndarray:
    """An 8-bit single-channel image as ``H x W`` uint8."""
    img = _open(path)
    if img.mode not in ("L", "P"):
        raise ValueError(f"{path}: expected an 8-bit grey PNG, got mode {img.mode}")
    return np.asarray(img.convert("L"), dtype=np.uint8)


def read_u16(path: PathLike) -> np.ndarray:
    """A 16-bit single-channel PNG as ``H x W`` uint16."""
    img = _open(path)
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise ValueError(f"{path}: expected a 16-bit single-channel PNG, got mode {img.mode}")
    arr = np.asarray(img)
    if arr.dtype != np.uint16:
        if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
            raise ValueError(f"{path}: values outside the 16-bit range")
        arr = arr.astype(np.uint16)
    return arr


def read_depth_u16(path: PathLike, scale: float = DEPTH_U16_SCALE) -> np.ndarray:
    """A KITTI ``depth_u16`` PNG as float32 metres (``value / scale``); 0 = no depth."""
    return (read_u16(path).astype(np.float32) / np.float32(scale)).astype(np.float32)


@functools.cache
def _umask() -> int:
    mask = os.umask(0)  # the only way to read it; once, as it changes a process-wide setting
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str = ".tmp") -> Iterator[str]:
    """A temporary file name beside ``path``, for writing ``path`` atomically.

    Write the file under the yielded name; when the block ends it gets the
    usual file mode (mkstemp makes 0600) and is renamed over ``path``, so a
    reader never sees a half-written file. If the block raises, it is removed.
    ``suffix`` matters to writers that pick the format by name (``np.save``
    adds ``.npy`` otherwise). The folder is created.

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "sub", "a.txt")
    >>> with atomic_path(p) as tmp:
    ...     _ = open(tmp, "w").write("done")
    >>> open(p).read()
    'done'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _atomic_save(path: PathLike, img: Image.Image, **kwargs) -> None:
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG", **kwargs)


def write_png(path: PathLike, array: np.ndarray) -> None:
    """Write uint8 (``H x W`` or ``H x W x 3|4``) or uint16 ``H x W`` as PNG, atomically."""
    a = np.ascontiguousarray(array)
    if a.dtype == np.uint16 and a.ndim == 2:
        img = Image.fromarray(a)  # 16-bit grey
    elif a.dtype == np.uint8 and (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))):
        img = Image.fromarray(a)
    else:
        raise ValueError(f"write_png: unsupported array {a.dtype} of shape {a.shape}")
    _atomic_save(path, img)


def write_depth_u16(path: PathLike, depth: np.ndarray, scale: float = DEPTH_U16_SCALE) -> None:
    """Metric depth to a ``depth_u16`` PNG (rounded to 1/scale; invalid and <= 0 become 0)."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {z.shape}")
    v = np.where(np.isfinite(z) & (z > 0), np.rint(z * scale), 0)
    if v.max(initial=0) > 65535:
        raise ValueError(f"depth above {65535 / scale:.3f} m does not fit depth_u16 at scale {scale}")
    write_png(path, v.astype(np.uint16))
