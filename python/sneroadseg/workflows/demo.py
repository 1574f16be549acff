"""The out-of-the-box demo: synthetic scenes -> RoadSeg+ training -> per-level evaluation -> report.

:func:`run_demo` needs no data and no GPU. It

1. renders a small synthetic train and validation set in the KITTI layout
   (:mod:`sneroadseg.synth`, different seeds for the two),
2. trains a five-level RoadSeg+ (ResNet-18) on the CPU
   (:func:`sneroadseg.workflows.train.train`; tqdm progress, ``log.csv``, ``curves.png``),
3. evaluates every level 1..5 of the best checkpoint on the validation
   scenes in perspective and in the KITTI bird's-eye view
   (:class:`sneroadseg.kitti.Accumulator`), and times each pruned level,
4. writes ``OUT/report.md`` with figures (normals, overlays, PR curves,
   accuracy and time per level) and returns a short text summary.

>>> from sneroadseg.workflows.demo import DemoConfig, run_demo
>>> print(run_demo("demo_report", DemoConfig.quick()))  # doctest: +SKIP
"""
from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .. import io as sio
from .evaluation import evaluate_levels  # noqa: F401 (part of this module's API)

#: The encoder of the demo's pretrained recipe: Lite0 with stages 4-5 at stride 8, so that the
#: 3-level network holds stages 1-5 of the ImageNet trunk (model/efficientnet.py).
PRETRAINED_BACKBONE = "efficientnet_lite0_dilated"


