"""PNG reading and writing through OpenCV: every PNG kind against an independent decoder, and the refusals."""
from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from sneroadseg import io as sio


def _chunk(ctype: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", zlib.crc32(ctype + body) & 0xFFFFFFFF)


def _png(w, h, depth, colour, seed=0, trns=False):
    """A PNG of random samples (any colour type and bit depth, a palette for type 3)."""
    rng = np.random.default_rng(seed)
    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}[colour]
    stride = (w * channels * depth + 7) // 8
    extra = b""
    if colour == 3:
        n = 2 ** depth
        extra += _chunk(b"PLTE", rng.integers(0, 256, (n, 3), dtype=np.uint8).tobytes())
        if trns:
            extra += _chunk(b"tRNS", rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    rows = b"".join(b"\x00" + rng.integers(0, 256, stride, dtype=np.uint8).tobytes() for _ in range(h))
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + extra + _chunk(b"IDAT", zlib.compress(rows))
            + _chunk(b"IEND", b""))


def _pillow(data: bytes, mode: str) -> np.ndarray:
    import warnings

    with warnings.catch_warnings():   # Pillow's advice on palette transparency
        warnings.simplefilter("ignore", UserWarning)
        return np.asarray(Image.open(io.BytesIO(data)).convert(mode))


KINDS_8BIT = [(0, 2), (0, 4), (0, 8), (2, 8), (3, 1), (3, 2), (3, 4), (3, 8), (4, 8), (6, 8)]


@pytest.mark.parametrize("colour,depth", KINDS_8BIT)
def test_read_rgb_matches_pillow(tmp_path, colour, depth):
    for trns in (False, True):
        data = _png(13, 9, depth, colour, seed=depth, trns=trns and colour == 3)
        if trns and colour != 3:
            continue
        p = tmp_path / "x.png"
        p.write_bytes(data)
        got = sio.read_rgb(p)
        assert got.dtype == np.uint8 and got.shape == (9, 13, 3)
        assert np.array_equal(got, _pillow(data, "RGB"))


@pytest.mark.parametrize("colour,depth", [(0, 2), (0, 4), (0, 8), (3, 2), (3, 8)])
def test_read_gray8_matches_pillow(tmp_path, colour, depth):
    """Grey as stored; a palette as its colours' luma, rounded as Pillow rounds it."""
    data = _png(13, 9, depth, colour, seed=7)
    p = tmp_path / "x.png"
    p.write_bytes(data)
    assert np.array_equal(sio.read_gray8(p), _pillow(data, "L"))


def test_16_bit_maps_keep_every_bit(tmp_path):
    z = np.arange(0, 65536, 97, dtype=np.uint16)[:600].reshape(20, 30)
    sio.write_png(tmp_path / "z.png", z)
    back = sio.read_u16(tmp_path / "z.png")
    assert back.dtype == np.uint16 and np.array_equal(back, z)
    rgb16 = np.random.default_rng(0).integers(0, 65536, (5, 7, 3)).astype(np.uint16)
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb16[..., ::-1]))
    (tmp_path / "c.png").write_bytes(buf.tobytes())
    assert np.array_equal(sio.read_rgb16(tmp_path / "c.png"), rgb16)               # R, G, B order


