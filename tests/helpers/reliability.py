"""Helpers of the reliability tests: crafted PNGs, a full file system, a tiny data set."""
from __future__ import annotations

import contextlib
import errno
import hashlib
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np

from helpers import synth_root


def _chunk(ctype: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", zlib.crc32(ctype + body) & 0xFFFFFFFF)


def png_bytes(width: int, height: int, bit_depth: int, colour: int, rows: int | None = None,
              raw: bytes | None = None) -> bytes:
    """A PNG whose image data is a valid zlib stream of ``rows`` rows (default all)."""
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[colour]
    stride = width * channels * bit_depth // 8
    if raw is None:
        rows = height if rows is None else rows
        line = bytes((i * 7 + 1) % 256 for i in range(stride))
        raw = b"".join(b"\x00" + line for _ in range(rows))
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw))
            + _chunk(b"IEND", b""))


def tree_digest(root: Path) -> dict[str, str]:
    """sha1 of every file under ``root`` (to show that inputs were not changed)."""
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def temp_files(root: Path) -> list[Path]:
    """Temporary files of the atomic writer (or hidden set folders) left under ``root``."""
    from sneroadseg.io import is_temp_name

    return [p for p in root.rglob(".*") if is_temp_name(p.name) or "sneroadseg-tmp" in p.name]


@contextlib.contextmanager
def full_filesystem(where: Path, monkeypatch):
    """A folder on a file system with no free space.

    A small tmpfs, filled up, where the test may mount one (root); otherwise
    every file opened for writing under ``where`` raises ENOSPC on write
    (an injected full disk).
    """
    where.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                             capture_output=True).returncode == 0
    try:
        if mounted:
            try:
                with open(where / ".filler", "wb") as fh:
                    while True:
                        fh.write(b"\0" * 4096)
                        fh.flush()
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
        else:
            _inject_enospc(where, monkeypatch)
        yield where
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(where)], check=False)


def _inject_enospc(where: Path, monkeypatch) -> None:
    import builtins
    import io as _io

    real_open = builtins.open
    root = str(where.resolve())

    class FullFile:
        def __init__(self, fh):
            self._fh = fh

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self._fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._fh.close()

    def fake_open(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        if isinstance(file, (str, Path)) and any(c in mode for c in "wax+") and \
                str(Path(file).resolve()).startswith(root):
            return FullFile(fh)
        return fh

    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(_io, "open", fake_open)


def make_dataset(root: Path, count: int = 3, size=(64, 32), seed: int = 0, lidar: bool = False) -> Path:
    """A tiny rendered KITTI-layout root (``root/training/...``)."""
    synth_root(root, count, seed, size, lidar=lidar)
    return root


def write_predictions(root: Path, out: Path) -> Path:
    """Confidence PNGs named like the ground truth of ``root/training`` (from the ground truth)."""
    from sneroadseg.io import read_rgb, write_png

    out.mkdir(parents=True, exist_ok=True)
    for gt in sorted((root / "training" / "gt_image_2").glob("*.png")):
        rgb = read_rgb(gt)
        write_png(out / gt.name, np.where(rgb[..., 2] > 0, 200, 30).astype(np.uint8))
    return out
