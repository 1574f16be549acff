"""RoadSeg+ accuracy/efficiency per network level: what pruning buys.

For levels 1..5: parameters, multiply-accumulates and the median CPU forward
time (pruned model, eval, no_grad, batch 1) at 1248 x 384 and 624 x 192 (run
padded to 640 x 192, as ``predict(pad=True)`` would), and, given a trained
checkpoint and a data root, validation MaxF per level.

    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py
    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py --checkpoint demo_report/model/best.pt \
        --data demo_report/data/validation

Timings are interleaved (one run of every level per round, rounds repeated)
so machine load hits all levels alike; "x L5" is the (BN-folded) time relative
to the deepest level, and "ms folded" the same network with BatchNorm folded
into its convolutions (``model.fold_batchnorm()``), timed in the same rounds.

The second table compares inference engines per level (``--engines``), timed
in the same interleaved rounds (every engine once per level per round), with
each engine's time relative to PyTorch eager and, given data, its validation
MaxF:

    torch             PyTorch eager (the baseline)
    torch-cl          predict's torch engine on the CPU: the inference form (BatchNorm folded, sub-pixel
                      heads) in the channels_last memory format
    torch-compile     torch.compile (inductor); compiling takes minutes, so not in the default list
    winograd          PyTorch with the 3 x 3 convolutions by NNPACK's Winograd kernels (predict's engine
                      for one thread)
    ort               onnxruntime, all graph optimisations (predict's engine for two or more threads)
    ort-extended, ort-basic, ort-none     lower onnxruntime graph optimisation levels
    ort-nospin        ort without spin-waiting worker threads
    ort-int8          onnxruntime static int8 (QDQ, per-channel weights, MinMax calibration
                      on --calib-data frames; random inputs without it)
    ort-int8-dynamic  onnxruntime dynamic int8 (weights int8, activations quantised per call)

    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py --checkpoint demo_report/model/best.pt \
        --data demo_report/data/validation --calib-data demo_report/data/train
    PYTHONPATH=python .venv/bin/python bench/roadseg_levels.py --threads 1 --levels 3 --sizes 1248x384 \
        --engines torch,torch-cl,torch-compile,ort,ort-extended,ort-basic,ort-none,ort-nospin,ort-int8,ort-int8-dynamic

``--op-profile`` adds, per level at the first size, where the time goes: the
share of each operator type in PyTorch eager (the profiler's self CPU time of
the aten ops) and in onnxruntime (its per-node kernel times). It says what a
faster engine can gain at all: convolutions that both run take most of it.
It also puts each engine's convolution rate (GFLOP/s) beside a large fp32
matrix product's on the same threads, the practical peak of the CPU.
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
ENGINES = ("torch", "torch-cl", "torch-compile", "winograd", "ort", "ort-extended", "ort-basic", "ort-none", "ort-nospin",
           "ort-int8", "ort-int8-dynamic")
DEFAULT_ENGINES = "torch,torch-cl,winograd,ort,ort-int8"


# --------------------------------------------------------------------------- engines


def calibration_inputs(model: RoadSegPlus, data: str | None, size: tuple[int, int] | None,
                       n: int) -> list[dict]:
    """Up to ``n`` (rgb, normals) feeds for static int8 calibration: frames of ``data``, else random."""
    if data:
        from sneroadseg.workflows.data import RoadDataset

        ds = RoadDataset(data, split="training", size=size)
        return [{"rgb": ds[i]["rgb"][None].numpy(), "normals": ds[i]["normals"][None].numpy()}
                for i in range(min(n, len(ds)))]
    w, h = size or (256, 64)
    g = torch.Generator().manual_seed(1)
    return [{"rgb": torch.rand(1, 3, h, w, generator=g).numpy(),
             "normals": (torch.rand(1, model.normal_channels, h, w, generator=g) * 2 - 1).numpy()}
            for _ in range(n)]


def quantize(fp32: bytes, kind: str, calib: list[dict]) -> bytes:
    """int8 ONNX model bytes from fp32 ones: ``static`` (QDQ, per-channel, MinMax) or ``dynamic``."""
    import tempfile

    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_dynamic,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(calib)

        def get_next(self):
            return next(self.items, None)

    with tempfile.TemporaryDirectory(prefix="roadseg-int8-") as tmp:
        src, pre, out = (os.path.join(tmp, n) for n in ("m.onnx", "pre.onnx", "q.onnx"))
        Path(src).write_bytes(fp32)
        quant_pre_process(src, pre, skip_symbolic_shape=True)
        if kind == "dynamic":
            quantize_dynamic(pre, out, weight_type=QuantType.QInt8)
        else:
            quantize_static(pre, out, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
        return Path(out).read_bytes()


def build_engines(model: RoadSegPlus, names: list[str], levels: list[int], threads: int,
                  export_size: tuple[int, int], calib: list[dict]) -> dict[str, list]:
    """{engine: [callable (rgb, normals) -> B x H x W probability tensor, per level]}."""
    from sneroadseg.model.engine import OnnxRuntimeRunner, TorchRunner, WinogradRunner, onnx_bytes, ort_session

    out: dict[str, list] = {n: [] for n in names}
    for L in levels:
        net = model.prune(L).eval()
        fp32 = onnx_bytes(model, L, export_size) if any(n.startswith("ort") for n in names) else None
        for name in names:
            if name == "torch":
                out[name].append(lambda r, n, net=net: net.predict(r, n))
            elif name == "torch-cl":
                out[name].append(TorchRunner(model.prune(L), torch.device("cpu"), channels_last=True))
            elif name == "winograd":
                out[name].append(WinogradRunner(model.prune(L)))
            elif name == "torch-compile":
                fn = torch.compile(lambda r, n, net=net, L=L: net._probability(r, n, L))
                out[name].append(torch.no_grad()(fn))
            elif name.startswith("ort-int8"):
                t0 = time.perf_counter()
                q = quantize(fp32, "dynamic" if name == "ort-int8-dynamic" else "static", calib)
                print(f"  level {L}: {name} quantised in {time.perf_counter() - t0:.0f} s", flush=True)
                out[name].append(OnnxRuntimeRunner(q, threads))
            elif name.startswith("ort"):
                runner = OnnxRuntimeRunner(fp32, threads)
                if name == "ort-nospin":
                    runner.session = ort_nospin(fp32, threads)
                elif name != "ort":
                    runner.session = ort_session(fp32, threads, optimization=name[len("ort-"):])
                out[name].append(runner)
            else:
                raise ValueError(f"unknown engine {name!r}; choose from {', '.join(ENGINES)}")
    return out


def ort_nospin(model: bytes, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def time_engines(engines: dict[str, list], normal_channels: int, size: tuple[int, int], warmup: int,
                 repeats: int) -> dict[str, list[float]]:
    """Median seconds per forward, per engine and level; engines alternate within every round.

    The inputs are padded to the next multiple of 32 beforehand (what
    ``predict(pad=True)`` runs), the same array for every engine.
    """
    w, h = size
    pw, ph = -(-w // 32) * 32, -(-h // 32) * 32
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(1, 3, ph, pw, generator=g)
    normals = torch.rand(1, normal_channels, ph, pw, generator=g) * 2 - 1
    n_levels = len(next(iter(engines.values())))
    times = {k: [[] for _ in range(n_levels)] for k in engines}
    for rnd in range(warmup + repeats):
        for i in range(n_levels):
            order = list(engines) if rnd % 2 == 0 else list(engines)[::-1]  # alternate who goes first
            for name in order:
                t0 = time.perf_counter()
                engines[name][i](rgb, normals)
                if rnd >= warmup:
                    times[name][i].append(time.perf_counter() - t0)
    return {k: [statistics.median(t) for t in v] for k, v in times.items()}


@torch.no_grad()
def maxf_engines(engines: dict[str, list], data: str, size: tuple[int, int] | None,
                 val_fraction: float | None, seed: int) -> dict[str, list[float]]:
    """Perspective MaxF of each engine and level on ``data`` (8-bit confidences, as `predict` writes)."""
    from sneroadseg.kitti import Accumulator
    from sneroadseg.workflows.data import RoadDataset, split_frames

    frames = None
    if val_fraction is not None:
        names = RoadDataset(data, split="training", size=size).names
        frames = split_frames(names, val_fraction, seed)[1]
    ds = RoadDataset(data, split="training", size=size, frames=frames)
    todo = {k: v for k, v in engines.items() if k != "torch-compile"}  # same values as torch; recompiles per size
    accs = {k: [Accumulator() for _ in v] for k, v in todo.items()}
    for i in range(len(ds)):
        s = ds[i]
        label, valid = s["label"][None].numpy().astype(bool), s["valid"][None].numpy()
        for name, runners in todo.items():
            for L, run in enumerate(runners):
                prob = torch.as_tensor(run(s["rgb"][None], s["normals"][None]))
                conf = torch.round(prob.clamp(0, 1) * 255).to(torch.uint8).numpy()
                accs[name][L].add(conf, label, valid)
    return {k: [a.result().maxf for a in v] for k, v in accs.items()}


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
    p.add_argument("--calib-data", help="KITTI-layout root whose frames calibrate static int8 (e.g. the train set)")
    p.add_argument("--calib-frames", type=int, default=8, help="frames for int8 calibration (default 8)")
    p.add_argument("--engines", default=DEFAULT_ENGINES,
                   help=f"comma list from {', '.join(ENGINES)} (default {DEFAULT_ENGINES})")
    p.add_argument("--levels", help="comma list of levels to run (default: all of the model's)")
    p.add_argument("--threads", type=int, default=2, help="torch and onnxruntime intra-op threads")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES), help="WxH list")
    p.add_argument("--plot", default=str(REPO / "out" / "roadseg_levels.png"))
    p.add_argument("--op-profile", action="store_true",
                   help="also print each level's time per operator type (PyTorch eager and onnxruntime)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",")]
    names = [n for n in args.engines.split(",") if n]
    for n in names:
        if n not in ENGINES:
            p.error(f"unknown engine {n!r}; choose from {', '.join(ENGINES)}")
    if "torch" not in names:
        names.insert(0, "torch")  # the baseline every ratio is of
    load0 = os.getloadavg()

    extra = {}
    if args.checkpoint:
        from sneroadseg.model.checkpoint import load_checkpoint, model_from_checkpoint
        ckpt = load_checkpoint(args.checkpoint)
        model, extra = model_from_checkpoint(ckpt), ckpt["extra"]
    else:
        torch.manual_seed(0)
        model = RoadSegPlus(args.backbone).eval()  # timing does not depend on the weights
    levels = [int(v) for v in args.levels.split(",")] if args.levels else list(range(1, model.levels + 1))
    ck_size = tuple(int(v) for v in extra["input_size"]) if "input_size" in extra else None
    export_size = ck_size or tuple(-(-v // 32) * 32 for v in sizes[-1])

    calib = calibration_inputs(model, args.calib_data, ck_size, args.calib_frames) \
        if any(n == "ort-int8" for n in names) else []
    print(f"preparing engines {', '.join(names)} for levels {levels} (ONNX exported at "
          f"{export_size[0]}x{export_size[1]}, {len(calib)} calibration frames"
          f"{' from ' + args.calib_data if args.calib_data else ' (random)'})...", flush=True)
    engines = build_engines(model, names, levels, args.threads, export_size, calib)
    folded = [model.prune(L).fold_batchnorm() for L in levels]
    engines["torch-folded"] = [lambda r, n, net=net: net.predict(r, n) for net in folded]

    times = {}
    for w, h in sizes:
        print(f"timing {model.backbone} levels {levels} at {w}x{h}, engines interleaved "
              f"({args.warmup} warm-up + {args.repeats} rounds, {args.threads} threads)...", flush=True)
        times[(w, h)] = time_engines(engines, model.normal_channels, (w, h), args.warmup, args.repeats)
    load1 = os.getloadavg()

    maxf = None
    if args.checkpoint and args.data:
        del engines["torch-folded"]
        maxf = maxf_engines(engines, args.data, ck_size, args.val_fraction, int(extra.get("seed", 0)))
        print(f"validation: {args.data} at {ck_size}")

    deepest = levels[-1]
    mw, mh = (-(-v // 32) * 32 for v in sizes[0])  # MACs of what runs: the padded size
    head = f"| L | params (M) | GMACs {mw}x{mh} |"
    head += "".join(f" ms {w}x{h} | ms folded | x L{deepest} |" for w, h in sizes)
    head += " val MaxF (%) |" if maxf else ""
    print()
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for i, L in enumerate(levels):
        macs = count_macs(model, L, size=(mw, mh))
        row = f"| {L} | {count_parameters(model, L) / 1e6:.2f} | {macs / 1e9:.2f} |"
        for t in times.values():
            row += (f" {1000 * t['torch'][i]:.0f} | {1000 * t['torch-folded'][i]:.0f} |"
                    f" {t['torch-folded'][i] / t['torch-folded'][-1]:.2f} |")
        if maxf:
            row += f" {100 * maxf['torch'][i]:.2f} |"
        print(row)
    for (w, h), t in times.items():
        gain = statistics.median(p / f for p, f in zip(t["torch"], t["torch-folded"]))
        print(f"BN folding at {w}x{h}: median speed-up over levels x{gain:.2f}")

    # engines: ms and the ratio to PyTorch eager, per size; MaxF per engine
    print()
    head = "| L |"
    for w, h in sizes:
        head += "".join(f" {n} ms {w}x{h} |" if n == "torch" else f" {n} | x |" for n in names)
    head += "".join(f" MaxF {n} |" for n in names if n in (maxf or {}))
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for i, L in enumerate(levels):
        row = f"| {L} |"
        for t in times.values():
            base = t["torch"][i]
            row += "".join(f" {1000 * t[n][i]:.0f} |" if n == "torch" else
                           f" {1000 * t[n][i]:.0f} | {t[n][i] / base:.2f} |" for n in names)
        row += "".join(f" {100 * maxf[n][i]:.2f} |" for n in names if n in (maxf or {}))
        print(row)
    if maxf and "ort-int8" in maxf and "ort" in maxf:
        loss = max(100 * (a - b) for a, b in zip(maxf["ort"], maxf["ort-int8"]))
        print(f"int8 static: largest MaxF loss against onnxruntime fp32 over levels: {loss:.2f} points")
    print(f"\n{model.backbone}, torch {torch.__version__}, onnxruntime {_ort_version()}, {args.threads} threads, "
          f"{os.cpu_count()} CPUs; MACs = convolutions only, batch 1; load average "
          f"{load0[0]:.2f} before, {load1[0]:.2f} after timing")
    if args.op_profile:
        print()
        for L in levels:
            print_op_profile(op_profile(model, L, sizes[0], args.threads, args.repeats), L, sizes[0],
                             count_macs(model, L, size=sizes[0]), sgemm_gflops(args.threads))
    if len(levels) > 1:
        plot(Path(args.plot), levels, {k: {"folded": v["torch-folded"]} for k, v in times.items()},
             maxf["torch"] if maxf else None)
        print(f"plot: {args.plot}")
    return 0


def op_profile(model: RoadSegPlus, level: int, size: tuple[int, int], threads: int, runs: int = 3) -> dict:
    """Milliseconds per forward by operator type: {"torch": {op: ms}, "ort": {op: ms}}."""
    import collections
    import json
    import tempfile

    import numpy as np
    import onnxruntime as ort

    from sneroadseg.model.engine import onnx_bytes

    w, h = size
    net = model.prune(level).eval()
    rgb, nrm = torch.rand(1, 3, h, w), torch.rand(1, model.normal_channels, h, w)
    out: dict = {"torch": collections.Counter(), "ort": collections.Counter()}
    with torch.no_grad():
        net.predict(rgb, nrm)  # warm-up
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            for _ in range(runs):
                net.predict(rgb, nrm)
    for e in prof.key_averages():
        out["torch"][e.key] += e.self_cpu_time_total / 1e3 / runs
    with tempfile.TemporaryDirectory() as tmp:
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "ort")
        sess = ort.InferenceSession(onnx_bytes(model, level, size), so, providers=["CPUExecutionProvider"])
        feeds = {"rgb": rgb.numpy(), "normals": np.ascontiguousarray(nrm.numpy())}
        sess.run(None, feeds)  # warm-up, in the profile too: dropped below by counting runs
        for _ in range(runs):
            sess.run(None, feeds)
        with open(sess.end_profiling()) as f:
            events = json.load(f)
    per_op = collections.defaultdict(list)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            per_op[e["args"]["op_name"]].append(e["dur"])
    for op, durs in per_op.items():
        n = len(durs) // (runs + 1)  # nodes of this type per run
        out["ort"][op] = sum(durs[n:]) / 1e3 / runs
    return out


def sgemm_gflops(threads: int, n: int = 2048, runs: int = 5) -> float:
    """This CPU's practical fp32 peak with ``threads`` threads: a large matrix product (GFLOP/s,
    best of ``runs``), the yardstick for how close the convolutions run to it."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = torch.rand(n, n), torch.rand(n, n)
        torch.mm(a, b)
        best = float("inf")
        for _ in range(runs):
            t = time.perf_counter()
            torch.mm(a, b)
            best = min(best, time.perf_counter() - t)
    finally:
        torch.set_num_threads(before)
    return 2 * n**3 / best / 1e9


