"""RoadSeg+ trained on LiDAR-like depth: SNE+ against the inverse-depth fit, same seed and budget.

Real depth is densified LiDAR, not exact depth. This renders synthetic
scenes at 1242 x 375 with their simulated 64-beam scans (``synth --lidar``:
2 cm range noise, dropouts), replaces each exact depth map by the scan
densified with the project's ``densify`` (as ``sneroadseg depth`` does,
rounded to millimetres, depth beyond 65.535 m dropped as ``depth_u16``
cannot hold it), then trains the same network twice, with the same seed,
scenes, epochs and input size, once on SNE+ normals and once on the
inverse-depth fit's, and reports the validation MaxF per level.

    PYTHONPATH=python .venv/bin/python bench/lidar_training.py [--train 40] [--val 16] [--epochs 12]
        [--size 320x96] [--radius 10] [--out bench/out/lidar_training]
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def lidar_root(root: Path, count: int, seed: int) -> Path:
    """A synthetic KITTI root whose depth_u16 maps are densified simulated scans."""
    from sneroadseg import io as sio
    from sneroadseg.depth.densify import depth_from_velodyne
    from sneroadseg.synth import SceneConfig, write_dataset

    write_dataset(root, count, seed, SceneConfig(), split="training", lidar=True, progress=False,
                  overwrite=True)
    train = root / "training"
    shutil.rmtree(train / "normal_gt", ignore_errors=True)   # exact normals: not used here
    for depth_png in sorted((train / "depth_u16").glob("*.png")):
        name = depth_png.stem
        shape = sio.read_depth_u16(depth_png).shape
        d = depth_from_velodyne(train / "velodyne" / f"{name}.bin", train / "calib" / f"{name}.txt", shape)
        d = np.where(d <= 65.535, d, 0.0)
        sio.write_depth_u16(depth_png, d)
    return root


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--train", type=int, default=40)
    p.add_argument("--val", type=int, default=16)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--size", default="320x96")
    p.add_argument("--radius", type=int, default=10, help="radius of the inverse-depth fit (10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "lidar_training")
    args = p.parse_args(argv)
    w, h = (int(t) for t in args.size.lower().split("x"))

    from sneroadseg.workflows.train import TrainConfig, train

    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tr = lidar_root(args.out / "train_data", args.train, args.seed)
    va = lidar_root(args.out / "val_data", args.val, args.seed + 1_000_003)
    print(f"rendered and densified {args.train} + {args.val} scenes in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)
    rows = {}
    for method, radius in (("sne_plus", 1), ("inverse_depth_fit", args.radius)):
        run = args.out / f"run_{method}_r{radius}"
        shutil.rmtree(run, ignore_errors=True)
        cfg = TrainConfig(data=str(tr), val=str(va), size=(w, h), levels=4, epochs=args.epochs, batch_size=2,
                          lr=0.02, lr_step=max(1, args.epochs // 3), lr_gamma=0.5, patience=None,
                          out=str(run), seed=args.seed, device="cpu", in_memory=True, num_threads="auto",
                          progress=False, normal_method=method, normal_radius=radius)
        t = time.perf_counter()
        result = train(cfg)
        rows[(method, radius)] = (result, time.perf_counter() - t)
        print(f"{method} r={radius}: best level-3 MaxF {100 * result.best_maxf:.2f} % at epoch "
              f"{result.best_epoch}", file=sys.stderr)

    print(f"\nRoadSeg+ (ResNet-18, 4 levels) on densified simulated LiDAR depth: {args.train} training and "
          f"{args.val} validation scenes rendered at 1242 x 375, network input {w} x {h}, {args.epochs} "
          f"epochs, seed {args.seed}\n")
    print("| normals | best level-3 validation MaxF (%) | at epoch | training time (s) |")
    print("| --- | ---: | ---: | ---: |")
    for (method, radius), (result, secs) in rows.items():
        print(f"| {method} r={radius} | {100 * result.best_maxf:.2f} | {result.best_epoch} | {secs:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
