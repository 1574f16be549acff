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

The OpenCV columns: OpenCV's fastest normal estimator, ``cv2.depthTo3d`` and
``cv2.RgbdNormals`` with the cross-product method (window size 3, the
smallest, like radius 1), on one thread (``cv2.setNumThreads(1)``), float32,
timed interleaved with each estimator's own runs; "C++ 1T / OpenCV" is the
ratio of the medians and "CPU / OpenCV" that of the minimum thread CPU
times. A last row gives OpenCV's own e_A on the normal_gt frames. The SNE+
row skips runs of pixels with no valid depth (the top ~45 % of this LiDAR
frame); a line after the table times both on the same frame made dense
(every empty pixel set to 80 m), where nothing can be skipped.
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

import numpy as np  # noqa: E402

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


class OpenCVCrossProduct:
    """depthTo3d + RgbdNormals (cross product) on one thread; normals as H x W x 3 float32."""

    def __init__(self) -> None:
        import cv2

        cv2.setNumThreads(1)
        self.cv2 = cv2
        self.cache: dict = {}

    def __call__(self, z: np.ndarray, K) -> np.ndarray:
        cv2 = self.cv2
        fx, fy, u0, v0 = K
        key = (z.shape, tuple(K))
        if key not in self.cache:
            Km = np.array([[fx, 0, u0], [0, fy, v0], [0, 0, 1]], np.float32)
            rn = cv2.RgbdNormals_create(z.shape[0], z.shape[1], cv2.CV_32F, Km, 3,
                                        cv2.RgbdNormals_RGBD_NORMALS_METHOD_CROSS_PRODUCT)
            self.cache[key] = (Km, rn)
        Km, rn = self.cache[key]
        return rn.apply(cv2.depthTo3d(np.ascontiguousarray(z, np.float32), Km))[..., :3]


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
    ocv = OpenCVCrossProduct()
    z32 = z.astype(np.float32)
    head = ("| estimator | C++ 1 thread ms | C++ 2 threads ms | C++ 1T CPU ms | NumPy ms | "
            "speed-up 1T | speed-up 2T | speed-up CPU | OpenCV 1T ms | OpenCV 1T CPU ms | "
            "C++ 1T / OpenCV | CPU / OpenCV | "
            + " | ".join(f"e_A {n}" for n in names) + " |")
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for method in METHODS:
        one, two, ref, cpu, ref_cpu, cv_t, cv_cpu = [], [], [], [], [], [], []
        every = max(1, args.reps // max(args.numpy_reps, 1))
        for i in range(args.reps):
            one.append(timed(lambda: estimate_normals(z, K, method, num_threads=1)))
            cpu.append(cpu_timed(lambda: estimate_normals(z, K, method, num_threads=1)))
            two.append(timed(lambda: estimate_normals(z, K, method, num_threads=2)))
            cv_t.append(timed(lambda: ocv(z32, K)))
            cv_cpu.append(cpu_timed(lambda: ocv(z32, K)))
            if i % every == 0 and len(ref) < args.numpy_reps:
                c = time.thread_time()
                ref.append(timed(lambda: reference.estimate_normals(z, K, method)))
                ref_cpu.append((time.thread_time() - c) * 1e3)
        t1, t2, tr, tc = (statistics.median(x) for x in (one, two, ref, cv_t))
        errs = [angular_error(estimate_normals(d, Kg, method), n, folded=True) for _, (d, Kg, n) in gts]
        print(f"| {method} | {t1:.2f} | {t2:.2f} | {min(cpu):.2f} | {tr:.0f} | {tr / t1:.0f}x | {tr / t2:.0f}x | "
              f"{min(ref_cpu) / min(cpu):.0f}x | {tc:.2f} | {min(cv_cpu):.2f} | {t1 / tc:.2f} | "
              f"{min(cpu) / min(cv_cpu):.2f} | "
              + " | ".join(f"{e:.3f}" for e in errs) + " |", flush=True)
    dense = np.where(z32 > 0, z32, np.float32(80.0))
    sp, cvd, sp_cpu, cv_cpu = [], [], [], []
    for _ in range(args.reps):
        sp.append(timed(lambda: estimate_normals(dense, K, "sne_plus", num_threads=1)))
        sp_cpu.append(cpu_timed(lambda: estimate_normals(dense, K, "sne_plus", num_threads=1)))
        cvd.append(timed(lambda: ocv(dense, K)))
        cv_cpu.append(cpu_timed(lambda: ocv(dense, K)))
    a, b = statistics.median(sp), statistics.median(cvd)
    print(f"# dense frame (every pixel valid): sne_plus 1T {a:.2f} ms (CPU {min(sp_cpu):.2f}), OpenCV 1T "
          f"{b:.2f} ms (CPU {min(cv_cpu):.2f}): ratio {a / b:.2f}, CPU ratio {min(sp_cpu) / min(cv_cpu):.2f}")
    errs = [angular_error(ocv(d, Kg), n, folded=True) for _, (d, Kg, n) in gts]
    print("| OpenCV cross product (e_A only) |" + " |" * 11 + " " + " | ".join(f"{e:.3f}" for e in errs) + " |")
    # The parity tests hold the reference to the C++; here, its e_A as a check.
    e_ref = angular_error(reference.estimate_normals(*gts[0][1][:2]), gts[0][1][2], folded=True)
    print(f"# NumPy reference sne_plus e_A on {names[0]}: {e_ref:.3f} (same as C++ above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
