"""Image files: PNG reading (OpenCV, with checks before decoding) and atomic writing, KITTI ``depth_u16`` maps.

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
import ctypes
import errno
import functools
import glob
import os
import re
import struct
import sys
import tempfile
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

PathLike = str | os.PathLike

#: KITTI's depth_u16 maps hold millimetres.
DEPTH_U16_SCALE = 1000.0

#: Largest image (in pixels) any reader or size option accepts: 2**25, e.g.
#: 8192 x 4096, 27 times a KITTI frame. Checked from the header, before decoding.
MAX_IMAGE_PIXELS = 1 << 25

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}  # allowed bit depths


class DiskFullError(OSError):
    """Writing ``filename`` failed because its file system is full (nothing was left behind)."""

    def __str__(self) -> str:
        return f"{self.filename}: cannot write: disk full (no space left on device); nothing was written"


def check_pixels(width: int, height: int, where: str) -> None:
    """``ValueError`` naming ``where`` unless ``1 <= width * height <= MAX_IMAGE_PIXELS``."""
    if width < 1 or height < 1:
        raise ValueError(f"{where}: image size {width} x {height} is empty")
    if width * height > MAX_IMAGE_PIXELS:
        raise ValueError(f"{where}: {width} x {height} pixels is more than the limit of "
                         f"{MAX_IMAGE_PIXELS} pixels (sneroadseg.io.MAX_IMAGE_PIXELS)")


def _parse_header(path: PathLike, head: bytes) -> tuple[int, int, int, int, int]:
    if head[:8] != PNG_SIGNATURE:
        raise ValueError(f"{path}: not a PNG file")
    if len(head) < 33 or head[12:16] != b"IHDR" or struct.unpack(">I", head[8:12])[0] != 13:
        raise ValueError(f"{path}: PNG header (IHDR) is missing or cut short")
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", head[16:29])
    if colour not in _PNG_CHANNELS or depth not in _PNG_DEPTHS[colour] or interlace not in (0, 1):
        raise ValueError(f"{path}: invalid PNG header (bit depth {depth}, colour type {colour}, "
                         f"interlace {interlace})")
    return w, h, depth, colour, interlace


def read_png_header(path: PathLike) -> tuple[int, int, int, int, int]:
    """``(width, height, bit_depth, colour_type, interlace)`` from a PNG's IHDR, without decoding.

    Raises ``ValueError`` naming the file when it is not a PNG or the IHDR is short or invalid.
    """
    with open(path, "rb") as fh:
        head = fh.read(33)
    return _parse_header(path, head)


def png_size(path: PathLike) -> tuple[int, int]:
    """``(height, width)`` of a PNG from its header; ``FileNotFoundError`` / ``ValueError`` naming the file."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    w, h, *_ = read_png_header(path)
    return h, w


