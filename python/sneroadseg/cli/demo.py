"""``sneroadseg demo``: the out-of-the-box run, no data needed.

Renders a small synthetic train/validation set, trains RoadSeg+ on the CPU
(EfficientNet-Lite0 from its ImageNet weights, with the real KITTI frames
without depth where a KITTI root is found; ResNet-18 from random weights
without sneroadseg[pretrained] or with --no-pretrained), evaluates every
level in perspective and bird's-eye view, and writes a report folder
(report.md, figures, the checkpoint). About 8 minutes
at most: training stops within 450 s, and on a machine too slow or busy for
all its epochs the summary says so. About 90 MB of disk. --quick is a smoke
run of well under a minute.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from . import CLIError
from ._args import add_normal_options, add_out_option, add_threads_option, normal_choice, parse_seed


def add_parser(subparsers, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_out_option(p, "report folder (default demo_report)", default="demo_report")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty folder that is not a previous demo output "
                        "(its files stay: a folder that already holds a name the demo writes, data/, model/, "
                        "real/, report.md or a figure, is refused)")
    p.add_argument("--quick", action="store_true", help="tiny smoke run (seconds, poor accuracy)")
    p.add_argument("--seed", type=parse_seed, default=0, help="seed of the scenes and the training (default 0)")
    p.add_argument("--epochs", type=int, help="override the number of training epochs")
    add_threads_option(p, "torch CPU threads", "torch's default (all cores)", "before each epoch",
                       default="auto")
    p.add_argument("--overlay-threshold", default="maxf", metavar="maxf|P",
                   help="probability at which overlays.png counts a pixel as road: maxf (default, the "
                        "MaxF operating point) or a number in [0, 1] such as 0.5")
    p.add_argument("--kitti", default="auto", metavar="ROOT|auto|none",
                   help="real KITTI road root: the model is scored on its frames in the report (with "
                        "--train-on-real its frames without depth also join training) (default auto: "
                        "$SNEROADSEG_KITTI, else ../shared/data/kitti_road if present)")
    p.add_argument("--train-on-real", action="store_true",
                   help="also train on the real frames of --kitti that have no depth (RGB-only, zero normals; "
                        "the test frames stay out), with normal dropout 0.5 on the synthetic ones, in 12 "
                        "epochs (lr halved every 5) instead of 20 to fit the same time budget")
    p.add_argument("--no-pretrained", action="store_true",
                   help="train ResNet-18 from random weights (the recipe without sneroadseg[pretrained]) "
                        "instead of EfficientNet-Lite0 from its ImageNet weights with the real frames")
    add_normal_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def run(args: argparse.Namespace) -> int:
    from ..workflows.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick() if args.quick else DemoConfig()
    cfg.seed = args.seed
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError("--epochs must be >= 1")
        cfg.epochs = cfg.real_epochs = cfg.pretrained_epochs = cfg.pretrained_real_epochs = args.epochs
    cfg.num_threads = args.threads
    cfg.kitti = None if args.kitti.lower() == "none" else args.kitti
    cfg.real_training = args.train_on_real
    cfg.pretrained = None if args.no_pretrained else "auto"
    if cfg.kitti not in (None, "auto") and not (Path(cfg.kitti) / "training" / "image_2").is_dir():
        raise CLIError(f"--kitti {cfg.kitti}: not a KITTI road root (no training/image_2)")
    from ..workflows.predict import parse_overlay_threshold

    cfg.overlay_threshold = parse_overlay_threshold(args.overlay_threshold)
    cfg.progress = not args.quiet
    choice = normal_choice(args)
    cfg.normal_method, cfg.normal_radius = choice.method, choice.radius
    from ._paths import check_output

    check_output(args.out, "--out", kind="dir")
    summary = run_demo(args.out, cfg, overwrite=args.overwrite)
    print(summary)
    return 0
