"""Surface-normal accuracy, the paper's Table I for this project, and a Fig. 4-style picture.

For every estimator (default kernel ``central``, radius 1, and the
inverse-depth fit also at the radii recommended for sensor depth) this prints
the mean angular error e_A in degrees, directed and sign-folded, on

* a fixed set of synthetic scenes (seeds 0..N-1 of ``sneroadseg.synth``) with
  exact depth (float32), depth rounded to 1 mm (what a ``depth_u16`` file
  keeps), and two levels of independent per-pixel noise with sigma = c z^2,
  c = 1e-4 and 1e-3 (1 cm and 10 cm at 10 m; a 0.54 m stereo rig at
  f = 721 px has c = 2.6e-3 per pixel of disparity noise); the simulated
  64-beam LiDAR scan of the scene (2 cm range noise) densified by the
  project's ``densify`` and rounded to 1 mm, scored on the road (freespace)
  pixels it covers, as real LiDAR depth is made; and, on exact depth, only
  the pixels within 3 px of a depth discontinuity (a relative jump of more
  than 5 % between neighbours): how much an estimator smears across edges;
* the three 3F2N frames in ``../shared/data/normal_gt`` (sign-folded is their
  convention);

with the C++ time per frame beside it. Synthetic pixels count where the
ground truth is valid and closer than 50 m (a LiDAR's useful range; beyond it
stereo-like noise exceeds the depth itself), and the estimate is valid.

    PYTHONPATH=python .venv/bin/python bench/normal_accuracy.py [--scenes 8] [--size 1242x375]
        [--out bench/out/normal_accuracy.png] [--docs-figure docs/img/normal_errors.png]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from sneroadseg.normals import (  # noqa: E402
    METHODS,
    angular_error,
    angular_error_map,
    estimate_normals,
    normals_to_rgb,
    read_normal_gt,
)
from sneroadseg.synth import SceneConfig, apply_depth_noise, render, sample_scene  # noqa: E402

LEVELS = {"exact": None, "1 mm": "mm", "c=1e-4": 1e-4, "c=1e-3": 1e-3, "LiDAR road": "lidar",
          "edges (exact)": "edges"}
#: (method, radius) rows: every estimator at radius 1, the fit at larger radii too.
CONFIGS = [(m, 1) for m in METHODS] + [("inverse_depth_fit", 5), ("inverse_depth_fit", 10)]
INVERSE_DEPTH_FAMILY = ("sne_plus", "sne", "three_f2n_mean", "three_f2n_median")
MAX_Z = 50.0


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def label(config) -> str:
    m, r = config
    return m if r == 1 else f"{m} r={r}"


def lidar_depth(scene, frame, seed: int) -> np.ndarray:
    """The scene's simulated scan, densified like real LiDAR depth, in millimetres."""
    from sneroadseg.depth.densify import MARGIN, densify
    from sneroadseg.depth.velodyne import project_points
    from sneroadseg.synth.lidar import simulate_scan

    pts, tr = simulate_scan(scene, np.random.default_rng(seed))
    shape = frame.depth.shape
    p = project_points(pts, dict(frame.calib, Tr_velo_to_cam=tr), shape, margin=MARGIN)
    d = densify(p.u, p.v, p.z, shape, margin=MARGIN)
    return (np.rint(d.astype(np.float64) * 1000) / 1000).astype(np.float32)


def near_edges(depth: np.ndarray, width: int = 3, jump: float = 0.05) -> np.ndarray:
    """Pixels within ``width`` px of a relative depth jump above ``jump`` between neighbours."""
    z = depth.astype(np.float64)
    ok = z > 0
    edge = np.zeros(z.shape, bool)
    for a, b, sa, sb in ((z[:, 1:], z[:, :-1], np.s_[:, 1:], np.s_[:, :-1]),
                         (z[1:], z[:-1], np.s_[1:], np.s_[:-1])):
        both = (a > 0) & (b > 0)
        big = both & (np.abs(a - b) > jump * np.minimum(a, b))
        edge[sa] |= big
        edge[sb] |= big
    grown = np.zeros_like(edge)
    padded = np.pad(edge, width)
    h, w = z.shape
    for dv in range(-width, width + 1):
        for du in range(-width, width + 1):
            grown |= padded[width + dv:width + dv + h, width + du:width + du + w]
    return grown & ok


def measured(depth: np.ndarray, level, seed: int) -> np.ndarray:
    if level is None or level == "edges":
        return depth
    if level == "mm":
        return (np.rint(depth.astype(np.float64) * 1000) / 1000).astype(np.float32)
    return apply_depth_noise(depth, "stereo", np.random.default_rng(seed), coeff=level)


def timed(depth, K, config, repeats: int) -> tuple[np.ndarray, float]:
    method, radius = config
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        n = estimate_normals(depth, K, method=method, radius=radius)
        times.append(time.perf_counter() - t)
    return n, min(times)


