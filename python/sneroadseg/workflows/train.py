"""Training RoadSeg+: deep-supervision loss, SGD schedule, validation MaxF, checkpoints, DDP.

One call, :func:`train`, runs a whole training: it builds the datasets
(:class:`sneroadseg.workflows.data.RoadDataset`), the model
(:class:`sneroadseg.model.RoadSegPlus`), SGD with momentum and a step
learning-rate schedule (the paper's defaults), and then per epoch

1. trains on every batch with ``L = sum_i alpha_i CE(Y_i, label)`` over
   valid pixels (one term per head),
2. validates every level (the running mean of the heads' road softmax,
   which is exactly what the pruned networks output) and computes
   perspective MaxF at the network's input size with
   :class:`sneroadseg.kitti.Accumulator`,
3. writes ``best.pt`` (when the monitored level improved) and ``last.pt``
   atomically, then ``log.csv`` and ``curves.png``.

A killed run loses at most the epoch in progress: ``resume=True`` restarts
from ``last.pt`` with the optimizer, scheduler, epoch, RNG state, best score
and history. Data order and augmentation are functions of (seed, epoch,
index), so a resumed run continues exactly as the uninterrupted one would.

Under ``torchrun`` (``WORLD_SIZE > 1``) the model is wrapped in
DistributedDataParallel (gloo on CPU, nccl on GPU), every rank trains on its
DistributedSampler shard, and rank 0 alone validates and writes files.

>>> from sneroadseg.workflows.train import TrainConfig, train
>>> cfg = TrainConfig(data="demo_report/data/train", epochs=2, size=(320, 96))  # doctest: +SKIP
>>> result = train(cfg)                                                         # doctest: +SKIP
>>> result.best_maxf                                                            # doctest: +SKIP
0.93...
"""
from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from tqdm import tqdm

from .._lock import LOCK_NAME as _LOCK_NAME
from .._lock import lock_folder
from ..io import atomic_path, remove_stale_temps
from ..model.inference import level_probabilities, to_confidence_u8
from ..model.roadseg import MISSING_NORMALS, RoadSegPlus, check_levels
from ..normals.choice import NormalChoice
from ..progress import progress_bar
from .appearance import BorrowAppearance
from .data import Augment, MixedDataset, RoadDataset, split_frames
from .device import resolve_device


@dataclass
class TrainConfig:
    """Everything one training run needs; the defaults are the paper's where it has one."""

    data: str                                   # KITTI-layout training root
    val: str | None = None                      # separate validation root; else split ``data``
    split: str = "training"
    val_fraction: float = 0.2                   # used without ``val``
    backbone: str = "resnet18"
    levels: int = 5
    normalize: str = "none"                     # "imagenet" with ImageNet weights
    pretrained: str | None = None               # ImageNet weights for both encoders: "imagenet" (the
                                                # backbone's own, encoders.imagenet_weights_path; a ResNet
                                                # file is downloaded once) or a local state dict file
    size: tuple[int, int] | None = None         # (W, H); None = first frame's, rounded to /32
    epochs: int = 100
    batch_size: int = 2
    lr: float = 1e-3
    momentum: float = 0.9                       # SGD only
    weight_decay: float = 5e-4
    lr_step: int = 25                           # schedule "step": lr x lr_gamma every lr_step epochs
    lr_gamma: float = 0.9
    optimizer: str = "sgd"                      # "sgd" (momentum, L2 decay) or "adamw" (decoupled decay)
    schedule: str = "step"                      # "step" (above) or "cosine" (lr to 0 over ``epochs``)
    encoder_lr: float | None = None             # the two encoders' lr (pretrained ones learn slower); None = lr
    grad_clip: float | None = None              # largest gradient norm per step (None = no clipping)
    loss_weights: Sequence[float] | None = None  # alpha_1..alpha_L, default all 1
    val_level: int | None = None                # level whose MaxF picks best.pt; None = min(3, levels)
    patience: int | None = 20                   # epochs without improvement before stopping
    out: str = "runs/roadseg"
    resume: bool = False
    seed: int = 0
    device: str = "auto"                        # "cpu", "cuda", "cuda:1", "auto"
    workers: int = 0
    augment: bool = True
    cache_dir: str | None = None                # normals cache; None = <out>/normals_cache
    in_memory: bool = False                     # keep resized samples in RAM (small sets)
    num_threads: int | str = 0                  # torch CPU threads; 0 = torch's default; "auto" = the
                                                # free cores, chosen again before every epoch (threads.py)
    progress: bool = True
    time_limit_s: float | None = None           # stop after the epoch that passes this wall time
    time_limit_ahead: bool = False              # ... or before an epoch that would end past it (by the
                                                # slowest of the last 3 epochs), or during one (by its
                                                # slowest step): the limit then bounds the run
    frames: Sequence[str] | None = None         # only these frames of ``data`` (and ``val``); None = all
    skip_missing_depth: bool = False            # leave out frames without depth (else an error)
    normal_method: str = "sne_plus"             # estimator of the normal input (recorded in checkpoints)
    normal_radius: int = 1
    rgb_data: str | None = None                 # a KITTI root whose frames join training; those without
                                                # depth as RGB-only samples (zero normals)
    rgb_frames: Sequence[str] | None = None     # only these frames of ``rgb_data``; None = all
    val_frames: Sequence[str] | None = None     # only these frames of ``val``
    val_rgb_only: bool = False                  # keep ``val`` frames without depth, with zero normals
    normal_dropout: float = 0.0                 # chance that a training sample's normals are zeroed
    missing_normals: str = "zeros"              # RoadSegPlus(missing_normals=...): "skip" leaves samples
                                                # without normals out of the normal stream
    appearance: str = "basic"                   # photometric augmentation: "basic" (flip + jitter) or
                                                # "camera" (+ white balance, sensor noise, blur)
    real_appearance: float = 0.0                # chance that a training sample of ``data`` takes its colours
                                                # from a real frame of ``rgb_data`` (workflows/appearance.py)
    zoom: float = 0.0                           # random zoom crops up to 1 + zoom (Augment.zoom); 0 = none
    allow_changes: bool = False                 # resume may change RESUME_TERMS (applied and recorded)
    allow_val_overlap: bool = False             # validation frames may also be training frames

    def resolved_weights(self) -> list[float]:
        check_levels(self.levels)  # before anything is sized by it
        w = [1.0] * self.levels if self.loss_weights is None else [float(a) for a in self.loss_weights]
        if len(w) != self.levels:
            raise ValueError(f"loss_weights has {len(w)} values but the model has {self.levels} levels")
        if any(not np.isfinite(a) or a < 0 for a in w) or sum(w) <= 0:
            raise ValueError(f"loss_weights must be finite, >= 0 and not all 0, got {w}")
        return w

    def resolved_val_level(self) -> int:
        lv = min(3, self.levels) if self.val_level is None else int(self.val_level)
        if not 1 <= lv <= self.levels:
            raise ValueError(f"val_level must be in 1..{self.levels}, got {lv}")
        return lv