def _png_data_size(w: int, h: int, depth: int, colour: int, interlace: int) -> int:
    """Bytes of filtered scanlines a complete image holds (filter byte + packed row per row)."""
    bits = depth * _PNG_CHANNELS[colour]

    def rows(pw: int, ph: int) -> int:
        return 0 if pw == 0 or ph == 0 else ph * (1 + (pw * bits + 7) // 8)

    if not interlace:
        return rows(w, h)
    # Adam7: (x0, y0, dx, dy) of the seven passes.
    passes = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
    return sum(rows((w - x0 + dx - 1) // dx, (h - y0 + dy - 1) // dy) for x0, y0, dx, dy in passes)


def check_png(path: PathLike, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[int, int, int, int, int]:
    """The header of a PNG that is within ``max_pixels`` and whose image data is complete.

    A PNG whose compressed data is a valid stream of fewer rows than the
    header says would otherwise decode with the missing rows as 0. The data
    is inflated in bounded pieces and only counted, so a compression bomb
    costs no memory. Raises ``ValueError`` naming the file.
    """
    w, h, depth, colour, interlace = read_png_header(path)
    if w * h > max_pixels:
        check_pixels(w, h, str(path))
        raise ValueError(f"{path}: {w} x {h} pixels is more than the limit of {max_pixels}")
    expected = _png_data_size(w, h, depth, colour, interlace)
    inflate, got = zlib.decompressobj(), 0
    with open(path, "rb") as fh:
        fh.seek(8)
        while got < expected:
            head = fh.read(8)
            if len(head) < 8:
                break
            length, ctype = struct.unpack(">I4s", head)
            if ctype == b"IEND":
                break
            if ctype != b"IDAT":
                fh.seek(length + 4, os.SEEK_CUR)
                continue
            left = length
            while left > 0 and got < expected:
                block = fh.read(min(left, 1 << 16))
                if not block:
                    break
                left -= len(block)
                data = block
                while data and got < expected:
                    try:
                        out = inflate.decompress(data, 1 << 20)
                    except zlib.error as exc:
                        raise ValueError(f"{path}: corrupt PNG image data ({exc})") from None
                    got += len(out)
                    data = inflate.unconsumed_tail
                    if inflate.eof:
                        break
                if inflate.eof:
                    break
            if inflate.eof:
                break
            fh.seek(left + 4, os.SEEK_CUR)  # the rest of the chunk and its CRC
    if got < expected:
        row = expected // h if not interlace else 0
        rows = f" ({got // row} of {h} rows)" if row else ""
        raise ValueError(f"{path}: truncated PNG: its image data holds {got} of {expected} bytes{rows}")
    return w, h, depth, colour, interlace


#: What a PNG decodes to, by IHDR colour type (for messages).
_PNG_KINDS = {0: "grey", 2: "RGB", 3: "palette", 4: "grey + alpha", 6: "RGBA"}


def _describe(depth: int, colour: int) -> str:
    return f"a {depth}-bit {_PNG_KINDS[colour]} PNG"


def _check_chunks(path: PathLike, data: bytes) -> None:
    """Every chunk complete with its CRC correct, up to IEND; ``ValueError`` otherwise.

    Costs a CRC pass over the file, no inflating. A file cut short (no IEND,
    a chunk running past the end) or with a damaged byte is refused here,
    before the decoder sees it (libpng would report it on stderr).
    """
    view, pos, n = memoryview(data), 8, len(data)
    while True:
        if pos + 12 > n:
            raise ValueError(f"{path}: PNG cut short (no IEND chunk)")
        length, ctype = struct.unpack_from(">I4s", data, pos)
        end = pos + 12 + length
        if end > n:
            raise ValueError(f"{path}: PNG cut short (the {ctype.decode('latin-1')!r} chunk runs past the end)")
        if zlib.crc32(view[pos + 4:end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            raise ValueError(f"{path}: damaged PNG (CRC mismatch in the {ctype.decode('latin-1')!r} chunk)")
        if ctype == b"IEND":
            return
        pos = end


def _decode(path: PathLike, refuse=None) -> tuple[np.ndarray, int, int]:
    """``(array, bit_depth, colour_type)`` of a PNG, decoded by OpenCV as stored.

    ``refuse(bit_depth, colour_type)`` returns why the caller cannot use
    such a PNG (an error message), or None; it is asked before decoding.

    ``cv2.imdecode(..., IMREAD_UNCHANGED)`` of the checked bytes: grey is
    ``H x W``, colour is BGR or BGRA (palette and tRNS expanded), 16-bit
    stays uint16. Before decoding: the header (size limit), the file size
    (at most what the header's image could take, so no huge read) and every
    chunk's CRC. ``ValueError`` naming the file for anything else than a
    complete PNG; the truncation messages of :func:`check_png`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, "rb") as fh:
        head = fh.read(33)
        if head[:8] != PNG_SIGNATURE:
            raise ValueError(f"{path}: not a PNG file (sneroadseg reads PNG images only)")
        w, h, depth, colour, _ = _parse_header(path, head)
        why = refuse(depth, colour) if refuse is not None else None
        if why:
            raise ValueError(f"{path}: {why}, got {_describe(depth, colour)}")
        check_pixels(w, h, str(path))
        raw = _png_data_size(w, h, depth, colour, 0)
        size = os.fstat(fh.fileno()).st_size
        if size > 2 * raw + (64 << 20):  # zlib never doubles data; 64 MiB of metadata is plenty
            raise ValueError(f"{path}: {size} bytes is far more than a {w} x {h} PNG can need")
        fh.seek(0)
        data = fh.read()
    try:
        _check_chunks(path, data)
    except ValueError:
        check_png(path)  # missing rows are named as such ("truncated PNG ... (5 of 10 rows)")
        raise
    with _quiet_libpng():
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        check_png(path)  # the exact message for image data with missing rows
        raise ValueError(f"{path}: corrupt PNG image data (the decoder refused it)")
    return img, depth, colour


@functools.cache
def _c_stderr() -> tuple[ctypes.c_void_p, int] | None:
    """C's ``stderr`` (the stdio variable) and a stdio stream on the null device; None where
    the C library does not export ``stderr`` by that name (not glibc or musl)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        var = ctypes.c_void_p.in_dll(libc, "stderr")
        libc.fopen.restype = ctypes.c_void_p
        libc.fopen.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        null = libc.fopen(os.devnull.encode(), b"w")
    except (OSError, ValueError, AttributeError):
        return None
    return (var, null) if null else None


_quiet_lock = threading.Lock()
_quiet_users = 0
_quiet_saved: int | None = None


@contextlib.contextmanager
def _quiet_libpng() -> Iterator[None]:
    """Keep libpng's own report of a damaged PNG off the terminal while OpenCV decodes.

    libpng prints ``libpng error: Not enough image data`` (and warnings) on C's
    ``stderr`` before OpenCV gives up, beside the one-line error the caller
    raises for the same file. While a decode runs, that stdio stream points
    at the null device. Python's ``sys.stderr`` writes to file descriptor 2
    directly, so messages and progress bars, of this thread or another, are
    not affected; decodes in several threads share one switch (counted).
    """
    global _quiet_users, _quiet_saved
    handle = _c_stderr()
    if handle is None:
        yield
        return
    var, null = handle
    with _quiet_lock:
        if _quiet_users == 0:
            _quiet_saved, var.value = var.value, null
        _quiet_users += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_users -= 1
            if _quiet_users == 0:
                var.value = _quiet_saved


def _quiet_reset_in_child() -> None:
    """A child forked while another thread decoded gets C's ``stderr`` back (and a free lock)."""
    global _quiet_users, _quiet_lock
    handle = _c_stderr() if _quiet_users else None
    if handle is not None:
        handle[0].value = _quiet_saved
    _quiet_users, _quiet_lock = 0, threading.Lock()


os.register_at_fork(after_in_child=_quiet_reset_in_child)


def read_rgb(path: PathLike) -> np.ndarray:
    """An 8-bit PNG as ``H x W x 3`` uint8 RGB (grey, palette and alpha ones converted)."""
    img, _, _ = _decode(path, lambda depth, colour: "expected an 8-bit image" if depth == 16 else None)
    code = {2: cv2.COLOR_GRAY2RGB, 3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}[img.ndim if img.ndim == 2 else img.shape[2]]
    return cv2.cvtColor(img, code)


def read_rgb16(path: PathLike) -> np.ndarray:
    """A 16-bit RGB PNG as ``H x W x 3`` uint16 in R, G, B order."""
    img, _, _ = _decode(path, lambda depth, colour: None if colour == 2 and depth == 16
                        else "expected a 16-bit RGB PNG")
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def _luminance(bgr: np.ndarray) -> np.ndarray:
    """ITU-R 601 luma in 16-bit fixed point, rounded: ``(19595 R + 38470 G + 7471 B + 2**15) >> 16``."""
    b, g, r = (bgr[..., i].astype(np.uint32) for i in range(3))
    return ((19595 * r + 38470 * g + 7471 * b + 0x8000) >> 16).astype(np.uint8)


def read_gray8(path: PathLike) -> np.ndarray:
    """An 8-bit (or fewer bits) grey PNG as ``H x W`` uint8; a palette one as its colours' luma."""
    img, _, colour = _decode(path, lambda depth, colour: None if colour == 3 or (colour == 0 and depth <= 8)
                             else "expected an 8-bit grey PNG")
    return _luminance(img) if colour == 3 else img


def read_u16(path: PathLike) -> np.ndarray:
    """A 16-bit single-channel PNG as ``H x W`` uint16."""
    img, _, _ = _decode(path, lambda depth, colour: None if colour == 0 and depth == 16
                        else "expected a 16-bit single-channel PNG")
    return img


def read_depth_u16(path: PathLike, scale: float = DEPTH_U16_SCALE) -> np.ndarray:
    """A KITTI ``depth_u16`` PNG as float32 metres (``value / scale``); 0 = no depth."""
    return (read_u16(path).astype(np.float32) / np.float32(scale)).astype(np.float32)


@functools.cache
def current_umask() -> int:
    """The process's umask (the permission bits a new file does not get)."""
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
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}.", suffix=suffix, dir=path.parent)
    except OSError as exc:
        raise disk_full_error(exc, path) from None
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) or is_disk_full(exc):
            raise disk_full_error(exc, path) from None
        raise


#: Every temporary name :func:`atomic_path` makes carries this mark, so a
#: stale one left by a killed run is recognisable:
#: ``.<name>.sneroadseg-tmp.<8 random characters><suffix>``.
TEMP_MARK = ".sneroadseg-tmp"
_TEMP_RE = re.compile(r"^\..+" + re.escape(TEMP_MARK) + r"\.[a-z0-9_]{8}[^/]*$")


#: NumPy's message for a short write (``tofile``, ``np.save`` to a real file):
#: an OSError without errno, e.g. "24576 requested and 10208 written".
_SHORT_WRITE = re.compile(r"\d+ requested and \d+ written")


def is_disk_full(exc: BaseException) -> bool:
    """True for ENOSPC, also when a library wraps it (torch's writer raises RuntimeError)
    or reports it as a short write (NumPy: "24576 requested and 10208 written": a local
    file is written short only when its file system is out of space or quota)."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT) or (
            exc.errno is None and _SHORT_WRITE.fullmatch(str(exc).strip()) is not None)
    return isinstance(exc, RuntimeError) and ("No space left on device" in str(exc)
                                              or "errno 28" in str(exc).lower())


def disk_full_error(exc: BaseException, path: Path) -> BaseException:
    """A :class:`DiskFullError` naming ``path`` for ENOSPC; other errors as they are."""
    if is_disk_full(exc):
        return DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    return exc


def is_temp_name(name: str, outputs: tuple[str, ...] = ()) -> bool:
    """Whether ``name`` is a temporary file name :func:`atomic_path` makes.

    With ``outputs`` (file names a run writes), the unmarked names of older
    versions (``.<output>.<8 random characters><suffix>``) count too.
    """
    if _TEMP_RE.match(name):
        return True
    return any(re.fullmatch(re.escape(f".{o}.") + r"[a-z0-9_]{8}(\.[A-Za-z0-9]+)?", name) for o in outputs)


def stale_temps_of(path: PathLike, suffix: str = ".tmp") -> list[Path]:
    """The temporary files ``atomic_path(path, suffix)`` makes that a killed run left beside ``path``.

    Exact names only (``.<name>.sneroadseg-tmp.<8 characters><suffix>``):
    a writer of ``path`` calls it before writing, and a user's file of any
    other name is never among them.
    """
    path = Path(path)
    exact = re.compile(re.escape(f".{path.name}{TEMP_MARK}.") + "[a-z0-9_]{8}" + re.escape(suffix))
    return [p for p in path.parent.glob(f".{glob.escape(path.name)}{TEMP_MARK}.*")
            if exact.fullmatch(p.name) and p.is_file() and not p.is_symlink()]


def remove_stale_temps(folder: PathLike, outputs: tuple[str, ...] = (), recursive: bool = False) -> list[Path]:
    """Delete the temporary files :func:`atomic_path` left in ``folder`` when a run was killed.

    Only names that :func:`is_temp_name` recognises are touched. Call it when
    a run that owns ``folder`` starts (no other writer is active there).
    Returns what was removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = folder.rglob(".*") if recursive else folder.glob(".*")
    removed = []
    for p in found:
        if is_temp_name(p.name, outputs) and p.is_file() and not p.is_symlink():
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def write_text(path: PathLike, text: str) -> None:
    """Write a text file (UTF-8) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


#: zlib level of written PNGs (6, zlib's default: the sizes Pillow wrote).
PNG_COMPRESSION = 6
#: zlib level of overlay PNGs (pictures for people): about 5x faster to write than
#: level 6 on a 1248 x 384 frame for a file about 10 % larger, which keeps a
#: pipelined ``predict`` closer to the network's own rate.
FAST_PNG_COMPRESSION = 1


def write_png(path: PathLike, array: np.ndarray, compression: int = PNG_COMPRESSION) -> None:
    """Write uint8 (``H x W`` grey or ``H x W x 3|4`` RGB/RGBA) or uint16 ``H x W`` as PNG, atomically.

    ``path`` must end in ``.png``: a name of another format is refused, not
    written as PNG under it. ``compression`` is zlib's level, 0..9 (the
    pixels are the same at every level).
    """
    if isinstance(compression, bool) or not isinstance(compression, int) or not 0 <= compression <= 9:
        raise ValueError(f"compression must be a zlib level 0..9, got {compression!r}")
    if Path(path).suffix.lower() != ".png":
        raise ValueError(f"{path}: give a .png name (images are written as PNG)")
    a = np.asarray(array)
    if a.dtype == np.uint16 and a.ndim == 2 or a.dtype == np.uint8 and a.ndim == 2:
        out = a
    elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] in (3, 4):
        out = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2BGR if a.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    else:
        raise ValueError(f"write_png: unsupported array {a.dtype} of shape {a.shape}")
    if 0 in a.shape[:2]:
        raise ValueError(f"write_png: an empty image ({a.shape}) cannot be written")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(out), [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise ValueError(f"{path}: the PNG encoder failed")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(buf.tobytes())


def write_depth_u16(path: PathLike, depth: np.ndarray, scale: float = DEPTH_U16_SCALE) -> None:
    """Metric depth to a ``depth_u16`` PNG (rounded to 1/scale; invalid and <= 0 become 0)."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {z.shape}")
    v = np.where(np.isfinite(z) & (z > 0), np.rint(z * scale), 0)
    if v.max(initial=0) > 65535:
        raise ValueError(f"depth above {65535 / scale:.3f} m does not fit depth_u16 at scale {scale}")
    write_png(path, v.astype(np.uint16))
