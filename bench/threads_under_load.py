"""Training-step time of the demo's network with 1, 2 and "auto" torch threads, with and without
a busy process on one core, side by side.

    PYTHONPATH=python .venv/bin/python bench/threads_under_load.py [--steps 5] [--levels 4]

One step = forward, deep-supervision loss, backward and an SGD update of a
ResNet-18 RoadSeg+ at the demo's 256 x 64, batch 2. "busy" starts one
``python -c 'while True: pass'`` process for the measurement (and stops it
after). "auto" is :func:`sneroadseg.threads.auto_threads`, sampled just before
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

import torch

from sneroadseg.model import RoadSegPlus
from sneroadseg.threads import auto_threads, free_cores
from sneroadseg.train import deep_supervision_loss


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5, help="timed steps per case (after one warm-up)")
    ap.add_argument("--levels", type=int, default=4, help="network levels (the demo trains 4)")
    args = ap.parse_args()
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