@dataclass
class TrainResult:
    best_maxf: float
    best_epoch: int
    epochs_run: int
    out: Path
    model: torch.nn.Module                      # the model after the last epoch (unwrapped)
    history: list[dict] = field(default_factory=list)
    epochs_planned: int = 0                     # the configured number of epochs
    time_limited: bool = False                  # True when time_limit_s ended training before epochs_planned
    threads: list[int] = field(default_factory=list)  # torch threads of each epoch run here
    skipped: list[str] = field(default_factory=list)  # frames left out for want of depth


# --------------------------------------------------------------------------- loss


def deep_supervision_loss(logits: Sequence[torch.Tensor], label: torch.Tensor, valid: torch.Tensor,
                          weights: Sequence[float]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``sum_i w_i CE(Y_i, label)`` averaged over valid pixels; also each head's CE.

    Args:
        logits: L tensors B x 2 x H x W (heads Y_1..Y_L).
        label: B x H x W int64 in {0, 1}.
        valid: B x H x W bool; invalid pixels do not count.
        weights: L non-negative floats.

    A batch without valid pixels gives a zero loss that still has a graph.

    >>> y = [torch.zeros(1, 2, 2, 2)]
    >>> total, heads = deep_supervision_loss(y, torch.ones(1, 2, 2, dtype=torch.long),
    ...                                      torch.ones(1, 2, 2, dtype=torch.bool), [1.0])
    >>> round(total.item(), 4)  # ln 2: both classes equally likely
    0.6931
    """
    if len(logits) != len(weights):
        raise ValueError(f"got {len(logits)} heads but {len(weights)} loss weights")
    if label.shape != valid.shape or label.ndim != 3:
        raise ValueError(f"label {tuple(label.shape)} and valid {tuple(valid.shape)} must both be B x H x W")
    mask = valid.to(logits[0].dtype)
    denom = mask.sum().clamp_min(1.0)
    per_head = []
    for y in logits:
        if y.shape[0] != label.shape[0] or y.shape[2:] != label.shape[1:] or y.shape[1] != 2:
            raise ValueError(f"head output {tuple(y.shape)} does not match label {tuple(label.shape)}")
        ce = F.cross_entropy(y, label, reduction="none")
        per_head.append((ce * mask).sum() / denom)
    # Summed head by head from a zero (the bits of Python's sum from 0), a tensor also without heads.
    zero = torch.zeros((), dtype=mask.dtype, device=mask.device)
    total = sum((w * h for w, h in zip(weights, per_head)), zero)
    return total, per_head


# --------------------------------------------------------------------------- validation


@torch.no_grad()
def validate(model: torch.nn.Module, dataset: RoadDataset, device: torch.device, batch_size: int = 2,
             progress: bool = False) -> list:
    """Perspective metrics (``kitti.Metrics``) per level on ``dataset``, at its input size.

    Probabilities are quantised to 8 bits first, like the PNGs ``predict``
    writes, so the numbers match ``sneroadseg evaluate`` on the same size.
    """
    from ..kitti import Accumulator

    was_training = model.training
    model.eval()
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    accs: list[Accumulator] = []
    for batch in progress_bar(loader, desc="validate", leave=False, enabled=progress):
        logits = model(batch["rgb"].to(device), batch["normals"].to(device))
        probs = level_probabilities(logits)
        accs = accs or [Accumulator() for _ in probs]
        label, valid = batch["label"].numpy().astype(bool), batch["valid"].numpy()
        for acc, p in zip(accs, probs):
            acc.add(to_confidence_u8(p), label, valid)  # the whole batch at once
    model.train(was_training)
    return [a.result() for a in accs]


# --------------------------------------------------------------------------- files


def _atomic_bytes(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def write_log_csv(path: Path, history: list[dict]) -> None:
    """``log.csv``: one row per epoch (epoch, loss, loss per head, val MaxF per level, lr, time)."""
    if not history:
        return
    keys = list(history[0])
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for row in history:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    _atomic_bytes(path, buf.getvalue().encode())


def plot_curves(path: Path, history: list[dict]):
    """``curves.png``: training loss (total and per head) and validation MaxF per level.

    Every epoch is a marker (a one-epoch run is a visible point, not an empty
    panel) and the epoch axis has integer ticks. Returns the (closed) Figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    ep = [r["epoch"] for r in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(ep, [r["loss"] for r in history], "k-", lw=2, marker="o", ms=4, label="total")
    for k in [k for k in history[0] if k.startswith("loss_y")]:
        a.plot(ep, [r[k] for r in history], lw=1, marker=".", label=k[5:].upper())
    a.set_xlabel("epoch"), a.set_ylabel("training loss"), a.set_yscale("log"), a.legend(fontsize=7)
    for k in [k for k in history[0] if k.startswith("val_maxf_l")]:
        b.plot(ep, [100 * r[k] for r in history], marker=".", label=f"level {k[-1]}")
    b.set_xlabel("epoch"), b.set_ylabel("validation MaxF (%, perspective)"), b.legend(fontsize=7)
    b.grid(alpha=0.3), a.grid(alpha=0.3)
    a.set_title("training loss per head", fontsize=9)
    b.set_title("validation MaxF per level (perspective)", fontsize=9), b.set_ylim(0, 100)
    for ax in (a, b):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
        if len(ep) == 1:  # one point: half an epoch either side instead of a degenerate range
            ax.set_xlim(ep[0] - 0.5, ep[0] + 0.5)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    _atomic_bytes(path, buf.getvalue())
    return fig


# --------------------------------------------------------------------------- setup


def _init_distributed(device: torch.device) -> tuple[int, int]:
    """(rank, world size); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size()


#: Photometric augmentation presets (TrainConfig.appearance).
APPEARANCE = {
    "basic": {},
    "camera": {"brightness": 0.3, "contrast": 0.3, "saturation": 0.3, "colour": 0.08, "noise": 0.02,
               "blur": 0.3},
}


def _augment(cfg: TrainConfig) -> Augment | bool:
    if cfg.appearance not in APPEARANCE:
        raise ValueError(f"appearance must be one of {', '.join(APPEARANCE)}, got {cfg.appearance!r}")
    if not 0.0 <= cfg.normal_dropout <= 1.0:
        raise ValueError(f"normal_dropout must be in [0, 1], got {cfg.normal_dropout}")
    if not cfg.augment:
        return False
    return Augment(normal_dropout=cfg.normal_dropout, zoom=cfg.zoom, **APPEARANCE[cfg.appearance])


def build_datasets(cfg: TrainConfig) -> tuple[RoadDataset | MixedDataset, RoadDataset]:
    """Training and validation datasets: ``cfg.val`` if given, else a split of ``cfg.data``; the
    frames of ``cfg.rgb_data`` join the training set."""
    cache = cfg.cache_dir or str(Path(cfg.out) / "normals_cache")
    common: dict[str, Any] = dict(split=cfg.split, size=cfg.size, cache_dir=cache, seed=cfg.seed,
                                  in_memory=cfg.in_memory, skip_missing_depth=cfg.skip_missing_depth,
                                  normals=NormalChoice(cfg.normal_method, cfg.normal_radius))
    frames = list(cfg.frames) if cfg.frames is not None else None
    augment = _augment(cfg)
    train_ds: RoadDataset | MixedDataset
    if cfg.val:
        train_ds = RoadDataset(cfg.data, augment=augment, frames=frames, **common)
        common["size"] = train_ds.size
        val_frames = list(cfg.val_frames) if cfg.val_frames is not None else None
        val_opts = {"rgb_only": True, "skip_missing_depth": False} if cfg.val_rgb_only else {}
        val_ds = RoadDataset(cfg.val, **{**common, **val_opts}, frames=val_frames)
    else:
        everything = RoadDataset(cfg.data, frames=frames, **common)
        names = everything.names
        tr, va = split_frames(names, cfg.val_fraction, cfg.seed)
        if not tr or not va:
            raise ValueError(f"{cfg.data}: {len(names)} frames cannot be split into training and "
                             f"validation (val_fraction {cfg.val_fraction}); pass --val ROOT")
        train_ds = RoadDataset(cfg.data, frames=tr, augment=augment, **common)
        train_ds.skipped = everything.skipped
        common["size"] = train_ds.size
        val_ds = RoadDataset(cfg.data, frames=va, **common)
    if cfg.rgb_data:
        rgb_frames = list(cfg.rgb_frames) if cfg.rgb_frames is not None else None
        rgb = RoadDataset(cfg.rgb_data, frames=rgb_frames, augment=augment,
                          **{**common, "rgb_only": True, "skip_missing_depth": False})
        if cfg.real_appearance:
            train_ds.borrow = BorrowAppearance(rgb, cfg.real_appearance)
        train_ds = MixedDataset(train_ds, rgb)
    if not any(f.gt is not None for f in val_ds.frames):
        raise ValueError(f"{cfg.val or cfg.data}: the validation frames have no ground truth (gt_image_2)")
    if not cfg.allow_val_overlap:
        check_val_overlap(train_ds, val_ds, cfg.val or cfg.data)
    return train_ds, val_ds


def _frame_key(frame) -> str:
    """A frame's identity: the real path of its image (a root reached by two names is one root)."""
    return os.path.realpath(frame.image if frame.image is not None else frame.name)


def check_val_overlap(train_ds: RoadDataset | MixedDataset, val_ds: RoadDataset, val_root: str) -> None:
    """``ValueError`` when a validation frame is also a training frame (the same image file).

    Such a frame makes the validation MaxF, and the choice of ``best.pt``,
    partly a score on training data: ``--val`` naming the ``--data`` root,
    ``--val-frames`` that overlap ``--frames``, ``--rgb-data`` holding the
    validation frames. ``TrainConfig.allow_val_overlap`` (``--allow-val-overlap``)
    accepts it.
    """
    val = {_frame_key(f): f.name for f in val_ds.frames}
    parts = train_ds.parts if isinstance(train_ds, MixedDataset) else [train_ds]
    for option, part in zip(("--data", "--rgb-data"), parts):
        shared = sorted({val[k] for k in map(_frame_key, part.frames) if k in val})
        if shared:
            raise ValueError(f"{val_root}: {len(shared)} of the {len(val)} validation frames are also training "
                             f"frames of {option} {part.root} (e.g. {shared[0]}): validation would score frames "
                             "the network learns from; use disjoint roots or --frames/--val-frames, or pass "
                             "--allow-val-overlap")


def _epoch_order(n: int, seed: int, epoch: int) -> list[int]:
    g = torch.Generator().manual_seed(seed * 100003 + epoch)
    return torch.randperm(n, generator=g).tolist()


def _train_loader(ds: RoadDataset | MixedDataset, cfg: TrainConfig, epoch: int,
                  world: int) -> torch.utils.data.DataLoader:
    ds.set_epoch(epoch)
    sampler: torch.utils.data.Sampler[int] | list[int]
    if world > 1:
        shard: torch.utils.data.distributed.DistributedSampler[int] = \
            torch.utils.data.distributed.DistributedSampler(ds, shuffle=True, seed=cfg.seed)
        shard.set_epoch(epoch)
        sampler = shard
    else:
        sampler = _epoch_order(len(ds), cfg.seed, epoch)
    return torch.utils.data.DataLoader(ds, batch_size=cfg.batch_size, sampler=sampler,
                                       num_workers=cfg.workers, persistent_workers=False)


# --------------------------------------------------------------------------- training


def _average_bn_statistics(model: torch.nn.Module, world: int) -> None:
    """Average BN running statistics over the ranks.

    DDP keeps the parameters identical, but each rank's last forward pass
    updates its running mean/var with its own batch; averaging makes the
    ranks' state dicts identical and uses every rank's data.
    """
    for mod in model.modules():
        if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm) and mod.track_running_stats:
            for buf in (mod.running_mean, mod.running_var):
                assert buf is not None  # kept: track_running_stats
                dist.all_reduce(buf)
                buf.div_(world)


#: Files a run writes into its folder (their stale temporary copies are removed when a run starts).
RUN_FILES = ("best.pt", "last.pt", "log.csv", "curves.png")
#: Lock file of a run folder: one training (or synth) writes into a folder at a time (removed when released).
LOCK_NAME = _LOCK_NAME


#: Largest learning rate, weight decay and decay factor accepted (TrainConfig.lr, .weight_decay,
#: .lr_gamma): torch's float32 step arithmetic overflows (a RuntimeError) far before float64 does.
LIMITS = {"lr": 1e9, "weight_decay": 1e3, "lr_gamma": 1.0}


class TrainingDiverged(ValueError):
    """The loss or the weights became NaN or infinite; nothing of that epoch was saved."""


@contextlib.contextmanager
def lock_run_dir(out: Path) -> Iterator[None]:
    """Hold the exclusive lock of ``out`` (:func:`sneroadseg._lock.lock_folder`; the folder is created).

    A second run into the same folder fails at once instead of mixing its
    checkpoints and log with the first one's. The lock ends with the process,
    so a killed run never leaves the folder locked; the lock file is removed
    when the run ends.
    """
    with lock_folder(out, "training"):
        yield


def _check_run_dir(out: Path, resume: bool) -> None:
    last = out / "last.pt"
    if resume and not last.is_file():
        raise FileNotFoundError(f"{last}: nothing to resume (no last.pt in {out})")
    if not resume and last.is_file():
        raise ValueError(f"{out} already holds a run (last.pt); pass --resume to continue it "
                         f"or choose another --out")


#: What a resumed run keeps (TrainConfig fields): the data and its split, the seed (split, data order,
#: augmentation) and the optimisation terms that last.pt carries (the optimizer's and scheduler's
#: state, the model's input normalisation). A resume that gives other values is refused unless
#: ``allow_changes``; then they are applied and recorded (``extra["changes"]``).
RESUME_TERMS = ("data", "val", "split", "val_fraction", "frames", "val_frames", "rgb_data", "rgb_frames",
                "seed", "lr", "momentum", "weight_decay", "lr_step", "lr_gamma", "normalize", "optimizer",
                "schedule", "encoder_lr")
#: Resume terms no resume may change (the optimizer's and scheduler's saved state are of their kind).
FIXED_TERMS = ("optimizer", "schedule")
OPTIMIZERS = ("sgd", "adamw")
SCHEDULES = ("step", "cosine")
#: The terms that choose the validation frames (a change starts best.pt's choice afresh).
SPLIT_TERMS = ("data", "val", "split", "val_fraction", "frames", "val_frames", "seed")
_ROOTS = ("data", "val", "rgb_data")


def _roots(cfg: TrainConfig) -> dict:
    return {k: os.path.abspath(getattr(cfg, k)) for k in _ROOTS if getattr(cfg, k)}


def _term(config: dict, roots: dict, name: str):
    """The value of resume term ``name`` in a (recorded) train_config, roots as absolute paths."""
    v = config.get(name)
    if name in _ROOTS and v is not None:
        return roots.get(name) or os.path.abspath(v)
    return list(v) if isinstance(v, (tuple, list)) else v


def _show(v) -> str:
    if v is None:
        return "(none)"
    if isinstance(v, list):
        return ",".join(map(str, v))
    return repr(v) if isinstance(v, float) else str(v)


def resume_changes(cfg: TrainConfig, extra: dict) -> list[tuple[str, object, object]]:
    """``(term, recorded, given)`` for every :data:`RESUME_TERMS` entry that ``cfg`` changes.

    Terms a checkpoint does not record (older versions) are not compared.
    """
    was_cfg = extra.get("train_config")
    if not isinstance(was_cfg, dict):
        return []
    roots = extra.get("roots")
    was_roots = roots if isinstance(roots, dict) else {}
    now_cfg = {k: getattr(cfg, k) for k in RESUME_TERMS}
    changes = []
    for name in RESUME_TERMS:
        if name not in was_cfg:
            continue
        was, now = _term(was_cfg, was_roots, name), _term(now_cfg, _roots(cfg), name)
        if was != now:
            changes.append((name, was, now))
    return changes


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_fixed_terms(changes, cfg: TrainConfig) -> None:
    """ValueError when a resume changes what the saved optimizer state fixes: its kind, the
    schedule's kind, or the number of parameter groups (``encoder_lr`` set or unset)."""
    fixed = sorted({n for n, _, _ in changes} & set(FIXED_TERMS))
    was_enc = next((was for n, was, _ in changes if n == "encoder_lr"), cfg.encoder_lr)
    if (was_enc is None) != (cfg.encoder_lr is None):
        fixed.append("encoder_lr set or unset")
    if fixed:
        raise ValueError(f"a resumed run keeps its {' and '.join(fixed)} (last.pt holds the optimizer's state "
                         "of that kind); start a new run in another --out instead")


def _apply_changes(changes, cfg: TrainConfig, model, opt: torch.optim.Optimizer, sched) -> None:
    """Make a resumed run use the changed optimisation terms (the data terms act through the datasets)."""
    names = {n for n, _, _ in changes}
    new = {n: v for n, _, v in changes}
    if "normalize" in new:
        model.normalize = new["normalize"]
    if isinstance(sched, torch.optim.lr_scheduler.StepLR):
        if "lr_step" in new:
            sched.step_size = int(new["lr_step"])
        if "lr_gamma" in new:
            sched.gamma = float(new["lr_gamma"])
    if names & {"lr", "encoder_lr"}:
        sched.base_lrs = _group_rates(cfg)
    for group, base in zip(opt.param_groups, sched.base_lrs):
        if names & {"lr", "encoder_lr"}:
            group["initial_lr"] = base
        if names & {"lr", "encoder_lr", "lr_step", "lr_gamma"}:
            group["lr"] = base * _schedule_factor(sched)
        for term in ("momentum", "weight_decay"):
            if term in new and term in group:
                group[term] = float(new[term])


def param_groups(model: RoadSegPlus, cfg: TrainConfig) -> list[dict]:
    """The optimizer's parameter groups: one (all at ``lr``), or with ``encoder_lr`` the decoder
    and heads at ``lr`` (the first group, whose rate log.csv records) and the two encoders at
    ``encoder_lr``."""
    rates = _group_rates(cfg)
    if len(rates) == 1:
        return [{"params": list(model.parameters()), "lr": rates[0]}]
    named = list(model.named_parameters())
    enc = [p for n, p in named if n.startswith(("rgb_encoder.", "normal_encoder."))]
    rest = [p for n, p in named if not n.startswith(("rgb_encoder.", "normal_encoder."))]
    return [{"params": rest, "lr": rates[0]}, {"params": enc, "lr": rates[1]}]


def _group_rates(cfg: TrainConfig) -> list[float]:
    """The base learning rate of each group of :func:`param_groups`, in its order."""
    return [float(cfg.lr)] if cfg.encoder_lr is None else [float(cfg.lr), float(cfg.encoder_lr)]


def make_optimizer(model: RoadSegPlus, cfg: TrainConfig):
    """``(optimizer, per-epoch scheduler)`` as ``cfg`` asks."""
    groups = param_groups(model, cfg)
    if cfg.optimizer == "adamw":
        opt: torch.optim.Optimizer = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    else:
        opt = torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    sched: torch.optim.lr_scheduler.LRScheduler
    if cfg.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    else:
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step, gamma=cfg.lr_gamma)
    return opt, sched


