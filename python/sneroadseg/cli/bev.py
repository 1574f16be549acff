"""``sneroadseg bev``: perspective confidence maps to the 400 x 800 BEV PNGs of a submission.

    sneroadseg bev --kitti data/kitti_road --split testing --pred results/ --out submission/
    sneroadseg bev --calib um_000000.txt --pred um_road_000000.png --out bev/um_road_000000.png

Folder form: every frame of the split needs a prediction (named like the
ground truth or like the image) and a calib file; outputs are named like the
ground truth; where the split has the image, the prediction must have its
size. All maps are transformed in memory before the first file is written, so
a bad input leaves nothing behind. The single-file form cannot check the size.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import CLIError
from ._args import add_out_option, parse_frames


def add_parser(subparsers, name: str, help_: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pred", required=True, help="folder of confidence PNGs, or one PNG with --calib")
    add_out_option(p, "output folder, or output PNG with --calib", required=True)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--kitti", help="KITTI road root (folder form)")
    src.add_argument("--calib", help="calib file of a single prediction (single-file form)")
    p.add_argument("--frames", type=parse_frames, help="folder form: only these frames, comma-separated, "
                   "e.g. uu_000000,uu_000001 (default: every frame with a calib file)")
    p.add_argument("--split", default="training", help="split with the calib files (default: training)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _transform(pred_path: Path, calib_path: Path, image_path: Path | None = None):
    from PIL import Image

    from ..kitti import Calibration, read_confidence, to_bev

    conf = read_confidence(pred_path)
    if image_path is not None:  # the lookup depends on the image size: a mismatch would be garbage
        with Image.open(image_path) as im:
            w, h = im.size
        if conf.shape != (h, w):
            raise CLIError(f"{pred_path}: prediction is {conf.shape[1]} x {conf.shape[0]}, "
                           f"image {image_path} is {w} x {h}")
    calib = Calibration.from_file(calib_path)
    return to_bev(conf, calib)


def run(args: argparse.Namespace) -> int:
    from ..io import write_png
    from ..progress import progress_bar
    from ._paths import check_output, folder_inputs, kitti_inputs

    for flag, value in (("--kitti", args.kitti), ("--calib", args.calib), ("--pred", args.pred),
                        ("--out", args.out)):
        if value is not None and not value.strip():
            raise CLIError(f"{flag}: the path is empty")
    if args.calib is not None:
        pred, out = Path(args.pred), Path(args.out)
        if pred.is_dir():
            raise CLIError(f"--pred {pred}: with --calib give one PNG, not a folder")
        if out.suffix.lower() != ".png":
            raise CLIError(f"--out {out}: with --calib give the output PNG file")
        check_output(out, "--out", inputs=[("--pred", pred), ("--calib", args.calib)])
        write_png(out, _transform(pred, Path(args.calib)))
        print(f"wrote {out}")
        return 0

    from ..kitti import KittiRoad
    from ..kitti.evaluate import find_predictions, select_frames

    ds = KittiRoad(args.kitti, args.split)
    frames = ds.require("calib", frames=select_frames(ds, args.frames) if args.frames else None)
    preds = find_predictions(args.pred, frames)
    out_dir = check_output(args.out, "--out", kind="dir",
                           inputs=folder_inputs("--pred", args.pred) + kitti_inputs("--kitti", args.kitti, args.split))
    progress = not args.quiet and sys.stderr.isatty()
    bevs = {f.gt_name: _transform(preds[f.name], f.calib, f.image)
            for f in progress_bar(frames, desc="bev", unit="frame", enabled=progress, leave=False)}
    for name, bev in bevs.items():
        write_png(out_dir / f"{name}.png", bev)
    print(f"wrote {len(bevs)} BEV maps (400 x 800) to {out_dir}")
    return 0