def print_op_profile(prof: dict, level: int, size: tuple[int, int], macs: int | None = None,
                     peak_gflops: float | None = None, top: int = 6) -> None:
    w, h = size
    for engine, ops in prof.items():
        total = sum(ops.values())
        parts = ", ".join(f"{op} {ms:.0f} ms ({100 * ms / total:.1f} %)" for op, ms in ops.most_common(top))
        print(f"level {level} {w}x{h} {engine}: {total:.0f} ms in ops; {parts}")
    conv_t = sum(v for k, v in prof["torch"].items() if "conv" in k.lower())
    conv_o = prof["ort"].get("Conv", 0.0) + prof["ort"].get("FusedConv", 0.0)
    print(f"level {level} {w}x{h}: convolutions {conv_t:.0f} ms in PyTorch eager, {conv_o:.0f} ms in "
          f"onnxruntime ({conv_o / max(conv_t, 1e-9):.2f}x); onnxruntime's other ops "
          f"{sum(prof['ort'].values()) - conv_o:.0f} ms")
    if macs and peak_gflops:
        rate = {name: 2 * macs / (ms / 1e3) / 1e9 for name, ms in (("PyTorch eager", conv_t), ("onnxruntime", conv_o))
                if ms > 0}
        print(f"level {level} {w}x{h}: {macs / 1e9:.2f} GMACs of convolutions; "
              + ", ".join(f"{k} {g:.0f} GFLOP/s ({100 * g / peak_gflops:.0f} %)" for k, g in rate.items())
              + f" of this CPU's fp32 matrix-product rate (torch.mm 2048^2: {peak_gflops:.0f} GFLOP/s)")


def _ort_version() -> str:
    try:
        import onnxruntime
    except ImportError:
        return "not installed"
    return onnxruntime.__version__


if __name__ == "__main__":
    sys.exit(main())