def _schedule_factor(sched) -> float:
    """The schedule's lr factor at its current epoch (closed form)."""
    if isinstance(sched, torch.optim.lr_scheduler.CosineAnnealingLR):
        return 0.5 * (1.0 + math.cos(math.pi * min(sched.last_epoch, sched.T_max) / sched.T_max))
    return sched.gamma ** (sched.last_epoch // sched.step_size)


def _extra(cfg: TrainConfig, size: tuple[int, int], state: dict, model=None, resumed_from: dict | None = None,
           val_names: Sequence[str] = ()) -> dict:
    cfg_dict = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    cfg_dict["loss_weights"] = cfg.resolved_weights()
    normalize = model.normalize if model is not None else cfg.normalize  # what the model applies
    cfg_dict["normalize"] = normalize
    if resumed_from is not None and "pretrained" in resumed_from:
        cfg_dict["pretrained"] = resumed_from["pretrained"]  # a resume starts from last.pt, not these weights
    return {
        "input_size": [int(size[0]), int(size[1])],
        "normalize": normalize,
        "seed": cfg.seed,
        "val_level": cfg.resolved_val_level(),
        "train_config": cfg_dict,
        "roots": _roots(cfg),
        "val_frames_used": list(val_names),
        "normals": NormalChoice(cfg.normal_method, cfg.normal_radius).to_record(),
        "torch_rng": torch.get_rng_state(),
        **state,
    }


@contextlib.contextmanager
def deferred_sigint() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back while the block runs, then raise ``KeyboardInterrupt`` if one came.

    Around the epoch's checkpoint, log and plot writes: torch.save turns an
    interrupt inside its writer into a ``RuntimeError`` ("unexpected pos")
    and leaves a partial file; deferred, the files are complete and the run
    then stops as on any other Ctrl-C. Outside the main thread (where no
    signal handler can be set) the block runs as it is.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got:
        if old is signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGINT)
        elif callable(old):
            old(signal.SIGINT, None)
        elif old is None:
            raise KeyboardInterrupt


