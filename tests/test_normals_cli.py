"""The ``sneroadseg normals`` command."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg.cli import main
from sneroadseg.io import read_rgb, write_depth_u16
from sneroadseg.normals import estimate_normals, normals_to_rgb

CALIB = "P2: 100.0 0 20.0 0 0 110.0 15.0 0 0 0 1 0\n"


@pytest.fixture()
def frame(tmp_path):
    v, u = np.indices((30, 40))
    z = 2.0 + 0.01 * u + 0.02 * v
    z[5:8, 5:9] = 0
    depth = tmp_path / "depth.png"
    write_depth_u16(depth, z)
    calib = tmp_path / "calib.txt"
    calib.write_text(CALIB)
    return depth, calib


def test_writes_png_and_npy(frame, tmp_path, capsys):
    depth, calib = frame
    out, npy = tmp_path / "out" / "n.png", tmp_path / "n.npy"
    assert main(["normals", str(depth), "--calib", str(calib), "-o", str(out), "--npy", str(npy)]) == 0
    n = np.load(npy)
    from sneroadseg.io import read_depth_u16
    expected = estimate_normals(read_depth_u16(depth), (100.0, 110.0, 20.0, 15.0))
    assert n.dtype == np.float32 and np.array_equal(n, expected)
    assert np.array_equal(read_rgb(out), normals_to_rgb(n))
    assert not read_rgb(out)[6, 6].any()  # black where there is no depth
    assert "valid" in capsys.readouterr().out


@pytest.mark.parametrize("method", ["sne", "plane_pca"])
def test_method_kernel_radius_and_npy_depth(frame, tmp_path, method):
    _, calib = frame
    z = np.full((12, 14), 3.0)
    np.save(tmp_path / "z.npy", z)
    out = tmp_path / "n.png"
    rc = main(["normals", str(tmp_path / "z.npy"), "--calib", str(calib), "--method", method,
               "--kernel", "sobel", "--radius", "2", "-o", str(out), "--npy", str(tmp_path / "n.npy")])
    assert rc == 0
    n = np.load(tmp_path / "n.npy")
    assert np.array_equal(n, estimate_normals(z, (100.0, 110.0, 20.0, 15.0), method, "sobel", 2))


def test_missing_depth_file(frame, tmp_path, capsys):
    _, calib = frame
    rc = main(["normals", str(tmp_path / "nope.png"), "--calib", str(calib), "-o", str(tmp_path / "o.png")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nope.png" in err and "no such" in err


def test_bad_calib(frame, tmp_path, capsys):
    depth, _ = frame
    bad = tmp_path / "bad.txt"
    bad.write_text("P0: 1 2 3\n")
    rc = main(["normals", str(depth), "--calib", str(bad), "-o", str(tmp_path / "o.png")])
    assert rc == 2
    assert "bad.txt" in capsys.readouterr().err
    bad.write_text("P2: 0 0 20 0 0 110 15 0 0 0 1 0\n")  # fx = 0
    rc = main(["normals", str(depth), "--calib", str(bad), "-o", str(tmp_path / "o.png")])
    assert rc == 2
    assert "fx" in capsys.readouterr().err
    rc = main(["normals", str(depth), "--calib", str(tmp_path / "none.txt"), "-o", str(tmp_path / "o.png")])
    assert rc == 2 and "none.txt" in capsys.readouterr().err


def test_bad_depth_file(frame, tmp_path, capsys):
    _, calib = frame
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    assert main(["normals", str(junk), "--calib", str(calib), "-o", str(tmp_path / "o.png")]) == 2
    assert "junk.png" in capsys.readouterr().err
    np.save(tmp_path / "cube.npy", np.ones((2, 3, 4)))
    assert main(["normals", str(tmp_path / "cube.npy"), "--calib", str(calib), "-o", str(tmp_path / "o.png")]) == 2
    assert "cube.npy" in capsys.readouterr().err


def test_bad_radius(frame, tmp_path, capsys):
    depth, calib = frame
    rc = main(["normals", str(depth), "--calib", str(calib), "--radius", "0", "-o", str(tmp_path / "o.png")])
    assert rc == 2 and "radius" in capsys.readouterr().err


def test_threads_auto_gives_the_same_normals_and_output_is_not_an_option(frame, tmp_path, capsys):
    depth, calib = frame
    outs = [tmp_path / f"{t}.npy" for t in ("auto", "one")]
    for threads, npy in zip(("auto", "1"), outs):
        assert main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / f"{threads}.png"),
                     "--npy", str(npy), "--threads", threads]) == 0
    assert np.array_equal(np.load(outs[0]), np.load(outs[1]))
    with pytest.raises(SystemExit) as exc:  # -o/--out is the one spelling of the output
        main(["normals", str(depth), "--calib", str(calib), "-o", str(tmp_path / "n.png"),
              "--output", str(tmp_path / "m.png")])
    assert exc.value.code == 2
    assert "unrecognized arguments: --output" in capsys.readouterr().err