def test_colour_order_and_alpha_round_trip(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200                                                              # pure red
    sio.write_png(tmp_path / "r.png", rgb)
    assert np.asarray(Image.open(tmp_path / "r.png")).tolist() == rgb.tolist()     # stored as RGB
    assert np.array_equal(sio.read_rgb(tmp_path / "r.png"), rgb)
    rgba = np.dstack([rgb, np.full((4, 5), 17, np.uint8)])
    sio.write_png(tmp_path / "a.png", rgba)
    assert np.asarray(Image.open(tmp_path / "a.png")).tolist() == rgba.tolist()
    assert np.array_equal(sio.read_rgb(tmp_path / "a.png"), rgb)                   # alpha dropped


def test_wrong_kinds_are_refused_before_decoding(tmp_path):
    p = tmp_path / "x.png"
    p.write_bytes(_png(8, 6, 16, 0))
    with pytest.raises(ValueError, match=r"x\.png: expected an 8-bit image, got a 16-bit grey PNG"):
        sio.read_rgb(p)
    with pytest.raises(ValueError, match="expected an 8-bit grey PNG, got a 16-bit grey PNG"):
        sio.read_gray8(p)
    p.write_bytes(_png(8, 6, 8, 2))
    with pytest.raises(ValueError, match="expected a 16-bit single-channel PNG, got a 8-bit RGB PNG"):
        sio.read_u16(p)
    with pytest.raises(ValueError, match="expected an 8-bit grey PNG, got a 8-bit RGB PNG"):
        sio.read_gray8(p)


def test_other_formats_and_damaged_files_are_refused(tmp_path):
    import cv2

    ok, jpg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "x.jpg").write_bytes(jpg.tobytes())
    with pytest.raises(ValueError, match=r"x\.jpg: not a PNG file"):
        sio.read_rgb(tmp_path / "x.jpg")
    good = _png(8, 10, 8, 2)
    cut = tmp_path / "cut.png"
    cut.write_bytes(good[:len(good) // 2])                                         # file cut inside IDAT
    with pytest.raises(ValueError, match=r"cut\.png: truncated PNG: .* \(\d of 10 rows\)"):
        sio.read_rgb(cut)
    cut.write_bytes(good[:-6])                                                     # all rows, no IEND
    with pytest.raises(ValueError, match=r"cut\.png: PNG cut short"):
        sio.read_rgb(cut)
    flipped = bytearray(good)
    flipped[good.index(b"IDAT") + 6] ^= 0x01                                       # a damaged byte
    (tmp_path / "crc.png").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"crc\.png: .*(CRC|corrupt)"):
        sio.read_rgb(tmp_path / "crc.png")
    with pytest.raises(FileNotFoundError, match="no such file"):
        sio.read_rgb(tmp_path / "missing.png")


def test_write_png_refuses_a_name_of_another_format(tmp_path):
    for name in ("a.jpg", "a.tif", "a", "a.png.bak"):
        with pytest.raises(ValueError, match="give a .png name"):
            sio.write_png(tmp_path / name, np.zeros((4, 4), np.uint8))
        assert not (tmp_path / name).exists()
    sio.write_png(tmp_path / "A.PNG", np.zeros((4, 4), np.uint8))
    assert sio.read_gray8(tmp_path / "A.PNG").shape == (4, 4)
    with pytest.raises(ValueError, match="unsupported array"):
        sio.write_png(tmp_path / "f.png", np.zeros((4, 4), np.float32))


def test_png_size_reads_the_header_only(tmp_path):
    p = tmp_path / "x.png"
    p.write_bytes(_png(13, 9, 8, 2)[:40])                                          # no image data at all
    assert sio.png_size(p) == (9, 13)


def _read_in_child(path, queue):
    queue.put(sio.read_rgb(path).tolist())


def test_readers_work_in_a_forked_child(tmp_path):
    """DataLoader workers are forked: OpenCV's thread pool, used by the parent, must not hang the child."""
    import multiprocessing as mp

    import cv2

    rgb = np.random.default_rng(0).integers(0, 256, (300, 400, 3)).astype(np.uint8)
    sio.write_png(tmp_path / "x.png", rgb)
    assert np.array_equal(sio.read_rgb(tmp_path / "x.png"), rgb)
    cv2.GaussianBlur(np.zeros((1000, 1000, 3), np.uint8), (5, 5), 0)     # OpenCV's workers started
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_read_in_child, args=(tmp_path / "x.png", queue))
    child.start()
    got = queue.get(timeout=30)
    child.join(timeout=30)
    assert child.exitcode == 0 and np.array_equal(np.array(got, np.uint8), rgb)