@dataclass
class DemoConfig:
    """Sizes and training settings of the demo, tuned to finish in minutes on two CPU cores.

    The learning rate is higher than the paper's 1e-3 (which is for batch 2
    on full KITTI frames over hundreds of epochs): the demo has minutes, not
    hours, and a larger rate with the same schedule shape converges in time.

    Four levels, not five: the fifth level holds 21 of the 28 M parameters
    (a 5-level best.pt is 114 MB, last.pt 228 MB) and makes a training step
    about 1.5x slower, while the paper's RoadSeg+ is the 3-level network and
    level 4 shows what a deeper level adds. ``num_threads="auto"`` follows the
    free cores (:mod:`sneroadseg.workflows.threads`).
    """

    n_train: int = 48
    n_val: int = 16
    size: tuple[int, int] = (256, 64)        # (W, H): renders at this size, no resizing
    epochs: int = 20
    batch_size: int = 2
    lr: float = 0.02
    lr_step: int = 7
    lr_gamma: float = 0.5
    # Training stops before an epoch that would end after this (by the slowest of
    # the last three epochs), or during one before a step that would: with rendering (~10 s quiet, ~40 s busy) and evaluation (~20 s
    # quiet, ~2 min on a busy machine) the demo stays under 10 minutes.
    train_time_limit_s: float | None = 450.0
    levels: int = 4
    seed: int = 0
    num_threads: int | str = "auto"
    progress: bool = True
    timing_runs: int = 3
    figure_frames: int = 4
    overlay_threshold: str | float = "maxf"   # "maxf" (the MaxF operating point) or a probability
    normal_method: str = "sne_plus"          # estimator of the network's normal input
    normal_radius: int = 1
    # Level-3 validation MaxF of a complete 20-epoch run, quoted when the time limit
    # cut training short: 93.35 % (best epoch 16) for this recipe on a quiet 2-core
    # machine (bench/RESULTS.md, the demo section).
    expected_maxf: float | None = 0.93
    # Real KITTI road frames (a KITTI root; "auto": $SNEROADSEG_KITTI, else ../shared/data/kitti_road
    # if it exists; None: none). With them the report scores the model on the real RGB-D frames and
    # the held-out real RGB-only frames (sneroadseg.workflows.real), and with ``real_training`` the
    # other real frames join training as RGB-only samples. An epoch then holds about twice the
    # samples, so that recipe (for_real_frames()) runs ``real_epochs`` epochs, what fits the time
    # limit on two quiet cores, with the learning rate halved every ``real_lr_step``, and normal
    # dropout ``real_normal_dropout`` on the synthetic samples (the network also learns to answer
    # without normals). Off by default: within the budget it scores as well on the real RGB-D frames
    # and 25 points better on the real frames without depth, but 88.8 % instead of 93.4 % on the
    # synthetic validation scenes, below the demo's 90 % (bench/RESULTS.md, the demo section).
    kitti: str | None = "auto"
    real_training: bool = False
    real_frames: int | None = None           # at most this many real training frames (None = all)
    real_epochs: int = 12
    real_lr_step: int = 5
    real_normal_dropout: float = 0.5
    # Level-3 synthetic validation MaxF of a complete run of that recipe (quiet 2-core machine).
    real_expected_maxf: float | None = 0.89
    # The pretrained recipe's input size, levels, synthetic training scenes and epochs
    # (pretrained_recipe()): with the real frames an epoch holds 93 more samples, so 6 epochs fill
    # the time limit; on the synthetic scenes alone 10 epochs of plain Lite0 ended at 79.6 %
    # level-3 validation MaxF and 24 at about 95 % (bench/RESULTS.md, the demo section).
    pretrained_size: tuple[int, int] = (384, 128)
    pretrained_levels: int = 3
    pretrained_scenes: int = 32
    pretrained_epochs: int = 24
    pretrained_real_epochs: int = 6
    scene_depth: str = "exact"               # "exact" or "lidar" (densified simulated scans)
    normal_dropout: float = 0.0              # chance a training sample's normals are zeroed
    appearance: str = "basic"                # photometric augmentation preset (train.APPEARANCE)
    # Frames without normals get no normal-stream term (RoadSegPlus(missing_normals=...)):
    # the same network on frames with normals, and one that still works on frames without.
    missing_normals: str = "skip"
    backbone: str = "resnet18"
    optimizer: str = "sgd"
    schedule: str = "step"
    weight_decay: float = 5e-4
    encoder_lr: float | None = None
    # "auto": the pretrained recipe (pretrained_recipe()) when the ImageNet weights of its encoder
    # are installed (sneroadseg[pretrained]); "imagenet": that recipe, or an error naming the
    # package; None: the recipe above, from random weights.
    pretrained: str | None = "auto"

    @classmethod
    def quick(cls) -> DemoConfig:
        """A smoke run: a handful of tiny scenes, one epoch (accuracy is not the point)."""
        return cls(n_train=4, n_val=2, size=(128, 64), epochs=1, batch_size=2, timing_runs=1, figure_frames=2,
                   train_time_limit_s=None, expected_maxf=None, real_frames=4, real_epochs=1,
                   real_expected_maxf=None, pretrained_size=(128, 64), pretrained_scenes=4, pretrained_epochs=1,
                   pretrained_real_epochs=1)

    def for_real_frames(self) -> DemoConfig:
        """This recipe with the real RGB-only frames in training: their epochs, learning-rate step,
        normal dropout and expected score (the rest unchanged)."""
        return replace(self, epochs=self.real_epochs, lr_step=self.real_lr_step,
                       normal_dropout=self.real_normal_dropout,
                       expected_maxf=self.real_expected_maxf)

    def uses_pretrained(self) -> bool:
        """Whether :meth:`pretrained_recipe` applies: ``pretrained`` asks for it and (``"auto"``)
        the weights are installed."""
        if self.pretrained is None:
            return False
        from ..model.encoders import imagenet_weights_path

        try:
            imagenet_weights_path(PRETRAINED_BACKBONE)
        except FileNotFoundError:
            if self.pretrained == "imagenet":
                raise
            return False
        return True

    def pretrained_recipe(self) -> DemoConfig:
        """The 3-level RoadSeg+ of :data:`PRETRAINED_BACKBONE` from its ImageNet weights, trained with
        AdamW (encoders at 3e-4, the decoder at 1e-3) on a cosine schedule, batch 4, at 384 x 128, on
        fewer synthetic scenes and, where a KITTI root is found, the real frames without depth: what
        fits the demo's minutes (docs/training.md, the demo's recipes)."""
        return replace(self, backbone=PRETRAINED_BACKBONE, levels=self.pretrained_levels,
                       pretrained="imagenet", optimizer="adamw",
                       schedule="cosine", lr=1e-3, encoder_lr=3e-4, weight_decay=1e-4, batch_size=4,
                       size=self.pretrained_size, n_train=self.pretrained_scenes, epochs=self.pretrained_epochs,
                       real_epochs=self.pretrained_real_epochs, real_lr_step=self.lr_step, real_normal_dropout=0.0,
                       real_training=self.kitti_root() is not None or self.real_training,
                       expected_maxf=None, real_expected_maxf=None)

    def trains_on_real(self) -> bool:
        """Whether real frames join training: ``real_training`` and a KITTI root found."""
        return self.real_training and self.kitti_root() is not None

    def input_size(self) -> tuple[int, int]:
        """``size`` as the ``(W, H)`` pair every step takes (also when given as a list)."""
        size = tuple(self.size)
        if len(size) != 2:
            raise ValueError(f"size must be (W, H), got {self.size!r}")
        return size[0], size[1]

    def kitti_root(self) -> Path | None:
        """The real KITTI root to use, or None (``kitti="auto"`` and nothing found)."""
        if self.kitti is None:
            return None
        if self.kitti != "auto":
            return Path(self.kitti)
        for candidate in (os.environ.get("SNEROADSEG_KITTI"), "../shared/data/kitti_road"):
            if candidate and (Path(candidate) / "training" / "image_2").is_dir():
                return Path(candidate)
        return None


