"""Frames per second of ``predict`` end to end against the network alone, serial and pipelined.

    PYTHONPATH=python .venv/bin/python bench/predict_throughput.py [--frames 16] [--size 1248x384]
        [--levels 3] [--engines torch,winograd,onnxruntime] [--threads 1,2] [--prefetch 2] [--workers 1]
        [--rounds 1] [--work DIR]

The input is a synthetic KITTI-layout root (``sneroadseg.synth``, seed 0,
with depth and ground truth: every frame gets normals and an overlay) of
``--frames`` frames at ``--size``, written once into ``--work``, and a
randomly initialised ResNet-18 RoadSeg+ saved through the checkpoint API
with that input size (the speed does not depend on the weights). For each
engine and thread count (``torch.set_num_threads``; onnxruntime's session
takes the same count), in rounds whose order is reversed every other round:

- ``network``: the engine's forward pass (``Predictor.predict``, what
  ``predict_dir`` calls) on every frame's network input, prepared before
  the clock starts (decoded, normals, resized): frames / seconds;
- ``serial``: ``predict_dir(..., prefetch=0)``, one frame at a time (what
  ``predict`` did before the pipeline), the whole call timed: checkpoint
  and engine loading, the frames, the maps, the overlays at the MaxF
  threshold;
- ``pipelined``: the same call with ``prefetch=--prefetch`` and
  ``workers=--workers`` (``predict``'s default).

A warm-up call on one frame first writes the ONNX model's cache, so no run
exports it. Prints a table with the rates and the ratio end to end /
network alone (the issue's goal: at least 0.85 with two threads), the
medians over the rounds.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def make_inputs(work: Path, frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    """The synthetic root and the checkpoint in ``work`` (made once, reused when present)."""
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint
    from sneroadseg.synth import SceneConfig, write_dataset

    w, h = size
    root, ck = work / f"root-{frames}-{w}x{h}", work / f"ck-{w}x{h}.pt"
    if not (root / "training" / "image_2").is_dir() or len(list((root / "training" / "image_2").glob("*.png"))) != frames:
        shutil.rmtree(root, ignore_errors=True)
        write_dataset(root, frames, 0, SceneConfig(size=size), progress=False)
    if not ck.is_file():
        torch.manual_seed(0)
        save_checkpoint(ck, RoadSegPlus("resnet18", levels=5), extra={"input_size": [w, h]})
    return root, ck


def network_rate(ck: Path, root: Path, levels: int, engine: str) -> float:
    """Frames per second of the engine's forward pass alone on the prepared inputs."""
    from sneroadseg.model.engine import load_predictor
    from sneroadseg.workflows.data import RoadDataset
    from sneroadseg.workflows.predict import prepare_frame

    model = load_predictor(ck, levels, engine=engine)
    ds = RoadDataset(root, size=model.size)
    inputs = [prepare_frame(ds, i)[1] for i in range(len(ds))]
    with torch.no_grad():
        model.predict(inputs[0]["rgb"][None], inputs[0]["normals"][None])  # warm-up
        t0 = time.perf_counter()
        for s in inputs:
            model.predict(s["rgb"][None], s["normals"][None])
        return len(inputs) / (time.perf_counter() - t0)


def predict_rate(ck: Path, root: Path, out: Path, levels: int, engine: str, prefetch: int, workers: int,
                 frames: list[str] | None = None) -> float:
    """Frames per second of one whole ``predict_dir`` call."""
    from sneroadseg.workflows.predict import predict_dir

    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    written = predict_dir(ck, root, out, levels=levels, engine=engine, progress=False, frames=frames,
                          prefetch=prefetch, workers=workers)
    rate = len(written) / (time.perf_counter() - t0)
    shutil.rmtree(out, ignore_errors=True)
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", default="1248x384")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--engines", default="torch,winograd,onnxruntime")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--prefetch", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--work", help="folder for the data and checkpoint (default: a temporary one)")
    args = ap.parse_args()
    from sneroadseg.model.engine import resolve_engine
    from sneroadseg.workflows.data import list_frames

    w, h = (int(v) for v in args.size.lower().split("x"))
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="predict-throughput-"))
    work.mkdir(parents=True, exist_ok=True)
    root, ck = make_inputs(work, args.frames, (w, h))
    first = [list_frames(root)[0].name]
    print(f"{cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}; {args.frames} frames at {w} x {h}, "
          f"level {args.levels}, prefetch {args.prefetch}, workers {args.workers}, {args.rounds} round(s)")
    rows = []
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        for engine in args.engines.split(","):
            try:
                resolve_engine(engine, "cpu", threads)
            except ValueError as exc:
                print(f"{engine}: skipped ({exc})")
                continue
            predict_rate(ck, root, work / "out", args.levels, engine, 0, 1, first)  # warm-up, ONNX cache
            runs: dict[str, list[float]] = {"network": [], "serial": [], "pipelined": []}
            load0 = os.getloadavg()[0]
            for r in range(args.rounds):
                order = list(runs) if r % 2 == 0 else list(reversed(runs))
                for kind in order:
                    if kind == "network":
                        rate = network_rate(ck, root, args.levels, engine)
                    else:
                        pf = 0 if kind == "serial" else args.prefetch
                        rate = predict_rate(ck, root, work / "out", args.levels, engine, pf, args.workers)
                    runs[kind].append(rate)
            med = {k: statistics.median(v) for k, v in runs.items()}
            rows.append((engine, threads, med, load0, os.getloadavg()[0]))
            print(f"  {engine} x{threads}: " + ", ".join(f"{k} {v:.3f} fps" for k, v in med.items()), flush=True)
    print()
    print("| engine | threads | network fps | serial fps | x network | pipelined fps | x network | load avg |")
    print("|---|---|---|---|---|---|---|---|")
    for engine, threads, med, l0, l1 in rows:
        net = med["network"]
        print(f"| {engine} | {threads} | {net:.3f} | {med['serial']:.3f} | {med['serial'] / net:.2f} | "
              f"{med['pipelined']:.3f} | {med['pipelined'] / net:.2f} | {l0:.2f}-{l1:.2f} |")


if __name__ == "__main__":
    main()
