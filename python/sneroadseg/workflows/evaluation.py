"""Scoring a model per level on a KITTI-layout root, in perspective and in the bird's-eye view."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


@torch.no_grad()
def evaluate_levels(model, val_root: Path, size: tuple[int, int], normals=None, *, frames=None,
                    rgb_only: bool = False, tta: str = "none") -> dict:
    """Per level: perspective and BEV metrics on the validation root, plus what the figures need.

    ``normals``: the :class:`~sneroadseg.normals.NormalChoice` the model was trained on (SNE+);
    ``frames``: only these frames; ``rgb_only``: frames without depth count too, with zero normals;
    ``tta``: test-time augmentation, one of :data:`sneroadseg.model.tta.TTA_MODES`."""
    from ..kitti import Accumulator, Calibration, to_bev
    from ..model.inference import confidence_map, level_probabilities
    from ..model.tta import check_tta, tta_mean
    from .data import RoadDataset, required_file, to_network_sample

    check_tta(tta)
    ds = RoadDataset(val_root, size=size, normals=normals, frames=frames, rgb_only=rgb_only)
    model.eval()
    persp = [Accumulator() for _ in range(model.levels)]
    bev = [Accumulator() for _ in range(model.levels)]
    keep = []
    for i in range(len(ds)):
        nat = ds.load_native(i)  # each frame decoded once, its normals computed once
        s = to_network_sample(nat, ds.size, i)
        h, w = nat.rgb.shape[:2]
        if nat.road is None or nat.valid is None:
            raise ValueError(f"{nat.frame.name}: no ground truth (gt_image_2) to evaluate against")
        probs = tta_mean(lambda r, n: level_probabilities(model(r, n)), s["rgb"][None], s["normals"][None], tta)
        calib = Calibration.from_file(required_file(nat.frame, "calib"))
        # BEV cells copy one image pixel each, so the BEV of the decoded masks is
        # the decoded BEV of the colour ground truth (cells outside the image: invalid).
        bev_road, bev_valid = to_bev(nat.road, calib), to_bev(nat.valid, calib)
        confs = []
        for lv, p in enumerate(probs):
            conf = confidence_map(p[0], size=(w, h))
            persp[lv].add(conf, nat.road, nat.valid)
            bev[lv].add(np.asarray(to_bev(conf, calib), np.uint8), bev_road, bev_valid)
            confs.append(conf)
        keep.append({"nat": nat, "confs": confs})
    return {"perspective": [a.result() for a in persp], "bev": [a.result() for a in bev], "frames": keep,
            "normals": ds.normals.label}


def time_levels_fastest(model, size: tuple[int, int], runs: int,
                        levels: list[int] | None = None) -> list[tuple[float, str]]:
    """Per level: (median seconds of a batch-1 forward, engine) of the fastest of predict's CPU engines.

    Times the torch engine (channels_last), winograd where NNPACK runs and,
    when installed, onnxruntime (the pruned network exported at
    ``size = (W, H)``), alternating them ``runs`` times after a warm-up each.
    """
    import statistics
    import time

    from ..model.engine import OnnxRuntimeRunner, TorchRunner, WinogradRunner, onnx_bytes, onnxruntime_available
    from ..model.winograd import winograd_available

    w, h = size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(1, 3, h, w, generator=g)
    nrm = torch.rand(1, model.normal_channels, h, w, generator=g) * 2 - 1
    out = []
    for lv in levels or range(1, model.levels + 1):
        runners: dict = {"torch": TorchRunner(model.prune(lv), torch.device("cpu"))}
        if winograd_available():
            runners["winograd"] = WinogradRunner(model.prune(lv))
        if onnxruntime_available():
            runners["onnxruntime"] = OnnxRuntimeRunner(onnx_bytes(model, lv, size))
        times: dict[str, list[float]] = {k: [] for k in runners}
        for r in range(runs + 1):  # round 0 warms up allocators and kernel caches
            for name, run in runners.items():
                t0 = time.perf_counter()
                run(rgb, nrm)
                if r:
                    times[name].append(time.perf_counter() - t0)
        best = min(times, key=lambda k: statistics.median(times[k]))
        out.append((statistics.median(times[best]), best))
    return out
