"""Rendering speed of ``sneroadseg.synth`` on one core, against the 0.5 s target for 1242 x 375.

Renders the same scenes twice, side by side in one run: with the ray culling
of :mod:`sneroadseg.synth.raycast` (what users get) and with culling turned off
(every object tested against every ray), and prints per frame the median wall
and CPU time of both, the ratios, and the split of the culled render into its
stages (camera rays, shadow rays, textures + shading). BLAS/OpenMP are pinned
to one thread before NumPy loads.

    PYTHONPATH=python .venv/bin/python bench/synth_speed.py [--scenes 8] [--size 1242x375]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

from sneroadseg.synth import (  # noqa: E402
    SceneConfig,
    pixel_rays,
    raycast,  # noqa: E402
    render,
    sample_scene,
)

TARGET_S = 0.5


def timed(fn, *args):
    w, c = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--size", default="1242x375")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    config = SceneConfig(size=(w, h))
    scenes = [sample_scene(i, config) for i in range(args.scenes)]
    render(scenes[0])  # warm-up (imports, caches)

    culled = {"wall": [], "cpu": [], "camera": [], "shadow": [], "shade": []}
    brute = {"wall": [], "cpu": []}
    touching = raycast.RayBlocks.touching
    for scene in scenes:
        frame, wall, cpu = timed(render, scene)
        culled["wall"].append(wall)
        culled["cpu"].append(cpu)
        # Stages of the same render, timed on their own.
        d = pixel_rays(scene.K, (w, h))
        hits, _, t_cam = timed(scene.cast, np.zeros(3), d)
        lit = np.nonzero(hits.hit & (hits.normal @ (scene.light.sun @ scene.R) > 0))[0]
        _, _, t_sh = timed(scene.occluded, hits.point[lit] + 1e-4 * hits.normal[lit], scene.light.sun @ scene.R)
        culled["camera"].append(t_cam)
        culled["shadow"].append(t_sh)
        culled["shade"].append(max(cpu - t_cam - t_sh, 0.0))
        raycast.RayBlocks.touching = lambda self, spheres: np.ones((len(spheres), len(self.axis)), bool)
        try:
            slow, wall_b, cpu_b = timed(render, scene)
        finally:
            raycast.RayBlocks.touching = touching
        assert np.array_equal(slow.rgb, frame.rgb) and np.array_equal(slow.depth, frame.depth)
        brute["wall"].append(wall_b)
        brute["cpu"].append(cpu_b)

    med = {k: statistics.median(v) for k, v in culled.items()}
    medb = {k: statistics.median(v) for k, v in brute.items()}
    nprim = statistics.median(len(s.primitives) for s in scenes)
    print(f"## {args.scenes} scenes at {w}x{h}, one thread, median per frame (primitives per scene: {nprim:.0f})\n")
    print("| render | wall s | CPU s | wall / 0.5 s | CPU / 0.5 s |")
    print("| --- | --- | --- | --- | --- |")
    for name, m in (("culled (default)", med), ("no culling", medb)):
        print(f"| {name} | {m['wall']:.3f} | {m['cpu']:.3f} | {m['wall'] / TARGET_S:.2f} | {m['cpu'] / TARGET_S:.2f} |")
    print(f"\nculling speed-up: {medb['wall'] / med['wall']:.2f}x (identical images and depth)")
    print(f"CPU time by stage of the culled render: camera rays {med['camera']:.3f} s, "
          f"shadow rays {med['shadow']:.3f} s, textures + shading + the rest {med['shade']:.3f} s")
    print(f"(machine load while measuring: {os.getloadavg()[0]:.1f}; wall >> CPU means other processes ran)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