def _is_out_of_memory(exc: BaseException) -> bool:
    if isinstance(exc, MemoryError):
        return True
    text = str(exc)
    return isinstance(exc, RuntimeError) and any(
        m in text for m in ("out of memory", "can't allocate memory", "Cannot allocate memory",
                            "not enough memory", "Out of memory"))


class _OutOfTime(Exception):
    """The epoch in progress would end past the time limit (TrainConfig.time_limit_ahead)."""


def _train_epoch(net: torch.nn.Module, loader, opt: torch.optim.Optimizer, weights: list[float],
                 device: torch.device, world: int, desc: str, show: bool,
                 grad_clip: float | None = None, over_time=None) -> list[float]:
    """One pass over ``loader``; returns [total, head 1, ..., head L] mean losses (over all ranks).

    ``over_time(now, slowest_step)``, if given, is asked before every step but
    the first; when it says True the epoch is abandoned (:class:`_OutOfTime`).
    """
    sums = torch.zeros(len(weights) + 2, dtype=torch.float64)   # losses..., sample count
    net.train()
    bar = progress_bar(loader, desc=desc, leave=False, enabled=show)
    last, slowest = (time.perf_counter() if over_time is not None else 0.0), 0.0
    for step, batch in enumerate(bar):
        if over_time is not None and step > 0:
            now = time.perf_counter()
            slowest, last = max(slowest, now - last), now
            if over_time(now, slowest):
                raise _OutOfTime
        logits = net(batch["rgb"].to(device), batch["normals"].to(device))
        total, heads = deep_supervision_loss(logits, batch["label"].to(device), batch["valid"].to(device),
                                             weights)
        if not torch.isfinite(total.detach()).item():
            raise TrainingDiverged(f"training diverged in {desc}: the loss is {total.item()} "
                                   f"(learning rate {opt.param_groups[0]['lr']:g}); nothing of this epoch "
                                   "was saved: lower --lr")
        opt.zero_grad(set_to_none=True)
        total.backward()
        if grad_clip is not None:
            # From scratch at a high learning rate the shallow head's loss spikes; one step
            # along such a gradient can undo an epoch (validation collapses to all-road).
            torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
        opt.step()
        n = batch["rgb"].shape[0]
        sums += torch.tensor([total.item(), *[h.item() for h in heads], 1.0], dtype=torch.float64) * n
        bar.set_postfix(loss=f"{total.item():.4f}")
    if world > 1:
        dist.all_reduce(sums)  # gloo and nccl both sum float64
    return (sums[:-1] / sums[-1].clamp_min(1)).tolist()


