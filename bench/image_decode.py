"""PNG decoding of ``evaluate``'s frames: Pillow vs OpenCV, Python threads vs C++ threads, side by side.

Each frame of ``sneroadseg evaluate`` decodes two PNGs (the KITTI colour
ground truth and an 8-bit prediction) and runs one fused C++ counting pass
(``kitti_gt_counts``, BEV). On the 127 real training frames of
``../shared/data/kitti_road`` (predictions: each ground truth's road box-blurred
by 15 px, 8-bit), in one run:

* "Pillow": the readers as they were before the switch to OpenCV
  (``Image.open`` + ``load``, after the PNG completeness pass that inflates
  the image data once more);
* "sneroadseg.io": the readers of this package (``cv2.imdecode`` of the
  checked bytes: header, chunk CRCs);
* "bare cv2.imread": ``cv2.imread(path, IMREAD_UNCHANGED)`` with no checks;
* "C++ Debian OpenCV": ``cv::imread`` of the same files in C++ worker threads
  (``std::thread``, no Python), a small program compiled here against the
  system's ``libopencv-dev`` (``pkg-config opencv4``); skipped without it.
  This is the most a C++ decoding inside the worker threads could reach:
  decoding only, no checks, no GIL at all.

Decoding alone (both files) and a whole ``evaluate`` frame (decode +
counts), on one thread and in a pool of 2 Python threads (``evaluate``'s
pool); the best of ``--repeats`` runs (the least disturbed on a shared machine).

    PYTHONPATH=python .venv/bin/python bench/image_decode.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter

REPO = Path(__file__).resolve().parents[1]

import cv2  # noqa: E402

from sneroadseg import _core  # noqa: E402
from sneroadseg.calib import Calibration  # noqa: E402
from sneroadseg.io import check_png, read_gray8, read_rgb  # noqa: E402
from sneroadseg.kitti import KittiRoad, decode_gt, write_confidence  # noqa: E402

CPP = r"""
#include <opencv2/imgcodecs.hpp>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <string>
#include <thread>
#include <vector>
int main(int argc, char** argv) {
    std::ifstream list(argv[1]);
    int threads = std::stoi(argv[2]), repeats = std::stoi(argv[3]);
    std::vector<std::string> files;
    for (std::string s; std::getline(list, s);) files.push_back(s);
    for (int r = 0; r < repeats; ++r) {
        std::atomic<size_t> next{0};
        std::atomic<long> pixels{0};
        auto t0 = std::chrono::steady_clock::now();
        std::clock_t c0 = std::clock();
        std::vector<std::thread> pool;
        for (int t = 0; t < threads; ++t)
            pool.emplace_back([&] {
                for (size_t i; (i = next.fetch_add(1)) < files.size();) {
                    cv::Mat m = cv::imread(files[i], cv::IMREAD_UNCHANGED);
                    if (m.empty()) { std::fprintf(stderr, "cannot read %s\n", files[i].c_str()); std::abort(); }
                    pixels += m.total();
                }
            });
        for (auto& th : pool) th.join();
        double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        double c = double(std::clock() - c0) / CLOCKS_PER_SEC;
        std::printf("%.6f %.6f %ld\n", s, c, pixels.load());
    }
}
"""


def pillow_rgb(path):
    from PIL import Image

    check_png(path)
    with Image.open(path) as img:
        img.load()
        return np.asarray(img.convert("RGB") if img.mode != "RGB" else img)


def pillow_gray8(path):
    from PIL import Image

    check_png(path)
    with Image.open(path) as img:
        img.load()
        return np.asarray(img.convert("L") if img.mode != "L" else img)


def bare_rgb(path):
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)


def bare_gray8(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


READERS = {"Pillow": (pillow_rgb, pillow_gray8), "sneroadseg.io": (read_rgb, read_gray8),
           "bare cv2.imread": (bare_rgb, bare_gray8)}


def run(items, readers, workers, count):
    rgb_reader, grey_reader = readers

    def one(item):
        gt, pred, tr33 = item
        rgb, conf = rgb_reader(gt), grey_reader(pred)
        if count:
            return _core.kitti_gt_counts(conf, rgb, tr33=tr33, num_threads=1)[:4]
        return rgb.shape

    if workers == 1:
        return [one(i) for i in items]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, items))


def timed(fn, repeats):
    """Best of ``repeats`` wall times (the least disturbed run on a shared machine) and CPU times."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(times), min(cpu)


