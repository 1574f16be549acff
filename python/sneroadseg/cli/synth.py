"""``sneroadseg synth``: render a synthetic RGB-D road scene set in the KITTI road layout.

    sneroadseg synth --out DIR --count N --seed S [--size WxH] [--depth-noise stereo] [--workers K] [--lidar] [--stereo]

Writes DIR/<split>/{image_2, depth_u16, gt_image_2, calib, normal_gt, meta}
and DIR/<split>/scenes.json (--stereo: also image_3, the right camera of a
0.54 m rig); the same seed gives the same files.
"""
from __future__ import annotations

import argparse

from . import CLIError
from ._args import add_out_option, add_size_option, parse_seed


def add_parser(subparsers, name: str, help: str) -> argparse.ArgumentParser:
    from ..synth.scene import DEPTH_NOISE_MODELS

    p = subparsers.add_parser(name, help=help, description=__doc__.split("\n\n")[0])
    add_out_option(p, "output root (the split folder goes inside)", required=True)
    p.add_argument("--count", type=int, required=True, help="number of frames")
    p.add_argument("--seed", type=parse_seed, default=0, help="seed of the set (default 0)")
    add_size_option(p, "image WxH (default 1242x375; KITTI intrinsics are scaled to it)", default=(1242, 375))
    p.add_argument("--depth-noise", default="none", choices=DEPTH_NOISE_MODELS,
                   help="measured-depth model written to depth_u16 (default none: exact, 1 mm steps)")
    p.add_argument("--noise-coeff", type=float, default=0.0026, help="c in sigma = c z^2 (stereo)")
    p.add_argument("--hole-fraction", type=float, default=0.03, help="fraction of holes (dropout)")
    p.add_argument("--max-range", type=float, default=60.0, help="no depth beyond this (dropout), m")
    p.add_argument("--lidar-range-noise", type=float, default=0.02, metavar="M",
                   help="standard deviation of the simulated LiDAR's ranges, m (default 0.02)")
    p.add_argument("--paved-verges", type=float, default=0.0, metavar="P",
                   help="chance that a road-level side is paved beyond its shoulder (flat, not road; default 0)")
    p.add_argument("--split", default="training", help="split folder name (default training)")
    p.add_argument("--workers", type=int, default=1, help="render in this many processes")
    p.add_argument("--lidar", action="store_true", help="also simulate a LiDAR scan per frame (velodyne/)")
    p.add_argument("--stereo", action="store_true",
                   help="also render the right camera (image_3, 0.54 m to the right, as P3 says)")
    p.add_argument("--no-obstacles", action="store_true", help="no vehicles, pedestrians, poles or trees")
    p.add_argument("--clear", action="store_true", help="no haze or fog")
    p.add_argument("--overwrite", action="store_true", help="replace an existing scene set in OUT/SPLIT")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from .._checks import MAX_THREADS
    from ..synth import SceneConfig, write_dataset
    from ..synth.writer import MAX_FRAMES

    if not 1 <= args.count <= MAX_FRAMES:
        raise CLIError(f"--count must be from 1 to {MAX_FRAMES}, got {args.count}")
    if not 1 <= args.workers <= MAX_THREADS:
        raise CLIError(f"--workers must be from 1 to {MAX_THREADS}, got {args.workers}")
    try:
        config = SceneConfig(size=args.size, depth_noise=args.depth_noise, noise_coeff=args.noise_coeff,
                             hole_fraction=args.hole_fraction, max_range=args.max_range,
                             obstacles=not args.no_obstacles, weather=not args.clear,
                             lidar_range_noise=args.lidar_range_noise, paved_verges=args.paved_verges)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    from ._paths import check_output

    check_output(args.out, "--out", kind="dir")
    names = write_dataset(args.out, args.count, args.seed, config, split=args.split, lidar=args.lidar,
                          stereo=args.stereo,
                          progress=not args.quiet, workers=args.workers, overwrite=args.overwrite)
    print(f"wrote {len(names)} frames to {args.out}/{args.split}")
    return 0
