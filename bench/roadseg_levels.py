"""RoadSeg+ accuracy/efficiency per network level: what pruning buys.

For levels 1..5: parameters, multiply-accumulates and the median CPU forward
time (pruned model, eval, no_grad, batch 1) at 1248 x 384 and 624 x 192, and,
given a trained checkpoint and a data root, validation MaxF per level.

    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py
    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py --checkpoint demo_report/model/best.pt \
        --data demo_report/data/validation

Timings are interleaved (one run of every level per round, rounds repeated)
so machine load hits all levels alike; "x L5" is the (BN-folded) time relative
to the deepest level, and "ms folded" the same network with BatchNorm folded
into its convolutions (``model.fold_batchnorm()``), timed in the same rounds.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]

from sneroadseg.model import RoadSegPlus, count_macs, count_parameters  # noqa: E402

SIZES = ((1248, 384), (624, 192))  # W x H


def time_levels(model: RoadSegPlus, size: tuple[int, int], warmup: int, repeats: int) -> dict[str, list[float]]:
    """Median seconds per forward for each level, plain and BN-folded, rounds interleaved.

    ``predict(pad=True)``: a size that is not a multiple of 32 (624 x 192) is
    padded to the next one (640 x 192), as a user's call would be.
    """
    w, h = size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(1, 3, h, w, generator=g)
    normals = torch.rand(1, model.normal_channels, h, w, generator=g) * 2 - 1
    plain = [model.prune(L).eval() for L in range(1, model.levels + 1)]
    nets = {"plain": plain, "folded": [net.fold_batchnorm() for net in plain]}
    times = {k: [[] for _ in v] for k, v in nets.items()}
    for rnd in range(warmup + repeats):
        for i in range(len(plain)):
            for kind, variants in nets.items():
                t0 = time.perf_counter()
                variants[i].predict(rgb, normals, pad=True)
                if rnd >= warmup:
                    times[kind][i].append(time.perf_counter() - t0)
    return {k: [statistics.median(t) for t in v] for k, v in times.items()}


@torch.no_grad()
def maxf_per_level(model: RoadSegPlus, data: str, size: tuple[int, int] | None,
                   val_fraction: float | None, seed: int) -> tuple[list[float], int]:
    """Perspective MaxF of each level on ``data`` (8-bit confidences, as `predict` writes)."""
    from sneroadseg.data import RoadDataset, split_frames
    from sneroadseg.kitti import Accumulator
    from tqdm import tqdm

    frames = None
    if val_fraction is not None:
        names = RoadDataset(data, split="training", size=size).names
        frames = split_frames(names, val_fraction, seed)[1]
    ds = RoadDataset(data, split="training", size=size, frames=frames)
    accs = [Accumulator() for _ in range(model.levels)]
    for i in tqdm(range(len(ds)), desc="validate", disable=None):
        s = ds[i]
        logits = model(s["rgb"][None], s["normals"][None])
        prob = torch.zeros_like(logits[0][:, 1])
        for L, y in enumerate(logits, start=1):
            prob = prob + torch.softmax(y, dim=1)[:, 1]
            conf = torch.round((prob / L).clamp(0, 1) * 255).to(torch.uint8).numpy()
            accs[L - 1].add(conf, s["label"][None].numpy().astype(bool), s["valid"][None].numpy())
    return [a.result().maxf for a in accs], len(ds)


def plot(path: Path, levels: list[int], times: dict, maxf: list[float] | None) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for (w, h), t in times.items():
        ax.plot(levels, [1000 * x for x in t["folded"]], "o-", label=f"time {w}x{h} (BN folded)")
    ax.set_xlabel("network level L")
    ax.set_ylabel("median forward time (ms, CPU)")
    ax.set_xticks(levels)
    if maxf is not None:
        ax2 = ax.twinx()
        ax2.plot(levels, [100 * m for m in maxf], "s--", color="tab:green", label="val MaxF")
        ax2.set_ylabel("validation MaxF (%)")
        ax2.legend(loc="lower right")
    ax.legend(loc="upper left")
    ax.set_title("RoadSeg+: accuracy and cost per level")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--backbone", default="resnet18")
    p.add_argument("--checkpoint", help="trained checkpoint: its backbone is timed and its MaxF measured")
    p.add_argument("--data", help="KITTI-layout root with ground truth for validation MaxF")
    p.add_argument("--val-fraction", type=float, default=None,
                   help="evaluate only the validation side of split_frames(data, fraction, seed)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES), help="WxH list")
    p.add_argument("--plot", default=str(REPO / "out" / "roadseg_levels.png"))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",")]

    extra = {}
    if args.checkpoint:
        from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint
        ckpt = load_checkpoint(args.checkpoint)
        model, extra = model_from_checkpoint(ckpt), ckpt["extra"]
    else:
        model = RoadSegPlus(args.backbone).eval()  # timing does not depend on the weights
    levels = list(range(1, model.levels + 1))

    times = {}
    for w, h in sizes:
        print(f"timing {model.backbone} levels {levels[0]}..{levels[-1]} at {w}x{h} "
              f"({args.warmup} warm-up + {args.repeats} rounds, {args.threads} threads)...", flush=True)
        times[(w, h)] = time_levels(model, (w, h), args.warmup, args.repeats)

    maxf = None
    if args.checkpoint and args.data:
        size = tuple(extra["input_size"]) if "input_size" in extra else None
        maxf, n = maxf_per_level(model, args.data, size, args.val_fraction, int(extra.get("seed", 0)))
        print(f"validation: {n} frames of {args.data} at {size}")

    deepest = levels[-1]
    mw, mh = (-(-v // 32) * 32 for v in sizes[0])  # MACs of what runs: the padded size
    head = f"| L | params (M) | GMACs {mw}x{mh} |"
    head += "".join(f" ms {w}x{h} | ms folded | x L{deepest} |" for w, h in sizes)
    head += " val MaxF (%) |" if maxf else ""
    print()
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for i, L in enumerate(levels):
        macs = count_macs(model, L, (mh, mw))
        row = f"| {L} | {count_parameters(model, L) / 1e6:.2f} | {macs / 1e9:.2f} |"
        for t in times.values():
            row += f" {1000 * t['plain'][i]:.0f} | {1000 * t['folded'][i]:.0f} | {t['folded'][i] / t['folded'][-1]:.2f} |"
        if maxf:
            row += f" {100 * maxf[i]:.2f} |"
        print(row)
    for (w, h), t in times.items():
        gain = statistics.median(p / f for p, f in zip(t["plain"], t["folded"]))
        print(f"BN folding at {w}x{h}: median speed-up over levels x{gain:.2f}")
    print(f"\n{model.backbone}, torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs; "
          f"MACs = convolutions only, batch 1")
    plot(Path(args.plot), levels, times, maxf)
    print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
