"""``sneroadseg normals``: surface normals of one depth image.

    sneroadseg normals DEPTH.png --calib CALIB.txt [--method sne_plus] -o normals.png [--npy n.npy]

DEPTH.png is a 16-bit depth PNG (KITTI ``depth_u16``: millimetres, 0 = no
depth; ``--depth-scale`` for other units) or a ``.npy`` float array in metres.
The PNG shows RGB = 255 (1 + n) / 2, black where invalid.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..calib import intrinsics_from_calib
from ..io import DEPTH_U16_SCALE, atomic_path, read_u16, write_png
from ..normals import KERNELS, METHODS, estimate_normals, normals_to_rgb
from . import CLIError
from ._args import add_out_option, add_threads_option, threads_count


def add_parser(subparsers, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help, description=__doc__.split("\n\n")[0])
    p.add_argument("depth", help="16-bit depth PNG (KITTI depth_u16) or .npy float depth in metres")
    p.add_argument("--calib", required=True, help="KITTI calib file (intrinsics from P2)")
    p.add_argument("--method", default="sne_plus", choices=METHODS, help="normal estimator (default sne_plus)")
    p.add_argument("--kernel", default="central", choices=KERNELS,
                   help="derivative kernel of the depth gradient (default central)")
    p.add_argument("--radius", type=int, default=1, help="neighbour window radius (default 1: 8 neighbours)")
    p.add_argument("--depth-scale", type=float, default=DEPTH_U16_SCALE,
                   help="PNG value per metre (default 1000: millimetres)")
    add_threads_option(p, "estimator threads", "one per usable core", "at the start")
    add_out_option(p, "colour picture of the normals (PNG)", required=True)
    p.add_argument("--npy", help="also write the raw H x W x 3 float32 normals here")
    return p


def _read_depth(path: str, scale: float):
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such depth file")
    if path.lower().endswith(".npy"):
        try:
            z = np.load(path, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for broken files
            raise CLIError(f"{path}: not a readable .npy file ({exc})") from None
        if z.ndim != 2 or z.dtype.kind != "f":
            raise CLIError(f"{path}: expected an H x W float array, got {z.dtype} {z.shape}")
        from ..io import check_pixels

        check_pixels(z.shape[1], z.shape[0], path)
        return z, None
    return read_u16(path), scale


def _save_npy(path: str, array: np.ndarray) -> None:
    """np.save through a temporary file and a rename (atomic)."""
    with atomic_path(path, suffix=".npy") as tmp:  # np.save would add .npy to another name
        np.save(tmp, array)


def run(args: argparse.Namespace) -> int:
    # The writers write PNG and .npy bytes: a name that says otherwise is refused, not obeyed silently.
    if Path(args.out).suffix.lower() != ".png":
        raise CLIError(f"-o {args.out}: the normals picture is written as PNG; give a .png name")
    if args.npy and Path(args.npy).suffix.lower() != ".npy":
        raise CLIError(f"--npy {args.npy}: give a .npy name")
    from ._paths import check_distinct, check_output

    inputs = [("depth", args.depth), ("--calib", args.calib)]
    check_output(args.out, "-o", inputs=inputs)
    if args.npy:
        check_output(args.npy, "--npy", inputs=inputs)
    check_distinct([("-o", args.out), ("--npy", args.npy)])
    from ..normals._inputs import check_options

    threads = threads_count(args.threads)
    try:  # option errors name the option, not the depth file
        check_options(args.method, args.kernel, args.radius, threads)
    except ValueError as exc:
        option = {"num_threads": "threads"}.get(str(exc).split()[0], str(exc).split()[0])
        raise CLIError(f"--{option}: {exc}") from None
    depth, scale = _read_depth(args.depth, args.depth_scale)
    try:
        K = intrinsics_from_calib(args.calib)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    try:
        n = estimate_normals(depth, K, method=args.method, kernel=args.kernel, radius=args.radius,
                             depth_scale=scale, num_threads=threads)
    except ValueError as exc:
        raise CLIError(f"{args.depth}: {exc}") from None
    write_png(args.out, normals_to_rgb(n))
    if args.npy:
        _save_npy(args.npy, n)
    valid = np.any(n != 0, axis=2).mean()
    print(f"{args.out}: {n.shape[1]}x{n.shape[0]} {args.method} normals, {100 * valid:.1f}% valid")
    return 0
