"""Hostile inputs: calibrations, binding arguments, seeds, a nearly full disk, damaged PNGs.

Every command reads a calibration through one check; every integer a binding
takes is range-checked with a ValueError naming it; the CLI answers each case
with one line (exit 2) and no traceback, nor libpng's or Python's warnings
beside it.
"""
from __future__ import annotations

import contextlib
import errno
import os
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

from helpers.reliability import full_filesystem, make_dataset, png_bytes, temp_files
from sneroadseg.cli import main


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Two 64 x 32 frames with ground truth, calib (P2, P3, R0_rect, Tr_cam_to_road, Tr_velo_to_cam), scans,
    and a confidence map (``pred.png``)."""
    from sneroadseg.io import write_png

    root = make_dataset(tmp_path_factory.mktemp("inputs") / "data", 2, lidar=True)
    write_png(root / "pred.png", np.full((32, 64), 200, np.uint8))
    return root


def _frame(data: Path) -> dict[str, Path]:
    split = data / "training"
    scan = sorted((split / "velodyne").glob("*.bin"))[0]
    name = scan.stem
    return {"calib": split / "calib" / f"{name}.txt", "depth": split / "depth_u16" / f"{name}.png",
            "scan": scan, "pred": data / "pred.png"}


def _one_line(capsys, rc, *needles) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def _calib_with(path: Path, out: Path, key: str, values: list[float] | None, duplicate: bool = False) -> Path:
    """A copy of the calib file ``path`` with ``key`` replaced by ``values`` (or given twice)."""
    lines = path.read_text().splitlines()
    new = []
    for ln in lines:
        if ln.startswith(f"{key}:"):
            new.append(ln)
            if duplicate:
                new.append(ln)
            elif values is not None:
                new[-1] = f"{key}: " + " ".join(f"{v:.12e}" for v in values)
        else:
            new.append(ln)
    out.write_text("\n".join(new) + "\n")
    return out


def _commands(frame: dict[str, Path], calib: Path, tmp: Path) -> dict[str, list[str]]:
    """One run of every command that reads a single calib file, each with its own output."""
    return {
        "bev": ["bev", "--calib", str(calib), "--pred", str(frame["pred"]), "--out", str(tmp / "bev.png")],
        "normals": ["normals", str(frame["depth"]), "--calib", str(calib), "-o", str(tmp / "n.png")],
        "depth": ["depth", "--velodyne", str(frame["scan"]), "--calib", str(calib), "--size", "64x32",
                  "-o", str(tmp / "d.png")],
    }


# --------------------------------------------------------------------------- calibrations


def _bad_calibs(frame: dict[str, Path], tmp: Path) -> dict[str, tuple[Path, str]]:
    from sneroadseg.calib import parse_calib

    calib = frame["calib"]
    p2 = parse_calib(calib)["P2"]
    neg = p2.copy()
    neg[0, 0] = -abs(neg[0, 0])
    rank2 = np.array([[1.0, 0, 0], [0, 1, 0], [0, 1, 0]])
    return {
        "P2 of zeros": (_calib_with(calib, tmp / "zeros.txt", "P2", [0.0] * 12), "focal"),
        "fx <= 0": (_calib_with(calib, tmp / "negfx.txt", "P2", neg.ravel().tolist()), "focal"),
        "singular R0_rect": (_calib_with(calib, tmp / "r0.txt", "R0_rect", rank2.ravel().tolist()), "R0_rect"),
        "zero R0_rect": (_calib_with(calib, tmp / "r0z.txt", "R0_rect", [0.0] * 9), "R0_rect"),
    }


@pytest.mark.parametrize("command", ["bev", "normals", "depth"])
def test_every_command_refuses_the_same_bad_calibrations(data, tmp_path, capsys, command):
    """bev wrote an all-zero or garbage map with rc 0 where normals and depth refused."""
    frame = _frame(data)
    for what, (calib, needle) in _bad_calibs(frame, tmp_path).items():
        out = tmp_path / what.replace(" ", "_")
        out.mkdir()
        rc = main(_commands(frame, calib, out)[command])
        _one_line(capsys, rc, str(calib), needle)
        assert list(out.iterdir()) == [], what


@pytest.mark.parametrize("command", ["bev", "normals", "depth"])
def test_a_duplicate_key_is_refused_in_every_command(data, tmp_path, capsys, command):
    """A second P2 line silently overrode the first."""
    frame = _frame(data)
    calib = _calib_with(frame["calib"], tmp_path / "dup.txt", "P2", None, duplicate=True)
    rc = main(_commands(frame, calib, tmp_path)[command])
    _one_line(capsys, rc, str(calib), "duplicate key P2")


def test_calibration_api_checks_every_matrix(tmp_path):
    from sneroadseg.calib import Calibration, parse_calib

    good = np.array([[700.0, 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
    with pytest.raises(ValueError, match="focal"):
        Calibration(P2=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="R0_rect is singular"):
        Calibration(P2=good, R0_rect=np.diag([1.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="R0_rect is not a rotation"):
        Calibration(P2=good, R0_rect=2 * np.eye(3))
    with pytest.raises(ValueError, match="Tr_cam_to_road is singular"):
        Calibration(P2=good, Tr_cam_to_road=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="Tr_velo_to_cam is singular"):
        Calibration(P2=good, extra={"Tr_velo_to_cam": np.zeros((3, 4))})
    with pytest.raises(ValueError, match="P3 has focal lengths"):
        Calibration(P2=good, extra={"P3": np.zeros((3, 4))})
    p = tmp_path / "c.txt"
    p.write_text("P2: " + " ".join(map(str, good.ravel())) + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
                 "P2: " + " ".join(map(str, (2 * good).ravel())) + "\n")
    with pytest.raises(ValueError, match=r"c\.txt:3: duplicate key P2 \(first on line 1\)"):
        parse_calib(p)
    with pytest.raises(ValueError, match="duplicate key P2"):
        Calibration.from_file(p)


def test_to_bev_refuses_a_singular_matrix():
    from sneroadseg.kitti import to_bev

    img = np.full((32, 64), 7, np.uint8)
    for tr33 in (np.zeros((3, 3)), np.array([[1.0, 2, 3], [2, 4, 6], [0, 1, 0]])):
        with pytest.raises(ValueError, match="singular"):
            to_bev(img, tr33)


# --------------------------------------------------------------------------- binding arguments


def test_accumulator_refuses_bad_thread_counts():
    from sneroadseg.kitti import Accumulator

    for bad in (-1, 2**40, 1025, 1.5, "2", True):
        with pytest.raises(ValueError, match="num_threads"):
            Accumulator(num_threads=bad)
    assert Accumulator(num_threads=2).num_threads == 2


def _binding_calls():
    """(binding, callable(name, value)) for every integer argument of every binding."""
    from sneroadseg import _core

    tr = np.array([[700.0, 600, 0], [0, 180, 1120], [0, 1, 0]])
    lookup = _core.kitti_bev_lookup(tr, 64, 32, 0)
    img, rgb = np.zeros((32, 64), np.uint8), np.zeros((32, 64, 3), np.uint8)
    z, k = np.ones((8, 8), np.float32), (10.0, 10.0, 4.0, 4.0)
    zeros = np.zeros(256, np.int64)
    u = np.arange(3.0)
    defaults = {
        "estimate_normals": (lambda **a: _core.estimate_normals(
            z, k, "sne_plus", "central", a.get("radius", 1), a.get("num_threads", 0)), ["radius", "num_threads"]),
        "densify_points": (lambda **a: _core.densify_points(
            u, u, np.ones(3), width=a.get("width", 8), height=a.get("height", 8), method="linear", max_edge=np.inf,
            top_window=a.get("top_window", -1), margin=a.get("margin", 0), num_threads=a.get("num_threads", 0)),
            ["height", "width", "top_window", "margin", "num_threads"]),
        "kitti_bev_lookup": (lambda **a: _core.kitti_bev_lookup(
            tr, a.get("width", 64), a.get("height", 32), a.get("num_threads", 0)), ["width", "height", "num_threads"]),
        "kitti_bev_gather": (lambda **a: _core.kitti_bev_gather(img, lookup, a.get("num_threads", 0)),
                             ["num_threads"]),
        "kitti_decode_gt": (lambda **a: _core.kitti_decode_gt(rgb, a.get("num_threads", 0)), ["num_threads"]),
        "kitti_frame_counts": (lambda **a: _core.kitti_frame_counts(img, img > 0, None, a.get("num_threads", 0)),
                               ["num_threads"]),
        "kitti_gt_counts": (lambda **a: _core.kitti_gt_counts(img, rgb, None, None, a.get("num_threads", 0)),
                            ["num_threads"]),
        "kitti_metrics": (lambda **a: _core.kitti_metrics(zeros, zeros, a.get("pos", 5), a.get("neg", 5)),
                          ["pos", "neg"]),
    }
    return defaults


@pytest.mark.parametrize("value", [2**63, 2**40, -(2**70), 1.5, "3", None, True])
def test_every_integer_binding_argument_is_range_checked(value):
    """2**63 or 2**40 raised pybind11's TypeError (listing every argument) instead of a ValueError."""
    for binding, (call, names) in _binding_calls().items():
        call()  # the defaults are fine
        for name in names:
            if name in ("pos", "neg") and value == 2**40:  # a count that large is fine
                call(**{name: value})
                continue
            with pytest.raises(ValueError, match=name) as info:
                call(**{name: value})
            assert "incompatible function arguments" not in str(info.value), (binding, name)


