"""Dense depth from simulated 64-beam scans: accuracy and speed, C++ vs SciPy, side by side.

For each synthetic scene (1242 x 375, KITTI intrinsics) a full 360-degree
HDL-64E-like sweep is simulated (sneroadseg.synth.lidar defaults: 2 cm range
noise, 3 % dropout), projected into camera 2 (points up to 16 px outside the
image included) and densified by

* C++ linear (default: top clip on), C++ linear without the top clip (griddata's coverage),
* C++ nearest,
* SciPy griddata linear, SciPy griddata nearest (kept inside the hull, as the kernel).

Accuracy against the exact depth, over the pixels each method covers that
have exact depth: coverage, mean absolute error, mean relative error; also
MAE over the pixels every method covers. e_A: SNE+ on each densified map
against the exact normals (road pixels, and all covered pixels). Time per
frame: medians over --repeats, measured interleaved in one run, wall clock
and process CPU time (the CPU-time ratio of the 1-thread runs is the one a
busy machine does not distort). BLAS/OpenMP pools of NumPy/SciPy are pinned
to one thread (set OPENBLAS_NUM_THREADS to override): on a shared machine
their spinning threads cost SciPy more than the maths.

    PYTHONPATH=python .venv/bin/python bench/depth_from_lidar.py [--scenes 4] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from sneroadseg import _core  # noqa: E402
from sneroadseg.depth import MARGIN, densify, project_points  # noqa: E402
from sneroadseg.depth.reference import griddata_reference  # noqa: E402
from sneroadseg.normals import angular_error, sne_plus  # noqa: E402
from sneroadseg.synth import SceneConfig, render, sample_scene  # noqa: E402
from sneroadseg.synth.lidar import simulate_scan  # noqa: E402


def methods(threads: int):
    """name -> f(u, v, z, shape) -> depth."""
    return {
        "C++ linear": lambda u, v, z, s: densify(u, v, z, s, "linear", margin=MARGIN, num_threads=threads),
        "C++ linear, no top clip": lambda u, v, z, s: densify(u, v, z, s, "linear", top_window=None,
                                                              margin=MARGIN, num_threads=threads),
        "C++ nearest": lambda u, v, z, s: densify(u, v, z, s, "nearest", margin=MARGIN, num_threads=threads),
        "SciPy griddata linear": lambda u, v, z, s: griddata_reference(u, v, z, s, "linear", margin=MARGIN),
        "SciPy griddata nearest": lambda u, v, z, s: griddata_reference(u, v, z, s, "nearest", margin=MARGIN),
    }


def timed(fn, repeats):
    """(result, median wall seconds, median process CPU seconds)."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return out, statistics.median(wall), statistics.median(cpu)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--threads", type=int, default=0, help="threads of the C++ kernels (0 = all)")
    args = ap.parse_args()

    fns = methods(args.threads)
    one_thread = {"C++ linear": methods(1)["C++ linear"], "C++ nearest": methods(1)["C++ nearest"]}
    acc = {name: {"cov": [], "mae": [], "rel": [], "mae_common": [], "ea_road": [], "ea_all": []} for name in fns}
    names = list(fns) + [f"{n} (1 thread)" for n in one_thread]
    times = {name: [] for name in names}
    cpus = {name: [] for name in names}
    npts, ea_exact = [], []
    for k in range(args.scenes):
        scene = sample_scene(args.seed + k, SceneConfig())
        frame = render(scene)
        pts, tr = simulate_scan(scene, np.random.default_rng(args.seed + k))
        shape = frame.depth.shape
        p = project_points(pts, dict(frame.calib, Tr_velo_to_cam=tr), shape, margin=MARGIN)
        inside = (p.u >= -0.5) & (p.u < shape[1] - 0.5) & (p.v >= -0.5) & (p.v < shape[0] - 0.5)
        npts.append(int(inside.sum()))
        exact = frame.depth
        maps = {}
        for name, fn in fns.items():
            maps[name], t, c = timed(lambda fn=fn: fn(p.u, p.v, p.z, shape), args.repeats)
            times[name].append(t)
            cpus[name].append(c)
        for name, fn in one_thread.items():
            _, t, c = timed(lambda fn=fn: fn(p.u, p.v, p.z, shape), args.repeats)
            times[f"{name} (1 thread)"].append(t)
            cpus[f"{name} (1 thread)"].append(c)
        # After the timings, so that the normals do not share the timed loop.
        ea_exact.append(angular_error(sne_plus(exact, frame.K), frame.normals, mask=frame.freespace))
        common = exact > 0
        for d in maps.values():
            common &= d > 0
        for name, d in maps.items():
            m = (d > 0) & (exact > 0)
            err = np.abs(d[m] - exact[m])
            a = acc[name]
            a["cov"].append(m.sum() / max((exact > 0).sum(), 1))
            a["mae"].append(err.mean())
            a["rel"].append(np.mean(err / exact[m]))
            a["mae_common"].append(np.mean(np.abs(d[common] - exact[common])))
            n = sne_plus(d, frame.K)
            a["ea_road"].append(angular_error(n, frame.normals, mask=frame.freespace & (d > 0)))
            a["ea_all"].append(angular_error(n, frame.normals, mask=m))
        print(f"scene {k + 1}/{args.scenes}: {len(pts)} returns, {npts[-1]} in the image", file=sys.stderr)

    print(f"\n{args.scenes} synthetic scenes, 1242 x 375, 64-beam 360-degree sweeps "
          f"({np.mean(npts):.0f} points in the image on average), C++ threads: "
          f"{args.threads or _core.max_threads()}; e_A of SNE+ on the exact depth (road): "
          f"{np.mean(ea_exact):.2f} deg\n")
    print("| method | coverage | MAE (m) | rel. error | MAE, common pixels (m) | e_A road (deg) | e_A all (deg) |")
    print("|---|---|---|---|---|---|---|")
    for name, a in acc.items():
        print(f"| {name} | {np.mean(a['cov']):.3f} | {np.mean(a['mae']):.3f} | {np.mean(a['rel']):.4f} | "
              f"{np.mean(a['mae_common']):.3f} | {np.mean(a['ea_road']):.2f} | {np.mean(a['ea_all']):.2f} |")
    print("\n| method | wall ms per frame | speed-up (wall) | CPU ms per frame | speed-up (CPU) |")
    print("|---|---|---|---|---|")
    for name in names:
        ref = "SciPy griddata nearest" if "nearest" in name else "SciPy griddata linear"
        w, c = np.mean(times[name]), np.mean(cpus[name])
        print(f"| {name} | {1e3 * w:.1f} | {np.mean(times[ref]) / w:.1f}x | {1e3 * c:.1f} | "
              f"{np.mean(cpus[ref]) / c:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
