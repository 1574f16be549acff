"""Surface normals on real sensor depth: road-plane deviation and speed, every estimator side by side.

Real KITTI frames with depth in ``../shared/data/kitti_road/training``:
uu_000000 and uu_000001 (``depth_u16``, densified from LiDAR by their
authors) and um_000000 (its real Velodyne scan, densified here by
``sneroadseg.depth.depth_from_velodyne``, the ``sneroadseg depth`` path).
Real depth has no ground-truth normals, so the measure is the road-plane
deviation (:func:`sneroadseg.normals.metrics.road_plane_deviation`): the mean
angle between the normals on ground-truth road pixels closer than 40 m and
the least-squares plane of those pixels' points, refitted on the 80 % closest
to it. The road's camber keeps it above zero.

Timing: ms per frame at 1242 x 375 (um_000000's depth), median of
``--repeats`` calls, every configuration interleaved in each round so that
all of them see the same machine load; with ``--threads`` (default 2) and
with one thread.

    PYTHONPATH=python .venv/bin/python bench/real_normals.py [--repeats 7] [--threads 2]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from sneroadseg.calib import intrinsics_from_calib
from sneroadseg.depth.densify import depth_from_velodyne
from sneroadseg.io import read_depth_u16, read_rgb
from sneroadseg.kitti import read_gt
from sneroadseg.normals import METHODS, estimate_normals
from sneroadseg.normals.metrics import road_plane_deviation

REPO = Path(__file__).resolve().parents[1]
RADII = (1, 3, 5, 10)
#: Slow configurations are timed with fewer repeats (seconds per call).
SLOW = {("plane_pca", 10), ("plane_pca", 5), ("three_f2n_median", 10), ("three_f2n_median", 5)}


def load_frames(root: Path) -> dict[str, tuple[np.ndarray, tuple, np.ndarray]]:
    train = root / "training"
    frames = {}
    for name in ("uu_000000", "uu_000001"):
        frames[name] = read_depth_u16(train / "depth_u16" / f"{name}.png")
    shape = read_rgb(train / "image_2" / "um_000000.png").shape[:2]
    frames["um_000000"] = depth_from_velodyne(train / "velodyne" / "um_000000.bin",
                                              train / "calib" / "um_000000.txt", shape)
    out = {}
    for name, z in frames.items():
        cat, num = name.split("_")
        road, _ = read_gt(train / "gt_image_2" / f"{cat}_road_{num}.png")
        out[name] = (z, intrinsics_from_calib(train / "calib" / f"{name}.txt"), road)
    return out


def timings(z, K, configs, threads: int, repeats: int) -> dict:
    times = {c: [] for c in configs}
    for rnd in range(repeats):
        for c in configs:
            if c in SLOW and rnd >= 2:
                continue
            m, r = c
            t = time.perf_counter()
            estimate_normals(z, K, m, radius=r, num_threads=threads)
            times[c].append(time.perf_counter() - t)
    return {c: statistics.median(t) for c, t in times.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti_road")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    if not (args.kitti / "training").is_dir():
        print(f"{args.kitti}: no KITTI road training folder", file=sys.stderr)
        return 2

    frames = load_frames(args.kitti)
    configs = [(m, r) for m in METHODS for r in RADII]
    dev = {(c, f): road_plane_deviation(estimate_normals(z, K, c[0], radius=c[1]), z, K, road)
           for c in configs for f, (z, K, road) in frames.items()}
    z, K, _ = frames["um_000000"]
    estimate_normals(z, K, num_threads=args.threads)       # warm the threads
    t_many = timings(z, K, configs, args.threads, args.repeats)
    t_one = timings(z, K, configs, 1, args.repeats)

    try:
        import subprocess
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        cpu = next(line.split(":", 1)[1].strip() for line in cpu.splitlines() if line.startswith("Model name"))
    except Exception:  # noqa: BLE001 - the CPU name is decoration
        cpu = "unknown CPU"
    h, w = z.shape
    names = list(frames)
    print(f"Road-plane deviation (mean deg; GT road, z < 40 m) and ms per {w} x {h} frame, "
          f"{cpu}, {args.threads} threads and 1 thread, median of {args.repeats}\n")
    print("| method | radius | " + " | ".join(names) + f" | mean | ms ({args.threads} thr) | ms (1 thr) |")
    print("| --- | ---: |" + " ---: |" * (len(names) + 3))
    for c in configs:
        cells = [f"{dev[(c, f)]:.3f}" for f in names]
        print(f"| {c[0]} | {c[1]} | " + " | ".join(cells) +
              f" | {np.mean([dev[(c, f)] for f in names]):.3f} | {1e3 * t_many[c]:.2f} | {1e3 * t_one[c]:.2f} |")
    ref = ("plane_pca", 10)
    print()
    for r in RADII:
        c = ("inverse_depth_fit", r)
        print(f"- inverse_depth_fit r={r}: um_000000 {dev[(c, 'um_000000')]:.3f} deg "
              f"(plane_pca r=10: {dev[(ref, 'um_000000')]:.3f}), {1e3 * t_many[c]:.2f} ms, "
              f"{t_many[ref] / t_many[c]:.0f}x faster than plane_pca r=10 ({args.threads} threads)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