def test_numpy_integers_still_work():
    from sneroadseg import _core

    rgb = np.zeros((4, 4, 3), np.uint8)
    assert _core.kitti_decode_gt(rgb, np.int64(2))[2] == -1
    assert _core.kitti_bev_lookup(np.eye(3), np.int32(8), np.uint16(8), np.int8(1)).shape == (800, 400)


def test_compute_metrics_and_reduce_refuse_out_of_range_counts():
    from sneroadseg import _core
    from sneroadseg.kitti import compute_metrics

    zeros = np.zeros(256, np.int64)
    with pytest.raises(ValueError, match="pos"):
        compute_metrics(zeros, zeros, pos=2**63, neg=1)
    with pytest.raises(ValueError, match="neg"):
        compute_metrics(zeros, zeros, pos=1, neg=2**64)
    big = np.full((2, 256), 2**62, np.int64)
    with pytest.raises(ValueError, match="fn must hold counts >= 0"):
        _core.kitti_reduce_counts(big, np.zeros((2, 256), np.int64), np.ones(2, np.int64), np.ones(2, np.int64))
    with pytest.raises(ValueError, match="pos must hold counts >= 0"):
        _core.kitti_reduce_counts(np.zeros((1, 256), np.int64), np.zeros((1, 256), np.int64),
                                  np.array([-1]), np.array([1]))


