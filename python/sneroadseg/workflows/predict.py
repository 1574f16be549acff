"""Prediction with a trained RoadSeg+: confidence maps, BEV maps and overlays.

For every frame of a KITTI-layout root, :func:`predict_dir` runs the
``levels``-level network at the checkpoint's input size, upsamples the road
probability (bilinear) back to the frame's own size and writes

    OUT/<cat>_road_<id>.png          8-bit perspective confidence (round(255 p)),
                                     named like the ground truth: input for
                                     ``sneroadseg evaluate --space perspective|bev``
    OUT/bev/<cat>_road_<id>.png      with ``bev=True``: the 400 x 800 bird's-eye
                                     view of that map, a benchmark submission
    OUT/overlay/<name>.png           where ground truth exists: the image with true
                                     positives green, false positives blue and false
                                     negatives red (the paper's colours); frames
                                     without ground truth show the predicted road;
                                     a legend strip under the image names the colours,
                                     the frame and the threshold

Overlays are drawn at the threshold of the MaxF operating point on the
frames predicted (the KITTI benchmark reports PRE and REC there too), so a
young model whose best threshold is 0.2 does not look like a failure;
``overlay_threshold=0.5`` (or any value in [0, 1]) fixes it instead. Without
ground truth on any frame there is no MaxF, and the threshold is 0.5.

>>> from sneroadseg.workflows.predict import predict_dir
>>> predict_dir("runs/roadseg/best.pt", "data/kitti", "out", levels=3)  # doctest: +SKIP
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import torch

from .. import io as sio
from ..model.inference import confidence_map
from ..model.tta import check_tta, tta_mean
from ..normals.choice import NormalChoice
from ..progress import progress_bar
from .data import NativeSample, RoadDataset, required_file, to_network_sample
from .pipeline import DEFAULT_PREFETCH, DEFAULT_WORKERS, OrderedMap, OrderedSink

#: The paper's overlay colours (RGB).
TP_COLOUR = (0, 255, 0)
FP_COLOUR = (0, 0, 255)
FN_COLOUR = (255, 0, 0)


def overlay(rgb: np.ndarray, road_pred: np.ndarray, road: np.ndarray, valid: np.ndarray,
            alpha: float = 0.5) -> np.ndarray:
    """The image with TP green, FP blue and FN red blended in (``alpha``), on valid pixels.

    Args:
        rgb: H x W x 3 uint8.
        road_pred, road, valid: H x W bool (prediction, ground-truth road, evaluated pixels).

    >>> im = np.zeros((1, 3, 3), np.uint8)
    >>> overlay(im, np.array([[1, 1, 0]], bool), np.array([[1, 0, 1]], bool), np.ones((1, 3), bool), 1.0)[0].tolist()
    [[0, 255, 0], [0, 0, 255], [255, 0, 0]]
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be H x W x 3 uint8, got {rgb.dtype} {rgb.shape}")
    for name, m in (("road_pred", road_pred), ("road", road), ("valid", valid)):
        if np.shape(m) != rgb.shape[:2]:
            raise ValueError(f"{name} has shape {np.shape(m)}, expected {rgb.shape[:2]}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    pred, gt, v = (np.asarray(m, bool) for m in (road_pred, road, valid))
    out = rgb.astype(np.float32)
    for mask, colour in ((pred & gt & v, TP_COLOUR), (pred & ~gt & v, FP_COLOUR), (~pred & gt & v, FN_COLOUR)):
        out[mask] = (1 - alpha) * out[mask] + alpha * np.asarray(colour, np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def overlay_prediction(rgb: np.ndarray, road_pred: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The image with the predicted road blended in green (frames without ground truth)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or np.shape(road_pred) != rgb.shape[:2]:
        raise ValueError(f"need H x W x 3 uint8 and an H x W mask, got {rgb.dtype} {rgb.shape}, "
                         f"{np.shape(road_pred)}")
    out = rgb.astype(np.float32)
    m = np.asarray(road_pred, bool)
    out[m] = (1 - alpha) * out[m] + alpha * np.asarray(TP_COLOUR, np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


#: The legends of predict's overlay PNGs (colour, text).
GT_LEGEND = ((TP_COLOUR, "road found (TP)"), (FP_COLOUR, "false road (FP)"), (FN_COLOUR, "road missed (FN)"))
PRED_LEGEND = ((TP_COLOUR, "predicted road"),)


def with_legend(img: np.ndarray, entries, note: str = "") -> np.ndarray:
    """``img`` (H x W x 3 uint8) with a legend strip below it: a colour swatch and its text per
    entry, then ``note`` (e.g. the threshold). The first H rows are ``img`` unchanged.

    >>> with_legend(np.zeros((4, 300, 3), np.uint8), GT_LEGEND).shape[:2] == (4 + LEGEND_HEIGHT, 300)
    True
    """
    import cv2

    h, w = img.shape[:2]
    strip = np.full((LEGEND_HEIGHT, w, 3), 255, np.uint8)
    x = 6
    for colour, text in entries:
        cv2.rectangle(strip, (x, 5), (x + 12, 17), tuple(int(c) for c in colour), thickness=-1)
        cv2.putText(strip, text, (x + 17, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        x += 17 + cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0] + 14
    if note:
        cv2.putText(strip, note, (x, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (80, 80, 80), 1, cv2.LINE_AA)
    return np.concatenate([np.asarray(img, np.uint8), strip], axis=0)


#: Rows of the legend strip under every overlay PNG.
LEGEND_HEIGHT = 22


def parse_overlay_threshold(value) -> str | float:
    """``"maxf"`` or a probability in [0, 1] (``"0.5"``, ``0.3``); ``ValueError`` otherwise."""
    if isinstance(value, str) and value.strip().lower() == "maxf":
        return "maxf"
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"overlay threshold must be 'maxf' or a number in [0, 1], got {value!r}") from None
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"overlay threshold must be 'maxf' or a number in [0, 1], got {value!r}")
    return t


def overlay_threshold_index(spec, metrics=None) -> tuple[int, str]:
    """(k, description): road is drawn where the 8-bit confidence is >= k.

    ``spec`` is ``"maxf"`` (the MaxF operating point of ``metrics``, a
    :class:`sneroadseg.kitti.Metrics`; 0.5 when ``metrics`` is None) or a
    probability p, drawn at ``k = ceil(255 p)`` (p = 0.5 gives k = 128,
    confidence >= 127.5).

    >>> overlay_threshold_index(0.5)
    (128, 'p >= 0.50')
    """
    spec = parse_overlay_threshold(spec)
    if spec == "maxf":
        if metrics is None:
            return 128, "p >= 0.50 (no ground truth, so no MaxF threshold)"
        k = int(metrics.threshold_index)
        return k, f"p >= {k / 255:.2f} (the MaxF threshold)"
    k = int(np.ceil(255 * spec - 1e-9))
    return k, f"p >= {spec:.2f}"


#: What ``predict`` does with a frame without a depth map (``--missing-depth``).
MISSING_DEPTH = ("skip", "rgb", "fail")

#: The end of predict's line about skipped frames: what else it can do with them.
PREDICT_SKIP_HINT = ("--missing-depth rgb predicts them from RGB alone, --missing-depth fail makes this an "
                     "error; sneroadseg depth --kitti ROOT makes depth maps for the frames with a "
                     "Velodyne scan")


def skipped_note(names: list[str], hint: str = "--require-depth makes this an error") -> str:
    """The line the commands print about frames left out for want of a depth map."""
    more = f" ... (+{len(names) - 3} more)" if len(names) > 3 else ""
    return (f"skipped {len(names)} frame(s) without a depth map (depth_u16/): {', '.join(names[:3])}{more}; "
            + hint)


def rgb_only_note(names: list[str], missing_normals: str) -> str:
    """The line ``predict --missing-depth rgb`` prints about the frames it predicted without normals."""
    more = f" ... (+{len(names) - 3} more)" if len(names) > 3 else ""
    how = ("no normal-stream term (the model's missing_normals='skip')" if missing_normals == "skip" else
           "the zero map through the normal stream (the model's missing_normals='zeros')")
    return (f"predicted {len(names)} frame(s) without a depth map from RGB alone, all-zero normals: {how}: "
            f"{', '.join(names[:3])}{more}")


def check_missing_depth(value: str) -> str:
    """``value`` if it is one of :data:`MISSING_DEPTH`, else ``ValueError`` naming them."""
    if value not in MISSING_DEPTH:
        raise ValueError(f"missing_depth must be one of {', '.join(MISSING_DEPTH)}, got {value!r}")
    return value


def prepare_frame(dataset: RoadDataset, i: int) -> tuple[NativeSample, dict]:
    """Frame ``i`` decoded (with its normals) and resized to the network's input: what runs ahead of the network."""
    nat = dataset.load_native(i)
    return nat, to_network_sample(nat, dataset.size, i)


@torch.no_grad()
def predict_frame(model, dataset: RoadDataset, i: int, device: torch.device,
                  tta: str = "none") -> tuple[np.ndarray, NativeSample]:
    """(native-size uint8 confidence, native sample) of frame ``i``; the frame is decoded once.
    ``tta``: test-time augmentation, see :mod:`sneroadseg.model.tta`."""
    nat, s = prepare_frame(dataset, i)
    prob = tta_mean(model.predict, s["rgb"][None].to(device), s["normals"][None].to(device), tta)[0]
    h, w = nat.rgb.shape[:2]
    return confidence_map(prob, size=(w, h)), nat


def predict_dir(checkpoint: str | os.PathLike, data: str | os.PathLike, out: str | os.PathLike,
                levels: int | None = 3, split: str = "training", bev: bool = False,
                overlays: bool = True, size: tuple[int, int] | None = None, device: str = "cpu",
                cache_dir: str | os.PathLike | None = None, progress: bool = True,
                frames: list[str] | None = None, overlay_threshold: str | float = "maxf",
                info: list | None = None, engine: str = "auto", skip_missing_depth: bool = False,
                normals: NormalChoice | None = None, tta: str = "none",
                missing_depth: str | None = None, prefetch: int = DEFAULT_PREFETCH,
                workers: int = DEFAULT_WORKERS) -> list[Path]:
    """Write confidence maps (and BEV maps, overlays) for every frame; returns the maps written.

    ``engine``: ``"auto"`` (on the CPU winograd for one thread, else
    onnxruntime when installed, else torch), ``"torch"``, ``"onnxruntime"`` or
    ``"winograd"``; see :mod:`sneroadseg.model.engine` (the ONNX model is
    cached beside the checkpoint).
    ``overlay_threshold``: ``"maxf"`` (default) or a probability, see the
    module docstring. When ``info`` is a list, a line naming the engine and
    one describing the overlay threshold are appended to it.
    ``missing_depth``: what a frame without a depth map gets: ``"fail"``
    (``FileNotFoundError`` naming it), ``"skip"`` (left out, counted in
    ``info``) or ``"rgb"`` (predicted from RGB alone: all-zero normals, which
    a model trained with ``missing_normals="skip"`` keeps out of its normal
    stream; see docs/model.md, "Frames without normals"). ``None`` follows
    the older ``skip_missing_depth``: ``"skip"`` if it is true, else ``"fail"``.
    ``normals``: the estimator of the normal input; ``None`` = the one the
    checkpoint was trained on (``extra["normals"]``, SNE+ for older
    checkpoints). Another choice is used as asked, with a warning line in
    ``info`` (on stderr without ``info``): the network never saw such normals.
    ``tta``: test-time augmentation, one of :data:`sneroadseg.model.tta.TTA_MODES`
    (``"none"``, ``"flip"``, ``"normals"``, ``"flip+normals"``): the mean over
    mirrored inputs and/or over the prediction with and without the normals,
    one forward pass per view.
    ``prefetch``: frames decoded, given their normals and resized ahead of
    the network (on ``workers`` threads), while the maps and overlays of the
    frames before are written on another thread (:mod:`.pipeline`); 0 runs
    one frame at a time. The files are the same bytes either way.
    """
    spec = parse_overlay_threshold(overlay_threshold)
    check_tta(tta)
    missing = check_missing_depth(missing_depth or ("skip" if skip_missing_depth else "fail"))

    from .device import resolve_device

    dev = resolve_device(device)
    from ..model.engine import load_predictor, resolve_engine

    resolve_engine(engine, dev)  # a missing onnxruntime (or NNPACK) fails before the checkpoint is read
    model = load_predictor(checkpoint, levels, dev, engine=engine, size=size, prepare=False)
    trained = model.normals or NormalChoice()
    if normals is not None and normals != trained:
        warning = (f"warning: {checkpoint} was trained on {trained.label} normals; "
                   f"predicting with {normals.label} as asked")
        if info is not None:
            info.append(warning)
        else:
            print(warning, file=sys.stderr)
    ds = RoadDataset(data, split=split, size=model.size, cache_dir=cache_dir, frames=frames,
                     skip_missing_depth=missing == "skip", rgb_only=missing == "rgb", normals=normals or trained)
    if info is not None:
        info += _input_notes(ds, model, size)
    out = Path(out)
    fixed = None if spec == "maxf" else overlay_threshold_index(spec)
    finish = _FrameWriter(out, bev, overlays, fixed[0] if fixed else None)
    with OrderedMap(lambda i: prepare_frame(ds, i), range(len(ds)), prefetch=prefetch, workers=workers,
                    name_of=lambda i: ds.frames[i].name) as prepared, OrderedSink(prefetch) as sink:
        model.prepare()  # the ONNX export (if any) once the data has been found, as the first frames are read
        if info is not None:
            info.append(model.describe() + ("" if tta == "none" else f"; test-time augmentation: {tta}"))
        for nat, s in progress_bar(prepared, desc="predict", enabled=progress, total=len(ds)):
            with torch.no_grad():
                prob = tta_mean(model.predict, s["rgb"][None].to(dev), s["normals"][None].to(dev), tta)[0]
            sink.submit(finish, nat, prob, name=nat.frame.name)
    drawn, acc = finish.drawn, finish.acc
    if overlays and len(drawn):
        k, how = fixed or overlay_threshold_index(spec, acc.result() if acc.pos > 0 else None)
        # the network is done: every core draws
        drawn.flush(k, workers=max(workers, torch.get_num_threads()) if prefetch else 0)
        if info is not None:
            info.append(f"overlays in {out / 'overlay'} at {how}")
    return finish.written


def _input_notes(ds: RoadDataset, model, size: tuple[int, int] | None) -> list[str]:
    """predict's lines about the network input, the skipped and the RGB-only frames."""
    w, h = ds.size
    how = ("as asked" if size is not None else "the checkpoint's training size; --size WxH sets another"
           if model.size is not None else "the first frame's size in multiples of 32: the checkpoint "
           "records no training size")
    notes = [f"network input {w} x {h} ({how}); the maps are upsampled to each frame's own size"]
    if ds.skipped:
        notes.append(skipped_note(ds.skipped, PREDICT_SKIP_HINT))
    rgb_frames = [f.name for f in ds.frames if f.depth is None]
    if rgb_frames:
        notes.append(rgb_only_note(rgb_frames, getattr(model.model, "missing_normals", "zeros")))
    return notes


class _FrameWriter:
    """What predict does with a frame after the network, called in frame order (one thread): the
    map upsampled and written, its BEV, the scores counted, the overlay drawn or kept."""

    def __init__(self, out: Path, bev: bool, overlays: bool, k: int | None) -> None:
        from ..kitti import Accumulator

        self.out, self.bev, self.overlays, self.k = out, bev, overlays, k
        self.written: list[Path] = []
        self.acc = Accumulator()
        self.drawn = _OverlayQueue(out / "overlay")

    def __call__(self, nat: NativeSample, prob: torch.Tensor) -> None:
        from ..kitti import Calibration, to_bev, write_confidence

        frame = nat.frame
        h, w = nat.rgb.shape[:2]
        conf = confidence_map(prob, size=(w, h))
        path = self.out / frame.gt_file
        write_confidence(path, conf)
        self.written.append(path)
        if self.bev:
            bev_conf = to_bev(conf, Calibration.from_file(required_file(frame, "calib")))
            sio.write_png(self.out / "bev" / frame.gt_file, np.asarray(bev_conf, np.uint8))
        if nat.road is not None:
            self.acc.add(conf, nat.road, nat.valid)
        if self.overlays:
            self.drawn.add(nat, conf, self.k)


class _OverlayQueue:
    """Overlays of the frames predicted. With a fixed threshold each is drawn at once; at the
    MaxF threshold, known only after the last frame, they wait in memory (image, masks and map,
    about 2.4 MB per KITTI frame) up to :data:`OVERLAY_MEMORY_BYTES`, and past that the later
    frames keep only their map and read image and ground truth again when drawn."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.bytes, self.drawn = folder, 0, 0
        self.waiting: list[tuple] = []

    def __len__(self) -> int:
        return len(self.waiting) + self.drawn

    def add(self, nat: NativeSample, conf: np.ndarray, k: int | None) -> None:
        if k is not None:
            self._draw(nat.frame, nat.rgb, conf, nat.road, nat.valid, k)
            self.drawn += 1
            return
        size = nat.rgb.nbytes + conf.nbytes + 2 * conf.size
        if self.bytes + size <= OVERLAY_MEMORY_BYTES:
            self.bytes += size
            self.waiting.append((nat.frame, nat.rgb, conf, nat.road, nat.valid))
        else:
            self.waiting.append((nat.frame, None, conf, None, None))

    def flush(self, k: int, workers: int = 0) -> None:
        """Draw the waiting overlays at ``k``: on ``workers`` threads, or one at a time with 0."""
        def draw(entry: tuple) -> None:
            from ..kitti import read_gt

            frame, rgb, conf, road, valid = entry
            if rgb is None:  # past the memory budget: read again
                rgb = sio.read_rgb(frame.image)
                if frame.gt is not None:
                    road, valid = (np.asarray(m, bool) for m in read_gt(frame.gt))
            self._draw(frame, rgb, conf, road, valid, k)

        waiting, self.waiting = self.waiting, []
        with OrderedMap(draw, waiting, prefetch=2 * workers, workers=max(1, workers),
                        name_of=lambda e: e[0].name) as done:
            for _ in done:
                pass

    def _draw(self, frame, rgb, conf, road, valid, k: int) -> None:
        note = f"{frame.name}, road where p >= {k / 255:.2f}"
        if road is not None:
            img = with_legend(overlay(rgb, conf >= k, road, valid), GT_LEGEND, note)
        else:
            img = with_legend(overlay_prediction(rgb, conf >= k), PRED_LEGEND, note)
        sio.write_png(self.folder / f"{frame.name}.png", img, compression=sio.FAST_PNG_COMPRESSION)


#: Memory the overlays drawn at the MaxF threshold may hold while they wait for it (1 GiB:
#: about 400 KITTI frames).
OVERLAY_MEMORY_BYTES = 1 << 30
