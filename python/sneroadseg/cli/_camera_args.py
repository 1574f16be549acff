"""``predict --images``: the options of plain inputs with one camera file, and their run (docs/camera.md).

    sneroadseg predict --checkpoint best.pt --images frames/ --camera camera.yaml --out pred \\
        [--depth depth/ --depth-scale 0.001 | --velodyne velodyne/] [--camera-height 1.65 --camera-pitch 0.5]

``--images`` is a folder, a glob pattern (quoted) or a video; ``--camera`` a
KITTI calib file, a ROS ``camera_info`` YAML, an OpenCV ``FileStorage``
YAML/XML or ``fx fy cx cy [k1 k2 p1 p2 k3]``.
"""
from __future__ import annotations

import argparse
from fractions import Fraction

from . import CLIError

#: The KITTI-root options that have no meaning with --images (flag, default).
KITTI_ONLY = (("--frames", "frames", None), ("--split", "split", "training"), ("--bev", "bev", False),
              ("--missing-depth", "missing_depth", None), ("--require-depth", "require_depth", False),
              ("--cache-dir", "cache_dir", None))

#: The --images options that need --images (flag, attribute, default).
IMAGES_ONLY = (("--camera", "camera", None), ("--depth", "depth", None), ("--depth-scale", "depth_scale", None),
               ("--velodyne", "velodyne", None),
               ("--camera-height", "camera_height", None), ("--camera-pitch", "camera_pitch", None),
               ("--grid-cell", "grid_cell", None), ("--grid-x", "grid_x", None), ("--grid-z", "grid_z", None),
               ("--video-out", "video_out", None))


def parse_scale(text: str) -> float:
    """``0.001``, ``1/256``: a positive number of metres per stored unit."""
    try:
        value = float(Fraction(text.strip()))
    except (ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"expected metres per stored unit such as 0.001 or 1/256, got {text!r}"
                                         ) from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def parse_range(text: str) -> tuple[float, float]:
    """``MIN,MAX`` metres with MIN < MAX."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX in metres such as -10,10, got {text!r}") from None
    if not lo < hi or not all(abs(v) < 1e6 for v in (lo, hi)):
        raise argparse.ArgumentTypeError(f"expected MIN,MAX with MIN < MAX, got {text!r}")
    return lo, hi


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def add_camera_options(p: argparse.ArgumentParser) -> None:
    """The --images options (a group of their own in --help)."""
    g = p.add_argument_group("your own camera (instead of --data; see docs/camera.md)")
    g.add_argument("--images", metavar="DIR|GLOB|VIDEO",
                   help="a folder of images, a quoted glob pattern or a video file; maps are named after the inputs")
    g.add_argument("--camera", metavar="FILE",
                   help="the camera file: KITTI calib, ROS camera_info YAML, OpenCV FileStorage YAML/XML or "
                        "'fx fy cx cy [k1 k2 p1 p2 k3]'; lens distortion is removed before the normals")
    g.add_argument("--depth", metavar="DIR",
                   help="depth maps paired with the images by name (.png 16-bit, .npy, .tif/.tiff, .exr); "
                        "frames without one are predicted from RGB alone")
    g.add_argument("--velodyne", metavar="DIR",
                   help="KITTI Velodyne scans (.bin) paired with the images by name, densified into depth "
                        "(needs a KITTI calib file with Tr_velo_to_cam as --camera; instead of --depth)")
    g.add_argument("--depth-scale", type=parse_scale, metavar="S",
                   help="metres per stored unit of integer depth (default 0.001: millimetre PNGs; 1/256 for "
                        "some datasets); float depth is in metres")
    g.add_argument("--camera-height", type=_float, metavar="H",
                   help="the camera's height above a flat road (m): the road plane, instead of fitting it to "
                        "the depth of the pixels called road")
    g.add_argument("--camera-pitch", type=_float, metavar="P",
                   help="degrees the camera looks down (with --camera-height; default 0)")
    g.add_argument("--grid-cell", type=_float, metavar="M", help="freespace grid cell (m, default 0.05)")
    g.add_argument("--grid-x", type=parse_range, metavar="MIN,MAX",
                   help="the grid's range to the right (m, default -10,10; write --grid-x=-5,5 when MIN "
                        "is negative)")
    g.add_argument("--grid-z", type=parse_range, metavar="MIN,MAX",
                   help="the grid's range ahead (m, default 6,46)")
    g.add_argument("--video-out", metavar="FILE.mp4",
                   help="also write the overlays as one video (OpenCV, codec mp4v; .mp4, .m4v, .mov, .avi or "
                        ".mkv), at the input video's frame rate (10 per second for images)")


def check_mode(args: argparse.Namespace) -> bool:
    """True for --images; CLIError for a mix of the two modes' options or neither input."""
    if args.images is None:
        if args.data is None:
            raise CLIError("give --data ROOT (a KITTI-layout root) or --images DIR|GLOB|VIDEO with --camera FILE")
        given = [flag for flag, attr, default in IMAGES_ONLY if getattr(args, attr) != default]
        if given:
            raise CLIError(f"{given[0]} needs --images (with --data the KITTI root's calib files serve)")
        return False
    if args.data is not None:
        raise CLIError("--data and --images are two ways in: give one")
    if args.camera is None:
        raise CLIError("--images needs --camera FILE (its intrinsics)")
    given = [flag for flag, attr, default in KITTI_ONLY if getattr(args, attr) != default]
    if given:
        raise CLIError(f"{given[0]} is for --data (a KITTI root); with --images every frame is predicted "
                       "and grids in metres go to OUT/grid/")
    if args.camera_pitch is not None and args.camera_height is None:
        raise CLIError("--camera-pitch needs --camera-height")
    if args.velodyne is not None and args.depth is not None:
        raise CLIError("--depth and --velodyne are two sources of depth: give one")
    if args.depth_scale is not None and args.depth is None:
        raise CLIError("--depth-scale needs --depth DIR")
    return True