def run_synthetic(args):
    config = SceneConfig(size=args.size)
    sums = {(m, lv): [0.0, 0.0, 0] for m in CONFIGS for lv in LEVELS}
    times = {m: [] for m in CONFIGS}
    figure = None
    from tqdm import tqdm
    for seed in tqdm(range(args.scenes), desc="scenes", disable=not sys.stderr.isatty()):
        scene = sample_scene(seed, config)
        frame = render(scene)
        base = frame.valid & (frame.depth < MAX_Z)
        exact_normals = {}
        for lv, level in LEVELS.items():
            if level == "lidar":
                z = lidar_depth(scene, frame, seed)
                mask = base & frame.freespace & (z > 0)
            else:
                z = measured(frame.depth, level, seed)
                mask = base & near_edges(frame.depth) if level == "edges" else base
            for m in CONFIGS:
                if level == "edges":      # the same depth as "exact": reuse its normals
                    n = exact_normals[m]
                else:
                    n, dt = timed(z, frame.K, m, args.repeats if lv == "exact" else 1)
                if lv == "exact":
                    times[m].append(dt)
                    exact_normals[m] = n
                both = mask & np.any(n != 0, axis=2)
                k = int(both.sum())
                acc = sums[(m, lv)]
                acc[0] += angular_error(n, frame.normals, mask=both) * k
                acc[1] += angular_error(n, frame.normals, mask=both, folded=True) * k
                acc[2] += k
                if seed == 0 and lv in ("exact", "c=1e-4") and m[1] == 1:
                    figure = figure or {"rgb": frame.rgb, "depth": frame.depth, "gt": frame.normals, "maps": {}}
                    figure["maps"][(m[0], lv)] = angular_error_map(n, frame.normals, mask=mask)
    table = {key: (a / k, f / k) for key, (a, f, k) in sums.items()}
    return table, {m: statistics.median(t) for m, t in times.items()}, figure


def run_normal_gt(folder: Path, repeats: int):
    rows = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        depth, K, gt = read_normal_gt(sub)
        for m in CONFIGS:
            n, dt = timed(depth, K, m, repeats)
            rows[(sub.name, m)] = (angular_error(n, gt), angular_error(n, gt, folded=True), dt)
    return rows


def save_figure(fig, path: Path, dpi: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = len(METHODS)
    f, axes = plt.subplots(3, cols, figsize=(3.2 * cols, 4.2), dpi=dpi)
    top = [("RGB", fig["rgb"]), ("depth (m)", np.where(fig["depth"] > 0, fig["depth"], np.nan)),
           ("ground-truth normals", normals_to_rgb(fig["gt"]))]
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (title, img) in zip(axes[0], top):
        ax.imshow(img, cmap="turbo" if img.ndim == 2 else None, vmin=0 if img.ndim == 2 else None,
                  vmax=MAX_Z if img.ndim == 2 else None)
        ax.set_title(title, fontsize=8)
    for row, lv in ((1, "exact"), (2, "c=1e-4")):
        for ax, m in zip(axes[row], METHODS):  # radius 1
            e = fig["maps"][(m, lv)]
            im = ax.imshow(e, cmap="inferno", vmin=0, vmax=2 if lv == "exact" else 20)
            ax.set_title(f"{m}, {lv}: e_A {np.nanmean(e):.3f} deg", fontsize=7)
        f.colorbar(im, ax=axes[row].tolist(), fraction=0.01, pad=0.01)
    path.parent.mkdir(parents=True, exist_ok=True)
    f.savefig(path, bbox_inches="tight")
    plt.close(f)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--size", type=_size, default=(1242, 375))
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (exact depth; the minimum is kept)")
    p.add_argument("--normal-gt", type=Path, default=REPO.parent / "shared" / "data" / "normal_gt")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "normal_accuracy.png")
    p.add_argument("--docs-figure", type=Path, help="also write a small copy of the figure here")
    args = p.parse_args(argv)

    table, times, fig = run_synthetic(args)
    w, h = args.size
    print(f"## Synthetic scenes: {args.scenes} frames at {w}x{h}, pixels with z < {MAX_Z:.0f} m")
    print("e_A in degrees, directed / sign-folded; C++ time per frame (default threads)\n")
    print("| method | " + " | ".join(LEVELS) + " | C++ ms/frame |")
    print("| --- |" + " --- |" * (len(LEVELS) + 1))
    for m in CONFIGS:
        cells = [f"{table[(m, lv)][0]:.4f} / {table[(m, lv)][1]:.4f}" for lv in LEVELS]
        print(f"| {label(m)} | " + " | ".join(cells) + f" | {times[m] * 1e3:.1f} |")
    print()
    family_configs = [(m, 1) for m in INVERSE_DEPTH_FAMILY]
    for lv in LEVELS:
        family = sorted(family_configs, key=lambda m: table[(m, lv)][0])
        best_all = min(CONFIGS, key=lambda m: table[(m, lv)][0])
        verdict = "holds" if family[0][0] == "sne_plus" else f"does NOT hold (best: {family[0][0]})"
        print(f"- {lv}: SNE+ most accurate of the inverse-depth family: {verdict}; "
              f"best overall: {label(best_all)}")

    if args.normal_gt.is_dir():
        rows = run_normal_gt(args.normal_gt, args.repeats)
        frames = sorted({k[0] for k in rows})
        print("\n## 3F2N frames (../shared/data/normal_gt, 640x480), e_A directed / folded, C++ ms")
        print("\n| method | " + " | ".join(frames) + " |")
        print("| --- |" + " --- |" * len(frames))
        for m in CONFIGS:
            cells = [f"{rows[(f, m)][0]:.3f} / {rows[(f, m)][1]:.3f} ({rows[(f, m)][2] * 1e3:.1f} ms)"
                     for f in frames]
            print(f"| {label(m)} | " + " | ".join(cells) + " |")
        for f in frames:
            directed = min(INVERSE_DEPTH_FAMILY, key=lambda m: rows[(f, (m, 1))][0])
            folded = min(INVERSE_DEPTH_FAMILY, key=lambda m: rows[(f, (m, 1))][1])
            print(f"- {f}: best of the inverse-depth family: directed {directed}, folded {folded}")
    else:
        print(f"\n(no {args.normal_gt}: the 3F2N frames are skipped)")

    save_figure(fig, args.out, dpi=110)
    print(f"\nfigure: {args.out}")
    if args.docs_figure:
        save_figure(fig, args.docs_figure, dpi=60)
        print(f"small figure: {args.docs_figure} ({args.docs_figure.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