# --------------------------------------------------------------------------- seeds


@pytest.mark.parametrize("command", ["synth", "train", "demo"])
@pytest.mark.parametrize("seed", ["99999999999999999999", "-1", "4294967296", "1.5"])
def test_seeds_are_range_checked(tmp_path, capsys, command, seed):
    """--seed 99999999999999999999 ended in torch's "Overflow when unpacking long long"."""
    argv = [command, "--seed", seed, "--out", str(tmp_path / "o")]
    if command == "train":
        argv += ["--data", str(tmp_path)]
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and "Traceback" not in err and "Overflow" not in err, err
    assert "--seed" in err and "from 0 to 4294967295" in err, err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- a nearly full disk


@contextlib.contextmanager
def nearly_full(where: Path, free_kib: int, monkeypatch):
    """A folder with ``free_kib`` KiB left: a small tmpfs where the test may mount one, else
    NumPy's writer reports a short write for files under ``where`` (what it does on a full disk)."""
    where.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                             capture_output=True).returncode == 0
    try:
        if mounted:
            with open(where / ".filler", "wb") as fh:
                fh.write(b"\0" * ((256 - free_kib) * 1024))
        else:
            import numpy.lib.format as npformat

            real = npformat.write_array

            def short(fp, array, *args, **kwargs):
                if str(Path(getattr(fp, "name", "")).resolve()).startswith(str(where.resolve())):
                    raise OSError(f"{array.nbytes} requested and {free_kib * 1024 // 2} written")
                return real(fp, array, *args, **kwargs)

            monkeypatch.setattr(npformat, "write_array", short)
        yield where
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(where)], check=False)


