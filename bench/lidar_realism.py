"""How much like real LiDAR depth is the simulated one? Road normals of both, side by side.

Real depth has no ground-truth normals, so the comparison uses the
road-plane deviation (:func:`sneroadseg.normals.metrics.road_plane_deviation`,
as ``bench/real_normals.py`` does): the mean angle between the SNE+ normals on
ground-truth road pixels nearer than 40 m and the least-squares plane of
those pixels' points. It is measured twice: on the normals at the depth's
own size, and on the normals the network sees (area-averaged to the input
size by :func:`sneroadseg.workflows.data.resize_normals`, scored on the same
pixels), since high-frequency noise averages out there and low-frequency
errors do not.

Rows: the three real frames with depth (uu_000000 / uu_000001 from KITTI's
``depth_u16``, um_000000 from its Velodyne scan densified as ``sneroadseg
depth`` does), and for each ``--range-noise`` the synthetic scenes whose depth
is their simulated scan densified the same way (``SceneConfig(depth_noise=
"lidar", lidar_range_noise=...)``). The synthetic roads are planar, the real
ones have camber, so at equal noise the real rows sit a little higher.

    PYTHONPATH=python .venv/bin/python bench/lidar_realism.py [--scenes 8] [--range-noise 0.02,0.01,0.005]
        [--size 621x188] [--input 320x96] [--kitti ../shared/data/kitti_road]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sneroadseg.normals.metrics import road_plane_deviation
from sneroadseg.workflows.data import RoadDataset, resize_normals

REPO = Path(__file__).resolve().parents[1]


def deviations(ds: RoadDataset, size: tuple[int, int]) -> list[tuple[str, float, float]]:
    """(name, deviation at the native size, deviation of the input-size normals) per frame."""
    rows = []
    for i in range(len(ds)):
        nat = ds.load_native(i)
        road = nat.road & (nat.depth > 0)
        native = road_plane_deviation(nat.normals, nat.depth, nat.K, road)
        small = resize_normals(torch.tensor(nat.normals).permute(2, 0, 1).contiguous(), *size)
        up = F.interpolate(small[None], size=nat.depth.shape, mode="nearest")[0].permute(1, 2, 0).numpy()
        seen = road_plane_deviation(up, nat.depth, nat.K, road & (np.linalg.norm(up, axis=2) > 0.5))
        rows.append((ds.names[i], native, seen))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti_road")
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--range-noise", default="0.02,0.01,0.005")
    p.add_argument("--size", default="621x188", help="synthetic scene WxH (default 621x188, as bench/real_roads.py)")
    p.add_argument("--input", default="320x96", help="network input WxH (default 320x96)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from sneroadseg.synth import SceneConfig, write_dataset

    size = tuple(int(t) for t in args.size.lower().split("x"))
    inp = tuple(int(t) for t in args.input.lower().split("x"))
    noises = [float(t) for t in args.range_noise.split(",") if t]
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        from sneroadseg.workflows.real import rgbd_test_root

        real = RoadDataset(rgbd_test_root(args.kitti, Path(tmp) / "real"), size=inp, cache_dir=cache)
        real_rows = deviations(real, inp)

        synth_rows = {}
        for noise in noises:
            out = Path(tmp) / f"synth_{noise:g}"
            write_dataset(out, args.scenes, args.seed, SceneConfig(size=size, depth_noise="lidar",
                                                                    lidar_range_noise=noise), progress=False)
            synth_rows[noise] = deviations(RoadDataset(out, size=inp, cache_dir=cache), inp)

    print(f"\nSNE+ road-plane deviation (mean degrees) at the depth's size and at the {inp[0]} x {inp[1]} "
          f"input; synthetic: {args.scenes} scenes at {size[0]} x {size[1]}, seed {args.seed}\n")
    print("| depth | frames | native | input | input / native |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, a, b in real_rows:
        print(f"| real, {name} | 1 | {a:.2f} | {b:.2f} | {b / a:.2f} |")
    for noise, rows in synth_rows.items():
        a = float(np.mean([r[1] for r in rows]))
        b = float(np.mean([r[2] for r in rows]))
        lo, hi = min(r[1] for r in rows), max(r[1] for r in rows)
        print(f"| simulated scan, range noise {100 * noise:g} cm | {len(rows)} | {a:.2f} ({lo:.2f}-{hi:.2f}) "
              f"| {b:.2f} | {b / a:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
