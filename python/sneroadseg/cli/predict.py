"""``sneroadseg predict``: confidence maps (and BEV maps, overlays) from a RoadSeg+ checkpoint.

    sneroadseg predict --checkpoint runs/r18/best.pt --data data --levels 3 --out pred [--bev]
    sneroadseg evaluate --pred pred --kitti data       # then score them
    sneroadseg predict --checkpoint runs/r18/best.pt --images frames/ --camera camera.yaml --out pred

Maps are 8-bit PNGs named like the KITTI ground truth (um_road_000000.png) at
each frame's own size; --bev also writes the 400x800 bird's-eye views to
OUT/bev/ (a benchmark submission); overlays go to OUT/overlay/ where ground
truth exists (true positives green, false positives blue, false negatives red;
frames without ground truth show the predicted road in green). Overlays are
drawn at the threshold that gives MaxF on the predicted frames (the KITTI
benchmark's operating point), or at --overlay-threshold 0.5 or any other
value; without ground truth the threshold is 0.5. The command prints which.

On the CPU the network runs through the fastest engine measured for the
thread count (same probabilities to 1e-4): on one thread "winograd" (PyTorch
with NNPACK's Winograd 3 x 3 convolutions, about 0.4x PyTorch's time), on
more threads onnxruntime when it is installed (about half of PyTorch's
time). onnxruntime's ONNX model is exported on the first run and cached
beside the checkpoint (best.pt.L3-1248x384-<key>.onnx, keyed by the
checkpoint's content, so a retrained checkpoint is exported again).
--engine torch runs PyTorch instead.

--tta averages the prediction over more views of each frame: the mirrored
frame (flip), the frame without its normals (normals: the RGB-only
prediction of a model trained with normal dropout or on RGB-only frames), or
all four combinations (flip+normals). docs/training.md gives what each gains
on the real frames.

Frames without a depth map (most real KITTI road frames) have no normals.
--missing-depth says what they get: skip (default: left out, with a line
naming them), rgb (predicted from RGB alone: all-zero normals, which a model
trained with --missing-normals skip keeps out of its normal stream) or fail
(an error naming them). sneroadseg depth --kitti ROOT makes depth maps for
the frames that have a Velodyne scan.

The network runs at the checkpoint's training input size (printed; 256 x 64
for the demo's model) unless --size says otherwise; the maps are upsampled
to each frame's own size.

The normal input is made with the estimator the checkpoint was trained on
(recorded in it; SNE+ for older checkpoints). --normals / --normal-radius
override it, with a warning: the network never saw such normals.

Your own camera (docs/camera.md): --images DIR|GLOB|VIDEO with --camera FILE
(a ROS camera_info or OpenCV FileStorage YAML/XML, a KITTI calib file, or
'fx fy cx cy [k1 k2 p1 p2 k3]') instead of --data. Lens distortion is
removed before the normals; --depth DIR pairs depth maps with the images by
name (--depth-scale S: metres per stored unit, 0.001 by default); frames
without depth are predicted from RGB alone. Maps are named after the inputs
(a video's frames <video>_<index>); OUT/overlay/ shows the road at
--overlay-threshold (0.5 for maxf: no ground truth); OUT/grid/ holds each
frame's road probability on a metric ground grid (PNG + .npz, --grid-cell,
--grid-x, --grid-z), OUT/plane/ its road plane: fitted to the depth of the
pixels called road and smoothed over the frames, or --camera-height H
[--camera-pitch P].
"""
from __future__ import annotations

import argparse

from . import CLIError
from ._args import (
    FRAMES_HELP,
    add_normal_options,
    add_out_option,
    add_size_option,
    normal_choice,
    parse_frames,
)