def test_a_short_write_is_a_full_disk(tmp_path):
    from sneroadseg.io import DiskFullError, atomic_path

    target = tmp_path / "x.npy"
    with pytest.raises(DiskFullError) as info, atomic_path(target):
        raise OSError("24576 requested and 10208 written")
    assert info.value.filename == str(target) and info.value.errno == errno.ENOSPC
    assert "disk full (no space left on device)" in str(info.value)
    assert not target.exists() and temp_files(tmp_path) == []
    with pytest.raises(OSError, match="requested and"), atomic_path(target):  # not a write: as it is
        raise OSError(errno.EIO, "Input/output error: 5 requested and 3 written")


@pytest.mark.slow
def test_nearly_full_disk_names_the_file_and_the_cause(data, tmp_path, capsys, monkeypatch):
    """Writes that ended short said "24576 requested and 10208 written": no file, no cause."""
    frame = _frame(data)
    with nearly_full(tmp_path / "full", 16, monkeypatch) as full:
        rc = main(["normals", str(frame["depth"]), "--calib", str(frame["calib"]), "-o", str(tmp_path / "n.png"),
                   "--npy", str(full / "n.npy")])
        _one_line(capsys, rc, str(full / "n.npy"), "disk full (no space left on device)")
        rc = main(["synth", "--out", str(full / "s"), "--count", "2", "--size", "64x32", "--workers", "1",
                   "--quiet"])
        _one_line(capsys, rc, str(full / "s"), "disk full (no space left on device)")
        rc = main(["train", "--data", str(data), "--out", str(full / "run"), "--levels", "1", "--size", "64x32",
                   "--epochs", "1", "--device", "cpu", "--quiet"])
        err = _one_line(capsys, rc, str(full / "run"), "disk full (no space left on device)")
        assert "requested and" not in err
        assert temp_files(full) == []


def test_a_full_disk_reported_by_torch_is_one_line(monkeypatch, capsys):
    import sneroadseg.cli.bev as bev

    def fails(args):
        raise RuntimeError("[enforce fail at inline_container.cc:626] . unexpected pos 64 vs 0: "
                           "No space left on device")

    monkeypatch.setattr(bev, "run", fails)
    rc = main(["bev", "--calib", "c.txt", "--pred", "p.png", "--out", "o.png"])
    _one_line(capsys, rc, "disk full (no space left on device)")


# --------------------------------------------------------------------------- warnings beside errors


def test_libpng_prints_nothing_beside_the_error(data, tmp_path, capfd):
    """libpng's "Not enough image data" / "bad adaptive filter value" came before the clean error."""
    frame = _frame(data)
    short = tmp_path / "short.png"
    short.write_bytes(png_bytes(64, 32, 16, 0, rows=10))
    bad_filter = tmp_path / "filter.png"
    bad_filter.write_bytes(png_bytes(64, 32, 16, 0, raw=b"".join(b"\x07" + bytes(128) for _ in range(32))))
    for png, needle in ((short, "truncated PNG"), (bad_filter, "corrupt PNG")):
        rc = main(["normals", str(png), "--calib", str(frame["calib"]), "-o", str(tmp_path / "n.png")])
        err = capfd.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1 and needle in err, err
        assert "libpng error" not in err and "libpng warning" not in err, err
    rc = main(["normals", str(frame["depth"]), "--calib", str(frame["calib"]), "-o", str(tmp_path / "n.png")])
    assert rc == 0 and capfd.readouterr().err == ""  # C's stderr is back after the decodes


