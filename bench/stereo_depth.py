"""Depth from synthetic stereo pairs (``sneroadseg.depth.depth_from_stereo``) against the exact depth.

Renders ``--pairs`` synthetic scenes (seeds 0..N-1 of ``sneroadseg.synth``,
KITTI size and intrinsics) with the right camera of the 0.54 m rig
(``render_right``), computes the stereo depth with the default
:class:`~sneroadseg.depth.StereoParams` and prints, per pair and pooled:

* depth error on the pixels where both the truth and the stereo depth exist
  and the truth is closer than 50 m: mean absolute error (m), mean relative
  error, median absolute error; the same on the road (freespace) pixels;
* valid fraction: stereo pixels with depth among the pixels with true depth
  (< 50 m; the leftmost ``num_disparities`` columns can never match), on the
  road too; and the fraction of sky pixels that wrongly get a depth;
* the road-plane deviation (``sneroadseg.normals.metrics.road_plane_deviation``:
  mean angle between the normals on the road and the plane fitted to the road's
  points, below 40 m) of normals computed from the stereo depth by SNE+, the
  inverse-depth plane fit (r = 5, 10) and PlanePCA (r = 5, 10); beside it the same
  on the exact depth (the floor: the road's own camber and grade).

    PYTHONPATH=python .venv/bin/python bench/stereo_depth.py [--pairs 6] [--size 1242x375]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from sneroadseg.depth import depth_from_stereo
from sneroadseg.normals import estimate_normals
from sneroadseg.normals.metrics import road_plane_deviation
from sneroadseg.synth import SceneConfig, render, render_right, sample_scene

MAX_Z = 50.0
ESTIMATORS = [("sne_plus", 1), ("inverse_depth_fit", 5), ("inverse_depth_fit", 10), ("plane_pca", 5),
              ("plane_pca", 10)]


def label(method, r):
    return method if method == "sne_plus" else f"{method} r={r}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--size", default="1242x375")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    rows, pooled, dev = [], {k: [] for k in ("err", "rel", "road_err", "road_rel")}, {}
    counts = np.zeros(5)
    times = []
    for seed in range(args.pairs):
        scene = sample_scene(seed, SceneConfig(size=(w, h)))
        frame, right = render(scene), render_right(scene)
        t = time.perf_counter()
        z = depth_from_stereo(frame.rgb, right, frame.calib)
        times.append(time.perf_counter() - t)
        gt = frame.depth
        truth = (gt > 0) & (gt < MAX_Z)
        ok = truth & (z > 0)
        road_truth = truth & frame.freespace
        road = ok & frame.freespace
        err, rel = np.abs(z[ok] - gt[ok]), np.abs(z[ok] - gt[ok]) / gt[ok]
        rerr = np.abs(z[road] - gt[road])
        pooled["err"].append(err)
        pooled["rel"].append(rel)
        pooled["road_err"].append(rerr)
        pooled["road_rel"].append(rerr / gt[road])
        sky = ~frame.valid
        counts += [ok.sum(), truth.sum(), road.sum(), road_truth.sum(), 0]
        sky_false = ((z > 0) & sky).sum() / max(sky.sum(), 1)
        rows.append((seed, err.mean(), rel.mean(), np.median(err), ok.sum() / truth.sum(), rerr.mean(),
                     (rerr / gt[road]).mean(), road.sum() / road_truth.sum(), sky_false))
        for m, r in ESTIMATORS:
            for src, depth in (("stereo", z), ("exact", gt)):
                n = estimate_normals(depth, frame.K, method=m, radius=r)
                dev.setdefault((label(m, r), src), []).append(
                    road_plane_deviation(n, depth, frame.K, frame.freespace))

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    print(f"Stereo depth (StereoSGBM 3-way + left-right and texture checks, default StereoParams) on "
          f"{args.pairs} synthetic {w} x {h} pairs, baseline 0.54 m; {os.cpu_count()} CPU(s) ({cpu}), "
          f"median {1e3 * statistics.median(times):.0f} ms per pair")
    print()
    print("| pair (seed) | MAE (m) | mean rel. error | median abs. error (m) | valid fraction | road MAE (m) | "
          "road rel. error | road valid fraction | sky given depth |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for s, mae, rel, med, vf, rmae, rrel, rvf, skyf in rows:
        print(f"| {s} | {mae:.3f} | {100 * rel:.2f} % | {med:.3f} | {100 * vf:.1f} % | {rmae:.3f} | "
              f"{100 * rrel:.2f} % | {100 * rvf:.1f} % | {100 * skyf:.1f} % |")
    e, r = np.concatenate(pooled["err"]), np.concatenate(pooled["rel"])
    re, rr = np.concatenate(pooled["road_err"]), np.concatenate(pooled["road_rel"])
    print(f"| all | {e.mean():.3f} | {100 * r.mean():.2f} % | {np.median(e):.3f} | "
          f"{100 * counts[0] / counts[1]:.1f} % | {re.mean():.3f} | {100 * rr.mean():.2f} % | "
          f"{100 * counts[2] / counts[3]:.1f} % | |")
    print()
    print("| normals | road-plane deviation, stereo depth (deg, mean of pairs) | on exact depth (deg) |")
    print("| --- | ---: | ---: |")
    for m, rad in ESTIMATORS:
        lab = label(m, rad)
        print(f"| {lab} | {statistics.mean(dev[(lab, 'stereo')]):.2f} | {statistics.mean(dev[(lab, 'exact')]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