# --------------------------------------------------------------------------- steps


def render_sets(out: Path, cfg: DemoConfig) -> tuple[Path, Path]:
    """Render the train and validation roots (fresh each run: the demo owns ``out/data``)."""
    from ..synth import SceneConfig, write_dataset

    data = out / "data"
    if data.exists():  # prepare_out() let it through: a previous demo's own scenes
        shutil.rmtree(data)
    scene = SceneConfig(size=cfg.input_size(), depth_noise="lidar" if cfg.scene_depth == "lidar" else "none")
    train_root, val_root = data / "train", data / "validation"
    write_dataset(train_root, cfg.n_train, cfg.seed, scene, split="training", progress=cfg.progress)
    # A distant seed keeps the validation scenes disjoint from the training ones.
    write_dataset(val_root, cfg.n_val, cfg.seed + 1_000_003, scene, split="training", progress=cfg.progress)
    # The exact normals (normal_gt/, 40 % of the scenes' bytes) are for normal-accuracy
    # studies; the demo trains and evaluates on SNE+ normals and never reads them.
    for root in (train_root, val_root):
        shutil.rmtree(root / "training" / "normal_gt", ignore_errors=True)
    return train_root, val_root


def real_training_frames(cfg: DemoConfig) -> list[str]:
    """The real RGB-only frames the demo trains on (none without real training): the training part
    of :func:`~sneroadseg.workflows.real.real_splits`, at most ``cfg.real_frames``."""
    root = cfg.kitti_root()
    if not cfg.trains_on_real() or root is None:
        return []
    from ..kitti import KittiRoad
    from .real import real_splits

    return real_splits([f.name for f in KittiRoad(root)])[0][: cfg.real_frames]


def train_model(out: Path, train_root: Path, val_root: Path, cfg: DemoConfig):
    from .train import TrainConfig, train

    rgb_frames = real_training_frames(cfg)
    kitti = cfg.kitti_root() if rgb_frames else None
    run = out / "model"
    if run.exists():  # prepare_out() let it through: a previous demo's own run
        shutil.rmtree(run)
    tcfg = TrainConfig(data=str(train_root), val=str(val_root), size=cfg.input_size(), levels=cfg.levels,
                       epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, lr_step=cfg.lr_step,
                       lr_gamma=cfg.lr_gamma, patience=None, out=str(run), seed=cfg.seed, device="cpu",
                       in_memory=True, num_threads=cfg.num_threads, progress=cfg.progress,
                       normal_method=cfg.normal_method, normal_radius=cfg.normal_radius,
                       time_limit_s=cfg.train_time_limit_s, time_limit_ahead=True,
                       rgb_data=str(kitti) if kitti is not None else None, rgb_frames=rgb_frames or None,
                       normal_dropout=cfg.normal_dropout, appearance=cfg.appearance,
                       missing_normals=cfg.missing_normals, backbone=cfg.backbone, optimizer=cfg.optimizer,
                       schedule=cfg.schedule, weight_decay=cfg.weight_decay, encoder_lr=cfg.encoder_lr,
                       pretrained=cfg.pretrained if cfg.pretrained == "imagenet" else None,
                       normalize="imagenet" if cfg.pretrained == "imagenet" else "none")
    return train(tcfg)


