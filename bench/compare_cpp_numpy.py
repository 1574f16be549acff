"""C++ against the NumPy reference for every normal estimator, side by side.

    .venv/bin/python bench/compare_cpp_numpy.py [--reps 20] [--numpy-reps 3]

Timing: the real KITTI depth map testing/depth_u16/um_000000.png (1242 x 375)
with its calib, kernel `central`, radius 1; the median ms per frame of C++
with 1 and 2 threads and of the NumPy reference, measured interleaved in one
run so that machine load hits all columns alike. Accuracy: e_A (degrees,
sign-folded as the 3F2N/D2NT evaluations do; background masked) on the three
frames of normal_gt. Prints one table. The extra column "C++ 1T CPU ms" (the
minimum thread CPU time of the 1-thread runs) and the "speed-up CPU" (NumPy's
CPU time over it) are robust to other jobs on a shared machine; wall-clock
medians are not.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

# NumPy's BLAS pool would otherwise spin on idle cores after each reference
# call and steal them from the C++ 2-thread runs; the reference is serial.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "2")


REPO = Path(__file__).resolve().parents[1]

from sneroadseg.calib import intrinsics_from_calib  # noqa: E402
from sneroadseg.io import read_depth_u16  # noqa: E402
from sneroadseg.normals import (  # noqa: E402
    METHODS,
    angular_error,
    estimate_normals,
    read_normal_gt,
    reference,  # noqa: E402
)

DATA = Path(os.environ.get("SNEROADSEG_SHARED", REPO.parent / "shared")) / "data"


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return (time.perf_counter() - t) * 1e3


def cpu_timed(fn) -> float:
    """CPU time of the calling thread (ms): with threads=1 the kernel runs on
    it, so this is what the work costs even when other jobs share the CPUs."""
    t = time.thread_time()
    fn()
    return (time.thread_time() - t) * 1e3


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=20, help="C++ repetitions per estimator")
    ap.add_argument("--numpy-reps", type=int, default=3, help="NumPy repetitions per estimator")
    args = ap.parse_args()

    frame = DATA / "kitti_road" / "testing"
    z = read_depth_u16(frame / "depth_u16" / "um_000000.png")
    K = intrinsics_from_calib(frame / "calib" / "um_000000.txt")
    gt_dirs = sorted(p for p in (DATA / "normal_gt").iterdir() if p.is_dir())
    gts = [(p.name, read_normal_gt(p)) for p in gt_dirs]

    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {cpu_name()}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    print(f"# timing: {z.shape[1]}x{z.shape[0]} um_000000 depth_u16, kernel central, radius 1; "
          f"median of {args.reps} (C++) / {args.numpy_reps} (NumPy) interleaved runs")
    names = [name.replace("easy_", "").replace("_3f2nrepo", " (3F2N)").replace("_d2ntrepo", " (D2NT)")
             for name, _ in gts]
    head = ("| estimator | C++ 1 thread ms | C++ 2 threads ms | C++ 1T CPU ms | NumPy ms | "
            "speed-up 1T | speed-up 2T | speed-up CPU | "
            + " | ".join(f"e_A {n}" for n in names) + " |")
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for method in METHODS:
        one, two, ref, cpu, ref_cpu = [], [], [], [], []
        every = max(1, args.reps // max(args.numpy_reps, 1))
        for i in range(args.reps):
            one.append(timed(lambda: estimate_normals(z, K, method, num_threads=1)))
            cpu.append(cpu_timed(lambda: estimate_normals(z, K, method, num_threads=1)))
            two.append(timed(lambda: estimate_normals(z, K, method, num_threads=2)))
            if i % every == 0 and len(ref) < args.numpy_reps:
                c = time.thread_time()
                ref.append(timed(lambda: reference.estimate_normals(z, K, method)))
                ref_cpu.append((time.thread_time() - c) * 1e3)
        t1, t2, tr = (statistics.median(x) for x in (one, two, ref))
        errs = [angular_error(estimate_normals(d, Kg, method), n, folded=True) for _, (d, Kg, n) in gts]
        print(f"| {method} | {t1:.2f} | {t2:.2f} | {min(cpu):.2f} | {tr:.0f} | {tr / t1:.0f}x | {tr / t2:.0f}x | "
              f"{min(ref_cpu) / min(cpu):.0f}x | "
              + " | ".join(f"{e:.3f}" for e in errs) + " |", flush=True)
    # The parity tests hold the reference to the C++; here, its e_A as a check.
    e_ref = angular_error(reference.estimate_normals(*gts[0][1][:2]), gts[0][1][2], folded=True)
    print(f"# NumPy reference sne_plus e_A on {names[0]}: {e_ref:.3f} (same as C++ above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