def cpp_times(files, tmp, repeats):
    """{threads: seconds} of the C++ decoder, or None without a compiler / libopencv-dev."""
    if shutil.which("pkg-config") is None or shutil.which("g++") is None:
        return None
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", "opencv4"], capture_output=True, text=True)
    if flags.returncode != 0:
        return None
    src, exe, lst = tmp / "decode.cpp", tmp / "decode", tmp / "files.txt"
    src.write_text(CPP)
    libs = [f for f in flags.stdout.split() if not f.startswith("-lopencv") or f in
            ("-lopencv_imgcodecs", "-lopencv_core", "-lopencv_imgproc")]
    subprocess.run(["g++", "-O2", "-std=c++17", str(src), "-o", str(exe), *libs, "-pthread"], check=True)
    lst.write_text("\n".join(str(f) for f in files) + "\n")
    out = {}
    for threads in (1, 2):
        res = subprocess.run([str(exe), str(lst), str(threads), str(repeats)], capture_output=True, text=True,
                             check=True)
        lines = [ln.split() for ln in res.stdout.splitlines()]
        out[threads] = (min(float(ln[0]) for ln in lines), min(float(ln[1]) for ln in lines))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default=str(REPO.parent / "shared/data/kitti_road"))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="decode_bench_"))
    try:
        frames = [f for f in KittiRoad(args.kitti).frames if f.gt is not None]
        items = []
        for f in frames:
            road, valid = decode_gt(read_rgb(f.gt))
            path = tmp / f"{f.gt_name}.png"
            write_confidence(path, np.clip(uniform_filter((road & valid).astype(np.float32), 15), 0, 1))
            items.append((f.gt, path, Calibration.from_file(f.calib).road_to_image))
        n = len(items)
        ref = run(items, READERS["Pillow"], 1, True)
        rows = []
        for name, readers in READERS.items():
            got = run(items, readers, 2, True)                    # same counts, so the same metrics
            assert all(np.array_equal(a, b) for x, y in zip(got, ref) for a, b in zip(x, y)), name
            row = [name]
            for count in (False, True):
                for workers in (1, 2):
                    wall, cpu_s = timed(lambda: run(items, readers, workers, count), args.repeats)
                    row.append(1e3 * wall / n)
                    if workers == 1 and not count:
                        row.append(1e3 * cpu_s / n)
            rows.append(row)
        cpp = cpp_times([p for gt, pred, _ in items for p in (gt, pred)], tmp, args.repeats)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    print(f"PNG decoding of evaluate's {n} frames (2 PNGs each), {os.cpu_count()} CPU(s) ({cpu}), "
          f"OpenCV {cv2.__version__}, load average {os.getloadavg()[0]:.1f} at the end; ms per frame, "
          f"best of {args.repeats}")
    print()
    print("| reader | decode, 1 thread | CPU ms, 1 thread | decode, 2 threads | evaluate frame, 1 thread | "
          "evaluate frame, 2 threads | vs Pillow (evaluate, 2 threads) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    base = rows[0][5]
    for name, d1, c1, d2, e1, e2 in rows:
        print(f"| {name} | {d1:.2f} | {c1:.2f} | {d2:.2f} | {e1:.2f} | {e2:.2f} | {base / e2:.2f}x |")
    if cpp is None:
        print("| C++ Debian OpenCV | (no libopencv-dev / pkg-config here) | | | | | |")
    else:
        print(f"| C++ Debian OpenCV (decode only, std::thread) | {1e3 * cpp[1][0] / n:.2f} | "
              f"{1e3 * cpp[1][1] / n:.2f} | {1e3 * cpp[2][0] / n:.2f} | | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