def train(cfg: TrainConfig) -> TrainResult:
    """Run (or resume) a training as configured; see the module docstring.

    Rank 0 holds :func:`lock_run_dir` on ``cfg.out`` for the whole run.
    Raises :class:`TrainingDiverged` (a ``ValueError``) when the loss or the
    weights stop being finite.
    """
    with contextlib.ExitStack() as held:
        return _train(cfg, held)


def _train(cfg: TrainConfig, held: contextlib.ExitStack) -> TrainResult:
    auto_threads = _set_threads(cfg)
    weights, val_level = _check_config(cfg)
    device = resolve_device(cfg.device, int(os.environ.get("LOCAL_RANK", "0")))
    rank, world = _init_distributed(device)
    out = Path(cfg.out)
    if rank == 0:
        _claim_run_dir(out, cfg.resume, cfg.cache_dir is None, held)
    # The terms first: a changed split is refused before any data is read.
    resume = _load_resume(cfg, out) if cfg.resume else None
    torch.manual_seed(cfg.seed)
    train_ds, val_ds = build_datasets(cfg)
    if rank == 0 and (train_ds.skipped or val_ds.skipped):
        from .predict import skipped_note

        print(skipped_note(train_ds.skipped + val_ds.skipped), flush=True)  # before the epochs start
    if resume is not None:
        model, state = resume.model, _resume_state(cfg, out, resume, train_ds, val_ds)
    else:
        model, state = _new_model(cfg), _RunState()
    model.to(device)
    opt, sched = make_optimizer(model, cfg)
    if resume is not None:
        check_fixed_terms(resume.changes, cfg)
        opt.load_state_dict(resume.ckpt["optimizer"])
        sched.load_state_dict(resume.ckpt["scheduler"])
        _apply_changes(resume.changes, cfg, model, opt, sched)
    net: torch.nn.Module = model
    if world > 1:
        # With missing_normals="skip" a batch without normals leaves the normal stream unused.
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=model.missing_normals == "skip")

    run = _Run(cfg=cfg, out=out, model=model, net=net, opt=opt, sched=sched, train_ds=train_ds, val_ds=val_ds,
               device=device, rank=rank, world=world, weights=weights, val_level=val_level,
               show=cfg.progress and rank == 0, state=state,
               recorded=resume.extra.get("train_config") if resume is not None else None)
    for epoch in range(state.epoch + 1, cfg.epochs):
        if cfg.patience is not None and state.best_epoch >= 0 and epoch - state.best_epoch > cfg.patience:
            break  # a resumed run that had already stopped early
        if auto_threads:
            from .threads import auto_threads as free_thread_count

            n = free_thread_count()  # sampled while this process is idle between epochs
            if n != torch.get_num_threads():
                torch.set_num_threads(n)
        run.threads_used.append(torch.get_num_threads())
        if run.epoch(epoch):
            break

    return TrainResult(best_maxf=state.best_maxf, best_epoch=state.best_epoch + 1,
                       epochs_run=len(state.history), out=out, model=model, history=state.history,
                       epochs_planned=cfg.epochs, time_limited=run.time_limited, threads=run.threads_used,
                       skipped=train_ds.skipped + val_ds.skipped)


