"""``sneroadseg depth``: dense ``depth_u16`` maps from Velodyne scans, stereo disparity or a stereo pair.

    sneroadseg depth --velodyne SCAN.bin --calib CALIB.txt -o depth_u16.png [--method linear|nearest]
    sneroadseg depth --disparity DISP.png --calib CALIB.txt -o depth_u16.png
    sneroadseg depth --stereo LEFT.png RIGHT.png --calib CALIB.txt -o depth_u16.png [--num-disparities N]
    sneroadseg depth --kitti ROOT [--split training] [--method linear|nearest] [--overwrite]

The image size of a scan comes from --size WxH, or --image, or the frame's
``image_2/<name>.png`` beside the scan's ``velodyne/`` folder. The folder
form fills ``<split>/depth_u16/<name>.png`` for every ``<split>/velodyne/<name>.bin``
(existing maps are kept unless --overwrite). Depth beyond 65.535 m saturates
at 65535, as in the SNE-RoadSeg maps; 0 means no depth. A stereo pair
(camera 2 left, camera 3 right, rectified, baseline from P2/P3) is matched by
OpenCV's semi-global matching with a left-right consistency check; pixels
without a consistent match get 0 (docs/depth.md).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import CLIError
from ._args import add_out_option, add_size_option, add_threads_option, threads_count

#: Largest depth a depth_u16 map holds (millimetres in 16 bits).
MAX_DEPTH_U16 = 65.535


def add_parser(subparsers, name: str, help_: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--velodyne", metavar="SCAN.bin", help="one KITTI Velodyne scan")
    src.add_argument("--disparity", metavar="DISP.png", help="one KITTI 16-bit disparity PNG (value / 256)")
    src.add_argument("--stereo", nargs=2, metavar=("LEFT.png", "RIGHT.png"),
                     help="a rectified stereo pair (camera 2, camera 3)")
    src.add_argument("--kitti", metavar="ROOT", help="KITTI root: every <split>/velodyne/*.bin")
    p.add_argument("--calib", help="calib file (P2, R0_rect, Tr_velo_to_cam; P3 for disparity and stereo)")
    add_out_option(p, "output depth_u16 PNG (single-file forms)")
    p.add_argument("--split", default="training", help="split of the folder form (default: training)")
    p.add_argument("--method", choices=("linear", "nearest"), default="linear",
                   help="densification (default: linear, as griddata)")
    add_size_option(p, "image size WxH of a scan's depth map")
    p.add_argument("--image", help="image whose size a scan's depth map takes")
    p.add_argument("--max-edge", type=float, default=None, metavar="PX",
                   help="drop triangles with an edge longer than PX pixels (default: keep all)")
    p.add_argument("--no-top-clip", action="store_true",
                   help="keep hull-interpolated depth above the topmost scan points (griddata's coverage)")
    p.add_argument("--num-disparities", type=int, default=None, metavar="N",
                   help="stereo search range in pixels, a multiple of 16 (default: 128 at KITTI's width, scaled)")
    add_threads_option(p, "densification threads", "one per usable core", "at the start")
    p.add_argument("--overwrite", action="store_true", help="folder form: replace existing maps")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _image_size(path: Path) -> tuple[int, int]:
    """``(H, W)`` of a PNG, from its header."""
    from ..io import png_size

    if not path.is_file():
        raise CLIError(f"{path}: no such image")
    return png_size(path)


def _scan_shape(args, scan: Path) -> tuple[int, int]:
    if args.size:
        w, h = args.size
        if w < 1 or h < 1:
            raise CLIError(f"--size {w}x{h}: width and height must be positive")
        from ..io import check_pixels

        check_pixels(w, h, f"--size {w}x{h}")
        return h, w
    if args.image:
        return _image_size(Path(args.image))
    sibling = scan.parent.parent / "image_2" / f"{scan.stem}.png"
    if sibling.is_file():
        return _image_size(sibling)
    raise CLIError(f"{scan}: image size unknown; give --size WxH or --image (no {sibling})")


def _velodyne_depth(args, scan: Path, calib: Path, shape: tuple[int, int]) -> np.ndarray:
    from ..depth import TOP_WINDOW, depth_from_velodyne

    return depth_from_velodyne(scan, calib, shape, args.method, max_edge=args.max_edge,
                               top_window=None if args.no_top_clip else TOP_WINDOW,
                               num_threads=args.threads)


def _write(out: Path, depth: np.ndarray) -> None:
    from ..io import write_depth_u16

    write_depth_u16(out, np.minimum(depth, MAX_DEPTH_U16))


def _single(args) -> int:
    if not args.calib:
        raise CLIError("--calib is required with --velodyne, --disparity and --stereo")
    if not args.out:
        raise CLIError("-o/--out is required with --velodyne, --disparity and --stereo")
    out, calib = Path(args.out), Path(args.calib)
    if out.suffix.lower() != ".png":
        raise CLIError(f"-o {out}: give a .png file")
    from ._paths import check_output

    stereo: tuple[str | None, str | None] = tuple(args.stereo) if args.stereo else (None, None)
    check_output(out, "-o", inputs=[("--velodyne", args.velodyne), ("--disparity", args.disparity),
                                    ("--stereo", stereo[0]), ("--stereo", stereo[1]),
                                    ("--calib", args.calib), ("--image", args.image)])
    if args.stereo:
        from ..depth import StereoParams, depth_from_stereo_files

        try:
            params = StereoParams(num_disparities=args.num_disparities)
        except ValueError as exc:
            raise CLIError(f"--num-disparities: {exc}") from None
        depth = depth_from_stereo_files(Path(args.stereo[0]), Path(args.stereo[1]), calib, params)
    elif args.disparity:
        from ..depth import depth_from_disparity_file

        depth = depth_from_disparity_file(Path(args.disparity), calib)
    else:
        scan = Path(args.velodyne)
        for path, what in ((scan, "Velodyne scan"), (calib, "calib file")):  # before the image size
            if not path.is_file():
                raise CLIError(f"{path}: no such {what}")
        depth = _velodyne_depth(args, scan, calib, _scan_shape(args, scan))
    _write(out, depth)
    print(f"wrote {out} ({np.mean(depth > 0):.1%} of pixels with depth)")
    return 0


def _folder(args) -> int:
    from ..progress import progress_bar

    if args.calib or args.out or args.size or args.image:
        raise CLIError("--kitti takes the calib files, sizes and outputs from the KITTI layout; "
                       "drop --calib/--out/--size/--image")
    split = Path(args.kitti) / args.split
    scans = sorted((split / "velodyne").glob("*.bin"))
    if not scans:
        raise CLIError(f"{split / 'velodyne'}: no .bin scans")
    written, kept, failed = 0, 0, []
    bar = progress_bar(scans, desc="depth", unit="frame", enabled=not args.quiet)
    for scan in bar:
        out = split / "depth_u16" / f"{scan.stem}.png"
        if out.exists() and not args.overwrite:
            kept += 1
            continue
        try:
            calib = split / "calib" / f"{scan.stem}.txt"
            _write(out, _velodyne_depth(args, scan, calib, _scan_shape(args, scan)))
            written += 1
        except (CLIError, ValueError, FileNotFoundError) as exc:
            failed.append(str(exc))
    print(f"{split / 'depth_u16'}: wrote {written}, kept {kept} existing, {len(failed)} failed")
    for msg in failed:
        print(f"sneroadseg depth: error: {msg}", file=sys.stderr)
    return 1 if failed else 0


def run(args: argparse.Namespace) -> int:
    args.threads = threads_count(args.threads)
    if args.kitti:
        return _folder(args)
    if (args.disparity or args.stereo) and (args.max_edge is not None or args.no_top_clip):
        raise CLIError("--max-edge and --no-top-clip apply to scans, not to disparity or stereo")
    if args.num_disparities is not None and not args.stereo:
        raise CLIError("--num-disparities applies to --stereo only")
    if args.stereo and (args.size or args.image):
        raise CLIError("--size and --image apply to scans; a stereo pair has its own size")
    return _single(args)
