"""C++ kernels and training steps at 1 thread and at the default, quiet and with a busy core.

    PYTHONPATH=python .venv/bin/python bench/threads_under_load.py
        [--part kernels|python-threads|training|all]
        [--reps 15] [--steps 5] [--levels 4]

Kernels: every C++ kernel on the real KITTI frame um_000000 (1242 x 375:
its depth_u16 for the normal estimators, its ground truth and a confidence
map for the KITTI kernels, its LiDAR scan projected into the image for the
densifier), each at num_threads=1 and at the default (num_threads=0), the two
calls interleaved so that load hits both alike, in three settings: no load
added; a ``while True: pass`` process pinned to one core
(``os.sched_setaffinity``); and inside a torch ``DataLoader`` with 2 worker
processes, each worker timing its own calls while the other runs at the same
time. Prints the median ms of each and the median ratio default / 1 thread
of consecutive pairs of calls.

Python threads: two Python threads each calling ``sne_plus(num_threads=1)``
on um_000000's depth at the same time, against the same two calls one after
the other, interleaved. The C++ layer releases the GIL, so on two free cores
the pair finishes in about the time of one call; the tests assert the release
itself (the calls overlap in time), this part the wall-clock gain it buys.

Training:
One step = forward, deep-supervision loss, backward and an SGD update of a
ResNet-18 RoadSeg+ at the demo's 256 x 64, batch 2. "busy" starts one
``python -c 'while True: pass'`` process for the measurement (and stops it
after). "auto" is :func:`sneroadseg.workflows.threads.auto_threads`, sampled just before
the steps, as training does before every epoch. Prints the median step time
of each case and its ratio to 1 thread under the same load.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sneroadseg.model import RoadSegPlus
from sneroadseg.workflows.threads import auto_threads, free_cores
from sneroadseg.workflows.train import deep_supervision_loss


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def step_times(levels: int, threads: int, steps: int) -> list[float]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=levels).train()
    opt = torch.optim.SGD(model.parameters(), lr=0.02, momentum=0.9)
    w, h = 256, 64
    rgb, nrm = torch.rand(2, 3, h, w), torch.rand(2, 3, h, w) * 2 - 1
    label = (torch.rand(2, h, w) > 0.5).long()
    valid = torch.ones(2, h, w, dtype=torch.bool)
    out = []
    for i in range(steps + 1):  # the first is a warm-up
        t0 = time.perf_counter()
        total, _ = deep_supervision_loss(model(rgb, nrm), label, valid, [1.0] * levels)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if i:
            out.append(time.perf_counter() - t0)
    return out


DATA = Path(os.environ.get("SNEROADSEG_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data"


def frame_depth() -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """um_000000's depth_u16 map in metres and its intrinsics (fx, fy, cx, cy)."""
    from sneroadseg.calib import intrinsics_from_calib
    from sneroadseg.io import read_depth_u16

    test = DATA / "kitti_road" / "testing"
    return (read_depth_u16(test / "depth_u16" / "um_000000.png"),
            intrinsics_from_calib(test / "calib" / "um_000000.txt"))