# --------------------------------------------------------------------------- a run's steps


def _set_threads(cfg: TrainConfig) -> bool:
    """Apply ``cfg.num_threads``; True for "auto" (chosen again before every epoch)."""
    from .._checks import check_threads

    if cfg.num_threads == "auto":
        return True
    n = check_threads(cfg.num_threads, "num_threads")
    if n > 0:
        torch.set_num_threads(n)
    return False


def _check_config(cfg: TrainConfig) -> tuple[list[float], int]:
    """``(loss weights, validation level)``; a ``ValueError`` for any term out of range, before any work."""
    from .._checks import check_int, check_seed, check_unit_interval
    from ..model.roadseg import NORMALIZATIONS

    check_seed(cfg.seed)  # torch.manual_seed takes larger ones and silently wraps them
    weights = cfg.resolved_weights()
    val_level = cfg.resolved_val_level()
    for name in ("epochs", "batch_size", "lr_step"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    check_int(cfg.workers, "workers", 0, 64)  # DataLoader processes: more would only fork-bomb the machine
    numbers = {"lr": cfg.lr, "momentum": cfg.momentum, "weight_decay": cfg.weight_decay, "lr_gamma": cfg.lr_gamma}
    for name, v in numbers.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if not (cfg.lr > 0 and 0 <= cfg.momentum < 1 and cfg.weight_decay >= 0 and cfg.lr_gamma > 0):
        raise ValueError("need lr > 0, 0 <= momentum < 1, weight_decay >= 0, lr_gamma > 0")
    for name, top in LIMITS.items():  # past these the float32 arithmetic of a step overflows
        if getattr(cfg, name) > top:
            raise ValueError(f"{name} must be at most {top:g}, got {getattr(cfg, name):g}")
    if cfg.normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {cfg.normalize!r}")
    if cfg.optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {cfg.optimizer!r}")
    if cfg.schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {cfg.schedule!r}")
    if cfg.encoder_lr is not None and (isinstance(cfg.encoder_lr, bool) or not isinstance(cfg.encoder_lr, (int, float))
                                       or not 0 < cfg.encoder_lr <= LIMITS["lr"]):
        raise ValueError(f"encoder_lr must be None or a number in (0, {LIMITS['lr']:g}], got {cfg.encoder_lr!r}")
    if cfg.grad_clip is not None and (isinstance(cfg.grad_clip, bool) or not isinstance(cfg.grad_clip, (int, float))
                                      or not math.isfinite(cfg.grad_clip) or cfg.grad_clip <= 0):
        raise ValueError(f"grad_clip must be None or a finite number > 0, got {cfg.grad_clip!r}")
    if check_unit_interval(cfg.real_appearance, "real_appearance") and not cfg.rgb_data:
        raise ValueError("real_appearance takes the colours of the rgb_data frames: pass rgb_data too")
    check_unit_interval(cfg.zoom, "zoom", note=" (the largest zoom minus 1)")
    if cfg.missing_normals not in MISSING_NORMALS:  # before any data is read
        raise ValueError(f"missing_normals must be one of {MISSING_NORMALS}, got {cfg.missing_normals!r}")
    return weights, val_level


def _claim_run_dir(out: Path, resume: bool, own_cache: bool, held: contextlib.ExitStack) -> None:
    """Lock ``out`` for the run (held until ``held`` closes), check it and remove stale temporaries."""
    held.enter_context(lock_run_dir(out))  # before the check: two runs cannot both pass it
    _check_run_dir(out, resume)
    remove_stale_temps(out)  # only the atomic writer's marked names: never a user's ".best.pt.backup"
    if own_cache:  # the run's own cache (a shared --cache-dir may have other writers)
        remove_stale_temps(out / "normals_cache")


@dataclass
class _RunState:
    """What ``last.pt`` carries of a run beside the weights, the optimizer and the scheduler."""

    epoch: int = -1                  # the last complete epoch (zero-based)
    best_maxf: float = -1.0
    best_epoch: int = -1
    history: list[dict] = field(default_factory=list)
    changes: list[dict] = field(default_factory=list)  # the terms a resume changed (--allow-changes)

    def record(self) -> dict:
        return {"best_maxf": self.best_maxf, "best_epoch": self.best_epoch, "history": self.history,
                "changes": self.changes}


@dataclass
class _Resume:
    """The ``last.pt`` a resumed run continues, its model and the terms the configuration changes."""

    ckpt: dict
    model: RoadSegPlus
    changes: list[tuple[str, object, object]]

    @property
    def extra(self) -> dict:
        return self.ckpt.get("extra") or {}


def _load_resume(cfg: TrainConfig, out: Path) -> _Resume:
    """``out/last.pt`` checked against ``cfg`` before any data is read: training state, architecture, terms."""
    from ..model.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(out / "last.pt")
    missing = [k for k in ("optimizer", "scheduler", "epoch") if k not in ckpt]
    missing += [f"extra.{k}" for k in ("best_maxf", "best_epoch", "history") if k not in (ckpt.get("extra") or {})]
    if missing:
        raise ValueError(f"{out / 'last.pt'}: holds no training state to resume ({', '.join(missing)} "
                         "missing): a best.pt or an exported model, not the last.pt a run writes")
    model = model_from_checkpoint(ckpt)
    if (model.config["backbone"], model.levels) != (cfg.backbone, cfg.levels):
        raise ValueError(f"{out / 'last.pt'}: the run was started with backbone "
                         f"{model.config['backbone']} and {model.levels} levels, not "
                         f"{cfg.backbone} with {cfg.levels}")
    if model.missing_normals != cfg.missing_normals:
        raise ValueError(f"{out / 'last.pt'}: the run was started with missing_normals "
                         f"{model.missing_normals!r}, not {cfg.missing_normals!r}")
    changes = resume_changes(cfg, ckpt.get("extra") or {})
    if changes and not cfg.allow_changes:
        raise ValueError(f"{out / 'last.pt'}: the run was started with "
                         + " and ".join(f"{_option(n)} {_show(w)}" for n, w, _ in changes) + ", not "
                         + " and ".join(f"{_show(v)}" for _, _, v in changes)
                         + ": resume with the run's values, or pass --allow-changes to apply the change "
                         "(it is recorded in the checkpoint)")
    return _Resume(ckpt, model, changes)


def _resume_state(cfg: TrainConfig, out: Path, resume: _Resume, train_ds: RoadDataset | MixedDataset,
                  val_ds: RoadDataset) -> _RunState:
    """The run's state from ``last.pt``, checked against the data (input size, normals, validation
    frames); restores torch's RNG."""
    extra, changes = resume.extra, resume.changes
    if list(extra.get("input_size", train_ds.size)) != list(train_ds.size):
        raise ValueError(f"{out / 'last.pt'}: the run used input size {extra['input_size']}, "
                         f"not {list(train_ds.size)}")
    was = NormalChoice.from_record(extra.get("normals"), str(out / "last.pt"))
    if was != train_ds.normals:
        raise ValueError(f"{out / 'last.pt'}: the run was trained on {was.label} normals, "
                         f"not {train_ds.normals.label}")
    used = extra.get("val_frames_used")
    if not changes and isinstance(used, list) and used and used != val_ds.names:
        raise ValueError(f"{out / 'last.pt'}: the validation frames are not the run's although the options "
                         f"are the same ({len(used)} were, {len(val_ds.names)} are; the frames under "
                         f"{cfg.val or cfg.data} changed): resume with the run's data, or pass "
                         "--allow-changes")
    state = _RunState(epoch=int(resume.ckpt["epoch"]), best_maxf=extra["best_maxf"], best_epoch=extra["best_epoch"],
                      history=extra["history"], changes=list(extra.get("changes") or []))
    state.changes += [{"epoch": state.epoch + 2, "option": _option(n), "was": w, "now": v} for n, w, v in changes]
    if {n for n, _, _ in changes} & set(SPLIT_TERMS):
        state.best_maxf, state.best_epoch = -1.0, -1  # best.pt is chosen on one validation set
    if "torch_rng" in extra:
        torch.set_rng_state(extra["torch_rng"])
    return state


def _new_model(cfg: TrainConfig) -> RoadSegPlus:
    from ..model import RoadSegPlus

    model = RoadSegPlus(backbone=cfg.backbone, levels=cfg.levels, normalize=cfg.normalize,
                        missing_normals=cfg.missing_normals)
    if cfg.pretrained:
        from ..model.encoders import imagenet_weights_path, load_pretrained

        # The paper starts both streams from ImageNet; the normal stream's first
        # layer is adapted by the encoder when it has another channel count.
        path = (imagenet_weights_path(cfg.backbone, download=True) if cfg.pretrained == "imagenet"
                else cfg.pretrained)
        load_pretrained(model.rgb_encoder, path)
        load_pretrained(model.normal_encoder, path)
    return model


class _Clock:
    """The run's wall time against ``TrainConfig.time_limit_s`` (and ``time_limit_ahead``)."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.limit, self.ahead_mode = cfg.time_limit_s, cfg.time_limit_ahead
        self.t_start = time.perf_counter()
        self.ends = [0.0]   # seconds since t_start at the end of each epoch run here
        self.reserve = 0.0  # the last epoch's seconds after its training steps (validation, files)

    def guard(self, world: int) -> Callable[[float, float], bool] | None:
        """``over_time(now, slowest_step)`` for :func:`_train_epoch` once an epoch has been timed
        (``time_limit_ahead``, one process), else None."""
        if not (self.ahead_mode and self.limit is not None and world == 1 and len(self.ends) > 1):
            return None
        limit, t_start, reserve = self.limit, self.t_start, self.reserve

        def over_time(now: float, slowest: float) -> bool:
            return now - t_start + slowest + reserve > limit
        return over_time

    def epoch_done(self, t_trained: float) -> tuple[float, float]:
        """``(elapsed, ahead)`` at the end of an epoch whose training steps ended at ``t_trained``:
        ``ahead`` is one more epoch as slow as the slowest of the last three (a mean hides a slow one)."""
        elapsed = time.perf_counter() - self.t_start
        self.ends.append(elapsed)
        if self.ahead_mode:
            self.reserve = elapsed - (t_trained - self.t_start)
        ahead = max([b - a for a, b in zip(self.ends, self.ends[1:])][-3:]) if self.ahead_mode else 0.0
        return elapsed, ahead


@dataclass
class _Run:
    """One training's parts while its epochs run (built by :func:`_train`)."""

    cfg: TrainConfig
    out: Path
    model: RoadSegPlus
    net: torch.nn.Module             # the model, or its DistributedDataParallel wrapper
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    train_ds: RoadDataset | MixedDataset
    val_ds: RoadDataset
    device: torch.device
    rank: int
    world: int
    weights: list[float]
    val_level: int
    show: bool
    state: _RunState
    recorded: dict | None            # the train_config last.pt recorded (a resume), else None
    time_limited: bool = False
    threads_used: list[int] = field(default_factory=list)
    clock: _Clock = field(init=False)

    def __post_init__(self) -> None:
        self.clock = _Clock(self.cfg)

    def epoch(self, epoch: int) -> bool:
        """Train, validate and save epoch ``epoch`` (zero-based); True when the run stops after it."""
        t0 = time.perf_counter()
        lr = self.opt.param_groups[0]["lr"]
        losses = self._fit(epoch)
        if losses is None:
            return True
        t_trained = time.perf_counter() if self.cfg.time_limit_ahead else 0.0
        self.sched.step()
        if self.world > 1:
            _average_bn_statistics(self.model, self.world)
        stop = torch.zeros(1)
        if self.rank == 0 and self._finish(epoch, losses, lr, t0, t_trained):
            stop[0] = 1
        if self.world > 1:
            dist.broadcast(stop, src=0)
        return bool(stop.item())

    def _fit(self, epoch: int) -> list[float] | None:
        """The epoch's training steps: its mean losses, or None when the time limit stopped it."""
        from ..model.checkpoint import load_checkpoint

        cfg = self.cfg
        loader = _train_loader(self.train_ds, cfg, epoch, self.world)
        try:
            return _train_epoch(self.net, loader, self.opt, self.weights, self.device, self.world,
                                desc=f"epoch {epoch + 1}/{cfg.epochs}", show=self.show, grad_clip=cfg.grad_clip,
                                over_time=self.clock.guard(self.world))
        except _OutOfTime:
            # The run stops with the last complete epoch: its checkpoint is the model returned.
            self.model.load_state_dict(load_checkpoint(self.out / "last.pt")["state_dict"])
            self.time_limited = True
            if self.show:
                tqdm.write(f"time limit of {self.clock.limit:.0f} s would be passed: training stops during epoch "
                           f"{epoch + 1} of {cfg.epochs} (that epoch is not kept)")
            return None
        except (RuntimeError, MemoryError) as exc:
            if not _is_out_of_memory(exc):
                raise
            raise ValueError(_oom_message(cfg, self.train_ds.size, self.device,
                                          f"training epoch {epoch + 1}")) from None

    def _finish(self, epoch: int, losses: list[float], lr: float, t0: float, t_trained: float) -> bool:
        """Rank 0 after the training steps: validate, record, save; True when the run stops here."""
        cfg, state = self.cfg, self.state
        try:
            metrics = validate(self.model, self.val_ds, self.device, cfg.batch_size, progress=self.show)
        except (RuntimeError, MemoryError) as exc:
            if not _is_out_of_memory(exc):
                raise
            raise ValueError(_oom_message(cfg, self.train_ds.size, self.device,
                                          f"validating epoch {epoch + 1}")) from None
        row = {"epoch": epoch + 1, "loss": losses[0],
               **{f"loss_y{i + 1}": v for i, v in enumerate(losses[1:])},
               **{f"val_maxf_l{i + 1}": float(m.maxf) for i, m in enumerate(metrics)},
               "lr": lr, "time_s": time.perf_counter() - t0}
        state.history.append(row)
        score = row[f"val_maxf_l{self.val_level}"]
        improved = score > state.best_maxf
        if improved:
            state.best_maxf, state.best_epoch = score, epoch
        state.epoch = epoch
        self._save(epoch, improved, lr)
        if self.show:
            tqdm.write(f"epoch {epoch + 1}: loss {losses[0]:.4f}  val MaxF " +
                       " ".join(f"L{i + 1} {100 * m.maxf:.2f}" for i, m in enumerate(metrics)) +
                       f"  (best L{self.val_level} {100 * state.best_maxf:.2f} @ {state.best_epoch + 1})")
        stop = cfg.patience is not None and epoch - state.best_epoch >= cfg.patience
        elapsed, ahead = self.clock.epoch_done(t_trained)
        limit = self.clock.limit
        if limit is not None and elapsed + ahead > limit:
            if epoch + 1 < cfg.epochs and not stop:
                self.time_limited = True
                if self.show:
                    tqdm.write(f"time limit of {limit:.0f} s {'would be passed' if ahead else 'reached'}"
                               f": training stops after epoch {epoch + 1} of {cfg.epochs}")
            stop = True
        return stop

    def _save(self, epoch: int, improved: bool, lr: float) -> None:
        """best.pt (when ``improved``), last.pt, log.csv and curves.png of a finite model."""
        from ..model.checkpoint import save_checkpoint

        model, out = self.model, self.out
        if not all(bool(torch.isfinite(t).all()) for t in model.state_dict().values() if t.is_floating_point()):
            raise TrainingDiverged(f"training diverged in epoch {epoch + 1}: the weights are not finite "
                                   f"(learning rate {lr:g}); nothing of this epoch was saved: lower --lr")
        extra = _extra(self.cfg, self.train_ds.size, self.state.record(), model=model, resumed_from=self.recorded,
                       val_names=self.val_ds.names)
        # best.pt first: if the run dies between the two writes, last.pt
        # still describes the previous epoch and that epoch is redone.
        # Ctrl-C waits until the files are complete (deferred_sigint).
        with deferred_sigint():
            if improved:
                save_checkpoint(out / "best.pt", model, extra=extra, epoch=epoch)
            save_checkpoint(out / "last.pt", model, extra=extra, optimizer=self.opt, scheduler=self.sched,
                            epoch=epoch)
            write_log_csv(out / "log.csv", self.state.history)
            plot_curves(out / "curves.png", self.state.history)


def _oom_message(cfg: TrainConfig, size: tuple[int, int], device: torch.device, where: str) -> str:
    return (f"out of memory while {where} at input size {size[0]}x{size[1]}, batch {cfg.batch_size} on "
            f"{device}: try a smaller --size or --batch-size")