def add_parser(subparsers, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a RoadSeg+ checkpoint (best.pt)")
    p.add_argument("--data", help="KITTI-layout root (or --images with --camera: your own camera, below)")
    p.add_argument("--split", default="training", help="training or testing (default training)")
    p.add_argument("--frames", type=parse_frames, help=FRAMES_HELP)
    p.add_argument("--missing-depth", choices=("skip", "rgb", "fail"), default=None,
                   help="frames without a depth map: skip (default: leave them out and name them), rgb "
                        "(predict them from RGB alone, zero normals) or fail (an error naming them)")
    p.add_argument("--require-depth", action="store_true", help="the same as --missing-depth fail")
    p.add_argument("--levels", type=int, default=3, help="network levels to run (1..5, default 3)")
    add_out_option(p, "output folder", required=True)
    p.add_argument("--bev", action="store_true", help="also write 400x800 BEV maps to OUT/bev/")
    p.add_argument("--no-overlays", action="store_true", help="skip the overlay images")
    p.add_argument("--overlay-threshold", default="maxf", metavar="maxf|P",
                   help="probability at which overlays count a pixel as road: maxf (default, the MaxF "
                        "operating point on these frames) or a number in [0, 1] such as 0.5")
    add_size_option(p, "network input WxH (default: the checkpoint's)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    p.add_argument("--engine", default="auto", choices=("auto", "torch", "onnxruntime", "winograd"),
                   help="auto (default: on the CPU winograd for one thread, else onnxruntime when installed, "
                        "else torch), torch, onnxruntime (the ONNX model is exported once and cached beside "
                        "the checkpoint) or winograd (NNPACK's Winograd convolutions, CPU)")
    p.add_argument("--tta", default="none", choices=("none", "flip", "normals", "flip+normals"),
                   help="test-time augmentation: the mean prediction over the mirrored input (flip), over the "
                        "input with and without its normals (normals), or both; one forward pass per view "
                        "(default none)")
    p.add_argument("--cache-dir", help="normals cache folder")
    p.add_argument("--prefetch", type=_prefetch, default=2, metavar="N",
                   help="frames decoded, given their normals and resized ahead of the network while the "
                        "maps of the frames before are written (default 2; 0: one frame at a time; the "
                        "same files either way)")
    add_normal_options(p, from_checkpoint=True)
    from ._camera_args import add_camera_options

    add_camera_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _prefetch(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return n


def _normals(args: argparse.Namespace):
    """--normals/--normal-radius; a half given alone keeps the checkpoint's other half."""
    if args.normals is None and args.normal_radius is None:
        return None
    from ..model.checkpoint import load_checkpoint
    from ..normals import NormalChoice

    trained = NormalChoice.from_record(load_checkpoint(args.checkpoint)["extra"].get("normals"),
                                       args.checkpoint)
    return normal_choice(args, trained)


def run(args: argparse.Namespace) -> int:
    from ..workflows.predict import parse_overlay_threshold, predict_dir
    from ._camera_args import check_mode, run_images

    if check_mode(args):  # --images --camera: plain inputs, one camera file (docs/camera.md)
        return run_images(args, _normals(args))

    threshold = parse_overlay_threshold(args.overlay_threshold)  # a bad value fails before any work
    if args.require_depth and args.missing_depth not in (None, "fail"):
        raise CLIError(f"--require-depth contradicts --missing-depth {args.missing_depth}")
    missing_depth = "fail" if args.require_depth else args.missing_depth or "skip"
    from ._paths import check_output, kitti_inputs

    inputs = [("--checkpoint", args.checkpoint)] + kitti_inputs("--data", args.data, args.split)
    check_output(args.out, "--out", kind="dir", inputs=inputs)
    if args.cache_dir:
        check_output(args.cache_dir, "--cache-dir", kind="dir", inputs=inputs)
    info: list[str] = []
    written = predict_dir(args.checkpoint, args.data, args.out, levels=args.levels, split=args.split,
                          bev=args.bev, overlays=not args.no_overlays, size=args.size, device=args.device,
                          cache_dir=args.cache_dir, progress=not args.quiet, frames=args.frames,
                          overlay_threshold=threshold, info=info, engine=args.engine,
                          missing_depth=missing_depth, normals=_normals(args), tta=args.tta,
                          prefetch=args.prefetch)
    print(f"wrote {len(written)} confidence maps to {args.out}" + (" (and bev/)" if args.bev else ""))
    for line in info:
        print(line)
    return 0