def kernel_cases() -> dict:
    """name -> fn(num_threads): every C++ kernel on one KITTI frame."""
    from sneroadseg import _core
    from sneroadseg.calib import Calibration
    from sneroadseg.depth import MARGIN, densify
    from sneroadseg.depth.velodyne import project_file
    from sneroadseg.io import read_rgb

    train = DATA / "kitti_road" / "training"
    z, K = frame_depth()
    rgb = read_rgb(train / "gt_image_2" / "um_road_000000.png")
    h, w = rgb.shape[:2]
    calib = Calibration.from_file(train / "calib" / "um_000000.txt")
    tr33 = calib.road_to_image
    lookup = _core.kitti_bev_lookup(tr33, w, h, 1)
    road = (rgb[..., 2] > 0).astype(np.uint8)
    valid = (rgb[..., 0] > 0).astype(np.uint8)
    conf = np.clip(road * 0.8 + 0.1 * np.random.default_rng(0).random(road.shape), 0, 1).astype(np.float32)
    conf8 = (conf * 255).astype(np.uint8)
    proj = project_file(train / "velodyne" / "um_000000.bin", train / "calib" / "um_000000.txt", (h, w),
                        margin=MARGIN)

    def normals(method, radius=1):
        return lambda t: _core.estimate_normals(z, K, method, "central", radius, t)

    return {
        "sne_plus": normals("sne_plus"),
        "sne": normals("sne"),
        "three_f2n_mean": normals("three_f2n_mean"),
        "three_f2n_median": normals("three_f2n_median"),
        "plane_pca": normals("plane_pca"),
        "inverse_depth_fit r=1": normals("inverse_depth_fit", 1),
        "inverse_depth_fit r=10": normals("inverse_depth_fit", 10),
        "kitti_bev_lookup": lambda t: _core.kitti_bev_lookup(tr33, w, h, t),
        "kitti_bev_gather (rgb)": lambda t: _core.kitti_bev_gather(rgb, lookup, t),
        "kitti_decode_gt": lambda t: _core.kitti_decode_gt(rgb, t),
        "kitti_frame_counts (float)": lambda t: _core.kitti_frame_counts(conf, road, valid, t),
        "kitti_gt_counts perspective": lambda t: _core.kitti_gt_counts(conf8, rgb, num_threads=t),
        "kitti_gt_counts bev (tr33)": lambda t: _core.kitti_gt_counts(conf8, rgb, tr33=tr33, num_threads=t),
        "densify linear": lambda t: densify(proj.u, proj.v, proj.z, (h, w), num_threads=t),
    }


def paired_ms(fn, reps: int) -> tuple[float, float, float, int]:
    """Median ms of fn(1) and fn(0), interleaved (after one warm-up call of each);
    short kernels get more calls (up to 40 x reps, about 1.5 s each): other jobs
    on a shared machine make single calls vary far more than 5 %."""
    one, dflt = [], []
    fn(1), fn(0)
    t0 = time.perf_counter()
    fn(1)
    first_ms = (time.perf_counter() - t0) * 1e3
    reps = max(reps, min(40 * reps, int(1500 / max(first_ms, 1e-3))))
    for _ in range(reps):
        for t, out in ((1, one), (0, dflt)):
            t0 = time.perf_counter()
            fn(t)
            out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(one), statistics.median(dflt), paired_ratio(one, dflt), reps


def paired_ratio(one: list[float], dflt: list[float]) -> float:
    """Median of default / 1 thread over calls made one after the other. Other
    jobs on the machine make single calls slow at random (the distribution has
    two humps); where both columns share it, this is 1 while a ratio of the two
    medians can land anywhere between the humps."""
    return statistics.median(b / a for a, b in zip(one, dflt))


class _KernelCalls(torch.utils.data.Dataset):
    """Item i: run one kernel at num_threads in the worker, return the ms it took."""

    def __init__(self, reps: dict[str, int]) -> None:
        # Two workers take items in turn: each gets 1, 0, 1, 0, ... of every kernel,
        # the first of each a warm-up.
        self.items = [(n, t, k) for n, r in reps.items() for k in range(r + 1) for t in (1, 1, 0, 0)]
        self.cases = None

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        if self.cases is None:
            self.cases = kernel_cases()
        name, t, k = self.items[i]
        t0 = time.perf_counter()
        self.cases[name](t)
        return name, t, (time.perf_counter() - t0) * 1e3, k, torch.utils.data.get_worker_info().id


def dataloader_ms(reps: dict[str, int]) -> dict[str, tuple[float, float, float]]:
    """Median ms per kernel at 1 thread and the default inside 2 DataLoader workers
    running at the same time (the first call of each kernel and count per worker
    is a warm-up and dropped)."""
    ds = _KernelCalls(reps)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2, shuffle=False)
    times: dict[tuple[str, int], list[float]] = {}
    pairs: dict[tuple[str, int, int], dict[int, float]] = {}
    for name, t, ms, k, worker in loader:
        if int(k) == 0:
            continue  # warm-up
        times.setdefault((name, int(t)), []).append(float(ms))
        pairs.setdefault((name, int(k), int(worker)), {})[int(t)] = float(ms)
    out = {}
    for n in reps:
        p = [(v[1], v[0]) for (m, _, _), v in pairs.items() if m == n and len(v) == 2]
        out[n] = (statistics.median(times[(n, 1)]), statistics.median(times[(n, 0)]),
                  paired_ratio([a for a, _ in p], [b for _, b in p]))
    return out