def time_levels(model, size: tuple[int, int], runs: int, engines: list | None = None) -> list[float]:
    """Median seconds of one batch-1 forward per pruned level, at ``size`` (W, H), through the fastest
    of predict's CPU engines (torch, winograd, onnxruntime); ``engines``, a list, receives which per level."""
    from .evaluation import time_levels_fastest

    timed = time_levels_fastest(model, size, runs)
    if engines is not None:
        engines.extend(e for _, e in timed)
    return [t for t, _ in timed]


# --------------------------------------------------------------------------- figures


def _save(fig, path: Path, tight: bool = True) -> None:
    """``tight=False`` for a figure laid out before an axes that tight_layout cannot place was added."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    with sio.atomic_path(path, suffix=".png") as tmp:  # a full disk leaves no half-written figure
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")  # keeps a legend placed outside the axes
    plt.close(fig)


def figures(out: Path, ev: dict, times: list[float], n: int, level: int,
            overlay_threshold: str | float = "maxf") -> dict:
    """Write the report's figures; returns the Figure objects by file name (closed, for inspection)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from ..normals import normals_to_rgb
    from .predict import overlay, overlay_threshold_index

    figs = {}
    frames = ev["frames"][:n]
    fig, axes = plt.subplots(len(frames), 2, figsize=(9, 1.6 * len(frames) + 0.9), squeeze=False)
    for row, f in zip(axes, frames):
        row[0].imshow(f["nat"].rgb), row[1].imshow(np.asarray(normals_to_rgb(f["nat"].normals)))
        name = _frame_name(f["nat"])
        row[0].set_title(f"{name}: RGB", fontsize=8)
        row[1].set_title(f"{name}: normals ({ev.get('normals', 'sne_plus r=1')})", fontsize=8)
    for a in axes.ravel():
        a.axis("off")
    fig.tight_layout(rect=(0.0, 0.03, 0.9, 0.95))  # room for the colour key, the note and the title
    key = fig.add_axes((0.92, 0.78, 0.1, 0.16))   # colour key: the normals of a sphere facing the camera
    key.imshow(np.asarray(normals_to_rgb(_sphere_normals(64)))), key.axis("off")
    key.set_title("normal colours:\nsphere seen by\nthe camera", fontsize=7)
    fig.text(0.5, 0.0, "normal colour = 255 (1 + n) / 2 per channel: red = x (right), green = y (down), "
             "blue = z (forward, away from the camera); black: no depth", ha="center", fontsize=7)
    fig.suptitle("validation scenes: image and SNE+ normal input of the network", fontsize=9)
    _save(fig, out / "normals.png", tight=False)
    figs["normals.png"] = fig

    fig, axes = plt.subplots(len(frames), 1, figsize=(6, 1.6 * len(frames) + 0.9), squeeze=False)
    k, how = overlay_threshold_index(overlay_threshold, ev["perspective"][level - 1])
    for a, f in zip(axes[:, 0], frames):
        nat = f["nat"]
        a.imshow(overlay(nat.rgb, f["confs"][level - 1] >= k, nat.road, nat.valid))
        a.set_title(_frame_name(nat), fontsize=8)
        a.axis("off")
    fig.suptitle(f"level {level} on validation scenes at {how}", fontsize=9)
    fig.legend(handles=_overlay_handles(Patch), loc="lower center", ncol=3, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, -0.02))
    _save(fig, out / "overlays.png")
    figs["overlays.png"] = fig

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for a, space in zip(axes, ("perspective", "bev")):
        for lv, m in enumerate(ev[space], start=1):
            a.plot(100 * np.asarray(m.recall_curve), 100 * np.asarray(m.precision_curve),
                   label=f"level {lv} (MaxF {100 * m.maxf:.2f})")
        a.set_title(f"{'BEV' if space == 'bev' else 'perspective'} precision-recall")
        a.set_xlabel("recall (%)"), a.set_ylabel("precision (%)"), a.grid(alpha=0.3), a.legend(fontsize=7)
    _save(fig, out / "pr_curves.png")
    figs["pr_curves.png"] = fig

    levels = np.arange(1, len(times) + 1)
    fig, a = plt.subplots(figsize=(6, 3.8))
    a.plot(levels, [100 * m.maxf for m in ev["perspective"]], "o-", label="MaxF perspective")
    a.plot(levels, [100 * m.maxf for m in ev["bev"]], "s-", label="MaxF BEV")
    a.set_xlabel("network level L"), a.set_ylabel("validation MaxF (%)"), a.set_xticks(levels)
    a.grid(alpha=0.3)
    a.set_ylim(0, 100)   # from zero: a zoomed axis would magnify the differences between levels
    a.set_title("accuracy and CPU time per pruned level (validation scenes)", fontsize=9)
    b = a.twinx()
    bars = b.bar(levels, [1000 * t for t in times], alpha=0.25, color="grey", label="forward time (right axis)")
    b.set_ylabel("forward time, batch 1 (ms)"), b.set_ylim(0, None)
    a.set_zorder(b.get_zorder() + 1)  # lines in front of the timing bars
    a.patch.set_visible(False)
    # Below the axes, not over them: any corner can hide a level's point.
    lines, labels = a.get_legend_handles_labels()
    a.legend(lines + [bars], labels + [bars.get_label()], loc="upper center", bbox_to_anchor=(0.5, -0.2),
             ncol=3, fontsize=7, frameon=False)
    _save(fig, out / "levels.png")
    figs["levels.png"] = fig
    return figs


