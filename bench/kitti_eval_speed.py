"""KITTI road evaluation speed: C++ kernels vs the NumPy reference, BEV and perspective.

Evaluates the 127 real training frames of ../shared/data/kitti_road with
predictions made from the ground truth (box-blurred, 8-bit), and prints time
per frame and the ratio, side by side in one run:

* "in memory": ground truth and predictions already decoded (the kernels only);
* "with PNG decoding": every frame read from its PNG files (Pillow);
* the whole ``sneroadseg evaluate`` command (a fresh interpreter, files in, table out).

    PYTHONPATH=python .venv/bin/python bench/kitti_eval_speed.py [--repeats 3]

Both implementations must give the same metrics (checked to 1e-12 here too).
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter

REPO = Path(__file__).resolve().parents[1]

from sneroadseg import _core  # noqa: E402
from sneroadseg.io import read_gray8, read_rgb  # noqa: E402
from sneroadseg.kitti import Accumulator, Calibration, KittiRoad, decode_gt, evaluate_dir, write_confidence  # noqa: E402
from sneroadseg.kitti import reference as ref  # noqa: E402


def cpp_frame(rgb, conf, tr33, space, acc):
    """What sneroadseg.kitti.evaluate does per frame: one fused pass (grid projected on the fly)."""
    fn, fp, pos, neg, bad = _core.kitti_gt_counts(conf, rgb, tr33=tr33 if space == "bev" else None,
                                                  num_threads=1)
    assert bad < 0
    acc.add_counts(fn, fp, pos, neg)


def numpy_frame(rgb, conf, tr33, space, counts):
    if space == "bev":
        lk = ref.bev_lookup(tr33, rgb.shape[1], rgb.shape[0])
        rgb, conf = ref.bev_gather(rgb, lk), ref.bev_gather(conf, lk)
    road, valid, bad = ref.decode_gt(rgb)
    assert bad < 0
    counts.append(ref.frame_counts(conf, road, valid))


def run_cpp(items, space, decode):
    acc = Accumulator(num_threads=1)
    for gt, pred, tr33 in items:
        rgb, conf = (read_rgb(gt), read_gray8(pred)) if decode else (gt, pred)
        cpp_frame(rgb, conf, tr33, space, acc)
    return acc.result()


def run_cpp_pool(items, space, decode, workers):
    """As sneroadseg.kitti.evaluate_frames runs it: one frame per worker thread."""
    def one(item):
        gt, pred, tr33 = item
        rgb, conf = (read_rgb(gt), read_gray8(pred)) if decode else (gt, pred)
        return _core.kitti_gt_counts(conf, rgb, tr33=tr33 if space == "bev" else None,
                                     num_threads=1)[:4]

    acc = Accumulator()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for counts in pool.map(one, items):
            acc.add_counts(*counts)
    return acc.result()


def run_numpy(items, space, decode):
    counts = []
    for gt, pred, tr33 in items:
        rgb, conf = (read_rgb(gt), read_gray8(pred)) if decode else (gt, pred)
        numpy_frame(rgb, conf, tr33, space, counts)
    fn, fp, pos, neg = ref.reduce_counts(*(np.array([c[i] for c in counts]) for i in range(4)))
    return ref.metrics(fn, fp, pos, neg)


def timed(fn, repeats):
    """Median wall time, median CPU time of this process, and the result."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), statistics.median(cpu), out


def main() -> int:
    tmp = Path(tempfile.mkdtemp(prefix="kitti_bench_"))
    try:
        return bench(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench(tmp: Path) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default=str(REPO.parent / "shared/data/kitti_road"))
    ap.add_argument("--repeats", type=int, default=3, help="C++ repeats (median); NumPy runs once")
    args = ap.parse_args()
    ds = KittiRoad(args.kitti)
    frames = [f for f in ds.frames if f.gt is not None]
    n = len(frames)
    mem, files = [], []
    for f in frames:
        rgb = read_rgb(f.gt)
        road, valid = decode_gt(rgb)
        pred = np.clip(uniform_filter((road & valid).astype(np.float32), 15), 0, 1)
        path = tmp / f"{f.gt_name}.png"
        write_confidence(path, pred)
        # The homography is derived once per frame here, for both sides: the
        # comparison is of the kernels (the whole command below includes it).
        tr33 = Calibration.from_file(f.calib).road_to_image
        mem.append((rgb, read_gray8(path), tr33))
        files.append((f.gt, path, tr33))

    workers = os.cpu_count() or 1
    rows = []
    for space in ("bev", "perspective"):
        for decode, items in ((False, mem), (True, files)):
            t_cpp, c_cpp, m_cpp = timed(lambda: run_cpp(items, space, decode), args.repeats)
            t_pool, _, m_pool = timed(lambda: run_cpp_pool(items, space, decode, workers), args.repeats)
            t_np, c_np, m_np = timed(lambda: run_numpy(items, space, decode), 1)
            for key in ("maxf", "ap", "precision", "recall", "fpr", "fnr"):
                assert abs(getattr(m_cpp, key) - m_np[key]) <= 1e-12, key
                assert getattr(m_pool, key) == getattr(m_cpp, key), key
            rows.append((space, "with PNG decoding" if decode else "in memory",
                         1e3 * t_cpp / n, 1e3 * t_pool / n, 1e3 * t_np / n, m_cpp.maxf,
                         c_np / c_cpp))

    # The whole command: fresh interpreter, thread pool, PNG decoding, table.
    cli = []
    env = dict(os.environ)  # the same sneroadseg as this process (installed or PYTHONPATH)
    for space in ("bev", "perspective"):
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "sneroadseg", "evaluate", "--pred", str(tmp),
                            "--kitti", args.kitti, "--space", space, "--quiet"],
                           check=True, env=env, stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - t)
        cli.append((space, statistics.median(times)))
    res = evaluate_dir(tmp, args.kitti)
    assert abs(res["urban_road"].maxf - rows[0][5]) <= 1e-12

    print(f"KITTI road evaluation, {n} frames (urban_road MaxF of the blurred GT: "
          f"BEV {100 * rows[0][5]:.2f}, perspective {100 * rows[2][5]:.2f}), "
          f"{os.cpu_count()} CPU(s), load average {os.getloadavg()[0]:.1f} at the end")
    print()
    print(f"| space | input | C++ 1 thread ms/frame | C++ {workers} workers ms/frame | "
          "NumPy ms/frame | NumPy / C++ 1 thread | NumPy / C++ workers | NumPy / C++ CPU time |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for space, inp, tc, tp, tn, _, cpu_ratio in rows:
        print(f"| {space} | {inp} | {tc:.2f} | {tp:.2f} | {tn:.2f} | {tn / tc:.1f}x | "
              f"{tn / tp:.1f}x | {cpu_ratio:.1f}x |")
    print()
    print("| command | wall time (s), median of", args.repeats, "|")
    print("| --- | ---: |")
    for space, t in cli:
        print(f"| sneroadseg evaluate --space {space} ({n} frames) | {t:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
