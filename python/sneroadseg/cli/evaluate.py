"""``sneroadseg evaluate``: the KITTI road benchmark table of a folder of confidence maps.

    sneroadseg evaluate --pred results/ --kitti data/kitti_road --space bev --json r.json --plot pr.png

Predictions are 8-bit PNGs named like the ground truth (``um_road_000000.png``)
or like the image (``um_000000.png``). Every ground-truth frame needs one. The
JSON and the plot are written only once everything has been evaluated.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..io import atomic_path
from . import CLIError
from ._args import parse_frames


def add_parser(subparsers, name: str, help_: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pred", required=True, help="folder of 8-bit confidence PNGs (255 = road)")
    p.add_argument("--kitti", required=True, help="KITTI road root (with training/gt_image_2)")
    p.add_argument("--split", default="training", help="split folder (default: training)")
    p.add_argument("--frames", type=parse_frames, help="only these frames, comma-separated, e.g. "
                   "uu_000000,uu_000001: each needs ground truth and a prediction (default: every "
                   "ground-truth frame)")
    p.add_argument("--space", choices=("bev", "perspective"), default="bev",
                   help="evaluate in the benchmark's bird's-eye view (default) or in the image")
    p.add_argument("--json", help="write the metrics (fractions, counts, curves) to this file")
    p.add_argument("--plot", help="write precision-recall curves to this PNG")
    p.add_argument("--workers", type=int, default=0, help="decoding threads (0 = one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _write_json(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        json.dump(payload, fh, indent=1)


def run(args: argparse.Namespace) -> int:
    from ..kitti import evaluate_dir, format_table

    if args.workers < 0:
        raise CLIError(f"--workers must be >= 0, got {args.workers}")
    if args.plot and Path(args.plot).suffix.lower() != ".png":
        raise CLIError(f"--plot {args.plot}: must be a .png file")
    from ._paths import check_distinct, check_output, folder_inputs, kitti_inputs

    inputs = folder_inputs("--pred", args.pred, files=True) + kitti_inputs("--kitti", args.kitti, args.split, True)
    for flag, out in (("--json", args.json), ("--plot", args.plot)):
        if out:
            check_output(out, flag, inputs=inputs)
    check_distinct([("--json", args.json), ("--plot", args.plot)])
    progress = not args.quiet and sys.stderr.isatty()
    results = evaluate_dir(args.pred, args.kitti, args.split, args.space,
                           workers=args.workers or None, progress=progress, frames=args.frames)
    subset = f" ({len(args.frames)} frames)" if args.frames else ""
    print(f"KITTI road, {args.split}, {args.space}{subset}: {args.pred}")
    print(format_table(results))
    if args.json:
        _write_json(Path(args.json), {
            "pred": str(args.pred), "kitti": str(args.kitti), "split": args.split,
            "space": args.space, "categories": {c: m.to_dict() for c, m in results.items()}})
    if args.plot:
        from ..kitti.plot import plot_pr_curves

        plot_pr_curves(results, args.plot, title=f"KITTI road ({args.space}): {Path(args.pred).name}")
    return 0