def _frame_name(nat) -> str:
    return nat.frame.name if getattr(nat, "frame", None) is not None else "frame"


def _sphere_normals(size: int) -> np.ndarray:
    """``size x size x 3`` normals of a sphere seen by the camera (x right, y down, facing it: nz < 0),
    0 outside it: the colour key of the normal maps."""
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, c)
    r2 = x * x + y * y
    n = np.stack([x, y, -np.sqrt(np.clip(1 - r2, 0, 1))], axis=-1).astype(np.float32)
    n[r2 > 1] = 0
    return n


def _overlay_handles(Patch) -> list:
    from .predict import FN_COLOUR, FP_COLOUR, TP_COLOUR

    return [Patch(color=np.asarray(c) / 255, label=t) for c, t in (
        (TP_COLOUR, "road found (TP)"), (FP_COLOUR, "false road (FP)"), (FN_COLOUR, "road missed (FN)"))]


# --------------------------------------------------------------------------- report


def real_figure(out: Path, real: dict, level: int, overlay_threshold="maxf") -> None:
    """``real_overlays.png``: the real RGB-D frames with TP green, FP blue, FN red at ``level``."""
    import matplotlib.pyplot as plt

    from .predict import overlay, overlay_threshold_index

    frames = real["rgbd"]["frames"]
    k, how = overlay_threshold_index(overlay_threshold, real["rgbd"]["perspective"][level - 1])
    fig, axes = plt.subplots(len(frames), 1, figsize=(7, 2.2 * len(frames) + 0.4), squeeze=False)
    for a, f in zip(axes[:, 0], frames):
        nat = f["nat"]
        a.imshow(overlay(nat.rgb, f["confs"][level - 1] >= k, nat.road, nat.valid))
        a.set_title(nat.frame.name, fontsize=8)
        a.axis("off")
    from matplotlib.patches import Patch

    fig.suptitle(f"real KITTI frames, level {level} at {how}", fontsize=9)
    fig.legend(handles=_overlay_handles(Patch), loc="lower center", ncol=3, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, -0.02))
    _save(fig, out / "real_overlays.png")
    plt.close(fig)