def test_python_warnings_are_one_line_and_never_beside_an_error(data, tmp_path, capsys, monkeypatch):
    """A warning printed as Python prints it (file, line, source line) came before a clean error."""
    frame = _frame(data)
    scan = np.fromfile(frame["scan"], np.float32).reshape(-1, 4)
    scan[:2, 0] = np.nan
    nan_scan = tmp_path / "nan.bin"
    scan.tofile(nan_scan)
    argv = ["depth", "--velodyne", str(nan_scan), "--calib", str(frame["calib"]), "--size", "64x32"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # main shows warnings its own way, whatever the caller's filters
        rc = main(argv + ["-o", str(tmp_path / "d.png")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert err.strip() == "sneroadseg depth: warning: 2 scan points with NaN/inf coordinates dropped", err
    with full_filesystem(tmp_path / "full", monkeypatch) as full:  # the same warning, then an error
        rc = main(argv + ["-o", str(full / "d.png")])
    err = _one_line(capsys, rc, str(full / "d.png"), "disk full")
    assert "scan points" not in err and "warning:" not in err


def test_user_warning_options_are_left_alone(monkeypatch, capsys):
    import sys

    from sneroadseg.cli import _collected_warnings

    monkeypatch.setattr(sys, "warnoptions", ["default"])  # python -W default: the user's own way
    with pytest.warns(UserWarning, match="shown as Python shows it"), _collected_warnings("x") as caught:
        warnings.warn("shown as Python shows it", UserWarning, stacklevel=1)
    assert caught == [] and capsys.readouterr().err == ""


def test_onnx_cache_on_a_full_disk_names_the_file_and_the_cause(tmp_path, monkeypatch):
    """predict said "the checkpoint's folder is not writable" when the disk was full."""
    pytest.importorskip("onnxruntime")
    import torch

    import sneroadseg.io
    from sneroadseg.io import DiskFullError
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint
    from sneroadseg.model.engine import load_predictor

    torch.manual_seed(0)
    ck = tmp_path / "best.pt"
    save_checkpoint(ck, RoadSegPlus("resnet18", levels=1), extra={"input_size": [64, 32]})

    @contextlib.contextmanager
    def full(path, suffix=".tmp"):
        raise DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        yield

    monkeypatch.setattr(sneroadseg.io, "atomic_path", full)
    with pytest.warns(UserWarning, match=r"cannot cache the ONNX model \(.*\.onnx: cannot write: disk full"):
        p = load_predictor(ck, levels=1, engine="onnxruntime", size=(64, 32))
    line = p.describe()
    assert p.onnx_path is None and "disk full (no space left on device)" in line and str(tmp_path) in line, line
    assert "not writable" not in line


def test_a_float_binding_argument_is_checked_too():
    from sneroadseg import _core

    u = np.arange(3.0)
    for bad in (10**400, "x", None, True):
        with pytest.raises(ValueError, match="max_edge"):
            _core.densify_points(u, u, np.ones(3), width=8, height=8, method="linear", max_edge=bad)
    assert _core.densify_points(u, u, np.ones(3), width=8, height=8, method="linear", max_edge=2)[0].shape == (8, 8)
    from sneroadseg.depth import densify

    for bad in (10**400, "x", True, -1.0, float("nan")):
        with pytest.raises(ValueError, match="max_edge"):
            densify(u, u, np.ones(3), (8, 8), max_edge=bad)