def run_images(args: argparse.Namespace, normals) -> int:
    """``predict --images``: :func:`sneroadseg.workflows.camera_predict.predict_images`."""
    from pathlib import Path

    from ..freespace_grid import GridSpec
    from ..workflows.camera_predict import predict_images
    from ..workflows.predict import parse_overlay_threshold
    from ._paths import check_output

    spec = parse_overlay_threshold(args.overlay_threshold)
    threshold = 0.5 if isinstance(spec, str) else float(spec)  # "maxf": no ground truth, so no MaxF
    images = Path(args.images)
    inputs = [("--checkpoint", args.checkpoint), ("--camera", args.camera), ("--depth", args.depth),
              ("--velodyne", args.velodyne),
              ("--images", images if images.exists() else images.parent)]
    check_output(args.out, "--out", kind="dir", inputs=inputs)
    if args.video_out is not None:
        check_output(args.video_out, "--video-out", kind="file", inputs=inputs)
    defaults = GridSpec()
    try:
        grid = GridSpec(args.grid_cell if args.grid_cell is not None else defaults.cell,
                        args.grid_x or defaults.x_range, args.grid_z or defaults.z_range)
    except ValueError as exc:
        raise CLIError(f"--grid-cell/--grid-x/--grid-z: {exc}") from None
    info: list[str] = []
    written = predict_images(args.checkpoint, args.images, args.camera, args.out, depth_dir=args.depth,
                             velodyne_dir=args.velodyne,
                             depth_scale=args.depth_scale or 0.001, camera_height=args.camera_height,
                             camera_pitch=args.camera_pitch, levels=args.levels, size=args.size,
                             device=args.device, engine=args.engine, overlays=not args.no_overlays,
                             threshold=threshold, grid=grid, progress=not args.quiet, info=info,
                             normals=normals, tta=args.tta, video_out=args.video_out,
                             prefetch=args.prefetch)
    print(f"wrote {len(written)} confidence maps to {args.out} (overlay/, grid/, plane/ beside them)")
    for line in info:
        print(line)
    return 0