def real_table(real: dict) -> list[str]:
    """The report's lines on the real frames: per level, MaxF and AP in perspective and BEV."""
    n_rgbd, n_rgb = len(real["rgbd"]["frames"]), len(real["rgb"]["frames"])
    rows = []
    for lv, (p, b, q, c) in enumerate(zip(real["rgbd"]["perspective"], real["rgbd"]["bev"],
                                          real["rgb"]["perspective"], real["rgb"]["bev"]), start=1):
        rows.append(f"| {lv} | {100 * p.maxf:.2f} | {100 * b.maxf:.2f} | {100 * p.ap:.2f} | {100 * b.ap:.2f} | "
                    f"{100 * q.maxf:.2f} | {100 * c.maxf:.2f} |")
    return [
        "## Real KITTI road frames", "",
        f"The same model on {n_rgbd} real RGB-D frames (normals from their real depth; never trained on) and "
        f"{n_rgb} held-out real frames without depth (zero normals), at the network's input size. "
        "MaxF and AP in %, pixels pooled, KITTI metric.", "",
        "| level | RGB-D MaxF persp. | RGB-D MaxF BEV | RGB-D AP persp. | RGB-D AP BEV | RGB-only MaxF persp. | "
        "RGB-only MaxF BEV |", "| --- | --- | --- | --- | --- | --- | --- |", *rows, "",
        "![real](real_overlays.png)", ""]


def write_report(out: Path, cfg: DemoConfig, result, ev: dict, times: list[float], params: list[int],
                 macs: list[int], seconds: dict, engines: list[str] | None = None, real: dict | None = None) -> str:
    w, h = cfg.size
    rows = []
    for lv in range(len(times)):
        p, b = ev["perspective"][lv], ev["bev"][lv]
        rows.append(f"| {lv + 1} | {params[lv] / 1e6:.2f} | {macs[lv] / 1e9:.2f} | {100 * p.maxf:.2f} | "
                    f"{100 * p.ap:.2f} | {100 * b.maxf:.2f} | {100 * b.ap:.2f} | {1000 * times[lv]:.1f} | "
                    f"{engines[lv] if engines else 'torch'} |")
    n_real = len(real_training_frames(cfg))
    real_note = (f" and {n_real} real KITTI frames without depth (RGB-only" +
                 (f"; normals of the synthetic scenes dropped at random with p = {cfg.normal_dropout:g})"
                  if cfg.normal_dropout else ")")) if n_real else ""
    text = "\n".join([
        "# sneroadseg demo report", "",
        f"RoadSeg+ ({cfg.backbone}{' from ImageNet weights' if cfg.pretrained else ''}, {cfg.levels} levels, "
        f"deep supervision) trained on {cfg.n_train} synthetic "
        f"scenes{real_note} and validated on {cfg.n_val} other synthetic scenes, all at {w} x {h} "
        f"(seed {cfg.seed}).",
        f"{result.epochs_run} epochs, {optimiser_note(cfg)}, batch "
        f"{cfg.batch_size}; best level-{min(3, cfg.levels)} validation MaxF at epoch {result.best_epoch}.", "",
        "Each level is the pruned network (the mean of its first L heads). MaxF and AP in %, pixels pooled "
        "over the validation scenes; BEV is the KITTI bird's-eye view (0.05 m cells). Perspective counts "
        "image pixels, so the near road, which fills the lower image, dominates it; BEV counts 0.05 m cells "
        "of road area up to 46 m ahead, where a far image row covers metres of road, so the far road and the "
        "road's edges, which the network sees in few pixels at this input size, weigh much more there: "
        "that is why BEV MaxF lies below perspective MaxF. Time: median CPU "
        f"forward pass, batch 1, {w} x {h}, {torch.get_num_threads()} threads, through the fastest of "
        "`predict`'s engines (PyTorch, winograd or onnxruntime), named per level.", "",
        "| level | params (M) | MACs (G) | MaxF persp. | AP persp. | MaxF BEV | AP BEV | time (ms) | engine |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |", *rows, "",
        "Wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()) + ".", "",
        "![normals](normals.png)", "", "![overlays](overlays.png)", "", "![pr](pr_curves.png)", "",
        "![levels](levels.png)", "", "![training](model/curves.png)", "",
        "Files: `model/best.pt` (checkpoint), `model/log.csv` (per-epoch log), `data/` (the scenes).", "",
        "Level trade-off on this model: `bench/roadseg_levels.py --checkpoint " + str(out / "model/best.pt") +
        " --data " + str(out / "data/validation") + "`.", ""])
    lv3 = min(3, len(times)) - 1
    cut = cut_short_note(cfg, result)
    threads = sorted(set(result.threads)) or [torch.get_num_threads()]
    text = text.replace("# sneroadseg demo report\n\n", "# sneroadseg demo report\n\n" + (
        f"**{cut[0].upper() + cut[1:]}.**\n\n" if cut else ""), 1)
    how = (f"the free cores of {usable_cores()}, chosen before each epoch" if cfg.num_threads == "auto"
           else "as set")
    text += (f"Torch threads per training epoch: {'/'.join(map(str, threads))} ({how}). "
             f"Disk: {folder_mb(out):.0f} MB in {out} (`model/best.pt` weights, `model/last.pt` weights "
             "and optimizer state for `sneroadseg train --resume`, the scenes).\n")
    if real:
        text += "\n" + "\n".join(real_table(real))
    sio.write_text(out / "report.md", text)
    real_note = "" if not real else (
        f"; real RGB-D frames {100 * real['rgbd']['perspective'][lv3].maxf:.1f} % perspective, "
        f"{100 * real['rgbd']['bev'][lv3].maxf:.1f} % BEV")
    return (f"demo: level {lv3 + 1} validation MaxF {100 * ev['perspective'][lv3].maxf:.2f} % perspective, "
            f"{100 * ev['bev'][lv3].maxf:.2f} % BEV{real_note}; levels 1..{len(times)} perspective MaxF " +
            " / ".join(f"{100 * m.maxf:.1f}" for m in ev["perspective"]) +
            (f"; {cut}" if cut else f"; {result.epochs_run} epochs") +
            f"; total {sum(seconds.values()):.0f} s; report in {out / 'report.md'}")