def busy_core() -> subprocess.Popen:
    """A busy-loop process pinned to the last usable core."""
    core = max(os.sched_getaffinity(0))
    return subprocess.Popen([sys.executable, "-c",
                             f"import os; os.sched_setaffinity(0, {{{core}}})\nwhile True: pass"])


def bench_kernels(reps: int) -> None:
    from sneroadseg import _core

    cases = kernel_cases()
    print(f"# kernels: default = {_core.max_threads()} threads; median ms of {reps} or more interleaved "
          f"calls each; load average {os.getloadavg()[0]:.2f} at start")
    quiet = {n: paired_ms(fn, reps) for n, fn in cases.items()}
    busy = busy_core()
    try:
        time.sleep(1.0)
        loaded = {n: paired_ms(fn, reps) for n, fn in cases.items()}
    finally:
        busy.kill()
        busy.wait()
    loader = dataloader_ms({n: max(reps, q[-1] // 2) for n, q in quiet.items()})
    print("| kernel | quiet 1T | quiet default | ratio | busy core 1T | busy core default | ratio "
          "| DataLoader 1T | DataLoader default | ratio |")
    print("| --- |" + " ---: |" * 9)
    worst = 0.0
    for n in cases:
        cols = []
        for res in (quiet, loaded, loader):
            a, b, r = res[n][:3]
            worst = max(worst, r)
            cols.append(f"{a:.2f} | {b:.2f} | {r:.2f}")
        print(f"| {n} | " + " | ".join(cols) + " |", flush=True)
    print(f"# ratio: the median of default / 1 thread over consecutive pairs of calls; worst {worst:.2f}")


def bench_python_threads(reps: int) -> None:
    import threading

    from sneroadseg import sne_plus

    z, K = frame_depth()
    expected = sne_plus(z, K, num_threads=1)
    results: list[np.ndarray] = []
    differs = 0

    def call() -> None:
        results.append(sne_plus(z, K, num_threads=1))

    seq, con = [], []
    for _ in range(reps):
        t = time.perf_counter()
        call()
        call()
        seq.append(time.perf_counter() - t)
        workers = [threading.Thread(target=call) for _ in range(2)]
        t = time.perf_counter()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        con.append(time.perf_counter() - t)
        differs += sum(not np.array_equal(r, expected) for r in results)  # outside the timed spans
        results.clear()
    assert differs == 0, f"{differs} threaded calls differ from the serial one"
    s, c = statistics.median(seq) * 1e3, statistics.median(con) * 1e3
    print(f"# python threads: two sne_plus(num_threads=1) calls on um_000000, median ms of {reps} "
          f"interleaved repeats; load average {os.getloadavg()[0]:.2f} at start")
    print("| one after the other | two Python threads at once | ratio |")
    print("| ---: | ---: | ---: |")
    print(f"| {s:.2f} | {c:.2f} | {c / s:.2f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5, help="timed steps per case (after one warm-up)")
    ap.add_argument("--levels", type=int, default=4, help="network levels (the demo trains 4)")
    ap.add_argument("--part", choices=("kernels", "python-threads", "training", "all"), default="all")
    ap.add_argument("--reps", type=int, default=15, help="timed calls per kernel and thread count")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {cpu_name()}")
    if args.part in ("kernels", "all"):
        bench_kernels(args.reps)
    if args.part in ("python-threads", "all"):
        bench_python_threads(args.reps)
    if args.part in ("kernels", "python-threads"):
        return
    print(f"cores usable: {len(os.sched_getaffinity(0))}, load average {os.getloadavg()[0]:.2f} at start")
    print("| load | free cores | threads | median step (s) | x 1 thread |")
    print("| --- | --- | --- | --- | --- |")
    for load in ("none added", "1 busy process"):
        busy = None
        if load != "none added":
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(1.0)
        try:
            free = free_cores()
            auto = auto_threads()
            base = None
            for label, n in (("1", 1), ("2", 2), (f"auto ({auto})", auto)):
                t = statistics.median(step_times(args.levels, n, args.steps))
                base = base or t
                print(f"| {load} | {free:.2f} | {label} | {t:.3f} | {t / base:.2f} |", flush=True)
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()


if __name__ == "__main__":
    main()