def optimiser_note(cfg: DemoConfig) -> str:
    """The optimiser and schedule in words, for the report."""
    name = "SGD" if cfg.optimizer == "sgd" else "AdamW"
    lr = f"lr {cfg.lr:g}" + (f" (encoders {cfg.encoder_lr:g})" if cfg.encoder_lr is not None else "")
    if cfg.schedule == "cosine":
        return f"{name} {lr}, cosine schedule"
    return f"{name} {lr} (x{cfg.lr_gamma} every {cfg.lr_step} epochs)"


def cut_short_note(cfg: DemoConfig, result) -> str:
    """'' for a complete training, else what the time limit cut and what a full run reaches."""
    if not result.time_limited:
        return ""
    note = (f"training cut short by the {cfg.train_time_limit_s:.0f} s time limit: {result.epochs_run} of "
            f"{result.epochs_planned} epochs ran (the CPU is slower or busier than the recipe assumes)")
    if cfg.expected_maxf is not None:
        note += f"; a full run reaches about {100 * cfg.expected_maxf:.0f} % level-3 MaxF"
    return note


def folder_mb(path: Path) -> float:
    """Size of the files under ``path`` in MB (10^6 bytes)."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file()) / 1e6


def usable_cores() -> int:
    from .threads import usable_cores as n

    return n()


#: Written into the report folder when a demo starts: a folder holding it is
#: the demo's own, whose ``data/`` and ``model/`` a later demo may replace.
MARKER = ".sneroadseg-demo"
#: What a demo creates in its folder (the only names it ever replaces or deletes).
DEMO_SUBFOLDERS = ("data", "model", "real")
#: The files a demo writes at the top of its folder (replaced by the next demo run in a demo folder).
DEMO_FILES = ("report.md", "normals.png", "overlays.png", "pr_curves.png", "levels.png", "real_overlays.png")


def prepare_out(out: str | Path, overwrite: bool = False) -> Path:
    """Check that the demo may write into ``out`` and mark it as a demo folder.

    ``out`` may be new, empty, or a previous demo's folder (it holds
    :data:`MARKER`): the demo then replaces its own ``data/``, ``model/``,
    report and figures. Any other non-empty folder is refused
    (``ValueError``) unless ``overwrite``, and even then nothing of the
    user's is replaced or deleted: a folder that already holds one of the
    names the demo writes (:data:`DEMO_SUBFOLDERS`, :data:`DEMO_FILES`) is
    refused instead; the other files stay as they are.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder")
    if out.is_dir() and not (out / MARKER).is_file():
        entries = sorted(p.name for p in out.iterdir())
        if entries and not overwrite:
            raise ValueError(f"{out}: the folder is not empty and is not a previous demo output "
                             f"(no {MARKER} in it); choose another --out or pass --overwrite")
        mine = [n + "/" for n in DEMO_SUBFOLDERS if (out / n).exists()]
        mine += [n for n in DEMO_FILES if (out / n).exists() or (out / n).is_symlink()]
        if mine:
            raise ValueError(f"{out}: holds {', '.join(mine)} that the demo did not create; "
                             "it would have to replace them: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    sio.write_text(out / MARKER, "sneroadseg demo output: data/, model/ and real/ are replaced by the next demo run\n")
    return out


def run_demo(out: str | Path = "demo_report", cfg: DemoConfig | None = None, overwrite: bool = False) -> str:
    """Run the whole demo into ``out``; returns the printed summary.

    ``out`` must be new, empty or a previous demo's folder unless
    ``overwrite`` (see :func:`prepare_out`); nothing the demo did not create
    is ever deleted.
    """
    from ..model import count_macs, count_parameters
    from ..model.checkpoint import model_from_checkpoint

    cfg = cfg or DemoConfig()
    if cfg.uses_pretrained():
        cfg = cfg.pretrained_recipe()
    else:
        cfg = replace(cfg, pretrained=None)
    if cfg.trains_on_real():
        cfg = cfg.for_real_frames()
    from .._checks import check_threads

    n_threads = 0 if cfg.num_threads == "auto" else check_threads(cfg.num_threads, "num_threads")
    if n_threads > 0:
        torch.set_num_threads(n_threads)
    out = prepare_out(out, overwrite)
    seconds = {}
    t0 = time.perf_counter()
    train_root, val_root = render_sets(out, cfg)
    seconds["rendering"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = train_model(out, train_root, val_root, cfg)
    seconds["training"] = time.perf_counter() - t0
    # The normals cache only speeds up a second run on the same scenes, which the
    # demo never makes (it renders afresh): 12 MB that nobody reads again.
    shutil.rmtree(out / "model" / "normals_cache", ignore_errors=True)
    t0 = time.perf_counter()
    if cfg.num_threads == "auto":
        from .threads import auto_threads

        torch.set_num_threads(auto_threads())
    model = model_from_checkpoint(out / "model" / "best.pt")
    from ..normals import NormalChoice

    ev = evaluate_levels(model, val_root, cfg.input_size(), NormalChoice(cfg.normal_method, cfg.normal_radius))
    engines: list[str] = []
    times = time_levels(model, cfg.input_size(), cfg.timing_runs, engines)
    w, h = cfg.size
    params = [count_parameters(model, levels=lv) for lv in range(1, model.levels + 1)]
    macs = [count_macs(model, levels=lv, size=(w, h)) for lv in range(1, model.levels + 1)]
    figures(out, ev, times, cfg.figure_frames, min(3, model.levels), cfg.overlay_threshold)
    real = None
    kitti = cfg.kitti_root()
    if kitti is not None:
        from .real import score_real

        real = score_real(model, kitti, out / "real", cfg.input_size(),
                          NormalChoice(cfg.normal_method, cfg.normal_radius))
        real_figure(out, real, min(3, model.levels), cfg.overlay_threshold)
        # The test root only links the real files (and holds one densified scan): nobody reads it again.
        shutil.rmtree(out / "real", ignore_errors=True)
    seconds["evaluation"] = time.perf_counter() - t0
    return write_report(out, cfg, result, ev, times, params, macs, seconds, engines, real)
