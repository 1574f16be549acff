"""Evaluate confidence maps against KITTI road ground truth, per category.

Each frame is read (PNG decoding dominates the cost, so frames are decoded
in a thread pool: OpenCV's decoder and the C++ kernels release the GIL), optionally
transformed to BEV, and reduced to its threshold counts; the counts are pooled
per category and into ``urban_road``.

>>> import numpy as np, tempfile, pathlib
>>> from sneroadseg.kitti import encode_gt, write_confidence
>>> from sneroadseg.io import write_png
>>> root = pathlib.Path(tempfile.mkdtemp()); pred = root / "pred"
>>> road = np.zeros((40, 60), bool); road[20:] = True
>>> write_png(root / "training/gt_image_2/um_road_000000.png", encode_gt(road, np.ones_like(road)))
>>> write_confidence(pred / "um_road_000000.png", road.astype(np.float32))
>>> res = evaluate_dir(pred, root, space="perspective")
>>> list(res), round(res["um_road"].maxf, 6)
(['um_road', 'urban_road'], 1.0)
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .. import _core
from ..calib import Calibration
from ..io import read_rgb
from .bev import BEV_HEIGHT, BEV_WIDTH
from .dataset import Frame, KittiRoad
from .groundtruth import colour_error, read_confidence
from .metrics import Accumulator, Metrics

PathLike = str | os.PathLike
SPACES = ("bev", "perspective")


def _default_workers() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def _load_prediction(pred: PathLike | np.ndarray) -> tuple[np.ndarray, str]:
    if isinstance(pred, np.ndarray):
        return pred, "prediction array"
    return read_confidence(pred), str(pred)


def frame_counts(frame: Frame, pred: PathLike | np.ndarray, space: str = "bev",
                 *, num_threads: int = 1) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``(fn, fp, pos, neg)`` of one frame; ``pred`` is a PNG path or a uint8/float array.

    ``num_threads`` defaults to 1: :func:`evaluate_frames` already runs one
    frame per worker thread, and nested helper threads only add waiting.

    In BEV a prediction may be given in perspective (the ground truth's size)
    or already in BEV (800 x 400); any other size is an error naming both.
    """
    if space not in ("bev", "perspective"):
        raise ValueError(f"space must be 'bev' or 'perspective', got {space!r}")
    if frame.gt is None:
        raise FileNotFoundError(f"frame {frame.name} has no ground truth")
    rgb = read_rgb(frame.gt)
    conf, pred_name = _load_prediction(pred)
    h, w = rgb.shape[:2]
    if conf.ndim != 2:
        raise ValueError(f"{pred_name}: confidence must be H x W, got shape {conf.shape}")
    in_bev = space == "bev" and conf.shape == (BEV_HEIGHT, BEV_WIDTH)
    if conf.shape != (h, w) and not in_bev:
        expected = f"{w} x {h}" + (f" (or {BEV_WIDTH} x {BEV_HEIGHT} in BEV)" if space == "bev" else "")
        raise ValueError(f"{pred_name}: prediction is {conf.shape[1]} x {conf.shape[0]}, "
                         f"ground truth {frame.gt} is {expected}")
    tr33 = None
    if space == "bev":
        if frame.calib is None:
            raise FileNotFoundError(f"frame {frame.name} has no calib file; BEV needs it")
        tr33 = Calibration.from_file(frame.calib).road_to_image
    # One fused C++ pass: colours checked, the BEV grid projected row by row and
    # sampled, the histogram filled (each frame has its own calibration, so a
    # stored lookup would be used once).
    try:
        fn, fp, pos, neg, bad = _core.kitti_gt_counts(conf, rgb, tr33=tr33, num_threads=num_threads)
    except ValueError as exc:
        raise ValueError(f"{pred_name}: {exc}") from None
    if bad >= 0:
        raise colour_error(str(frame.gt), rgb, bad)
    return fn, fp, pos, neg


def evaluate_frames(frames: Sequence[Frame], predictions: Mapping[str, PathLike | np.ndarray],
                    space: str = "bev", *, workers: int | None = None,
                    progress: bool = False) -> dict[str, Metrics]:
    """Metrics per category (``um_road`` ... and ``urban_road``) of ``predictions[frame.name]``.

    Every frame must have a prediction and a ground truth (and a calib for BEV);
    all are checked before any file is decoded.
    """
    if space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, got {space!r}")
    if not frames:
        raise ValueError("no frames to evaluate")
    missing = [f.name for f in frames if f.name not in predictions]
    if missing:
        raise FileNotFoundError(f"{len(missing)} frame(s) have no prediction: "
                                + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
    accs = {f"{cat}_road": Accumulator() for cat in sorted({f.category for f in frames},
                                                            key=("um", "umm", "uu").index)}
    workers = workers or _default_workers()

    def job(frame: Frame):
        return frame.category, frame_counts(frame, predictions[frame.name], space)

    from ..progress import progress_bar

    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = pool.map(job, frames)
        for cat, counts in progress_bar(results, total=len(frames), desc=f"evaluate ({space})",
                                        unit="frame", enabled=progress, leave=False):
            accs[f"{cat}_road"].add_counts(*counts)
    urban = Accumulator()
    for acc in accs.values():
        urban.merge(acc)
    out = {name: acc.result() for name, acc in accs.items()}
    out["urban_road"] = urban.result()
    return out


def find_predictions(pred_dir: PathLike, frames: Sequence[Frame]) -> dict[str, Path]:
    """Prediction file of each frame: ``<cat>_road_<id>.png`` (as the ground truth),
    or ``<cat>_<id>.png`` (as the image). Raises when a frame has none or both."""
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise FileNotFoundError(f"{pred_dir}: no such prediction folder")
    names = {p.name for p in pred_dir.iterdir() if p.suffix == ".png"}
    if not names:
        raise ValueError(f"{pred_dir}: no PNG confidence maps in the folder")
    found, missing, both = {}, [], []
    for f in frames:
        gt_style, image_style = f.gt_file, f"{f.name}.png"
        if gt_style in names and image_style in names:
            both.append(f.name)
        elif gt_style in names or image_style in names:
            found[f.name] = pred_dir / (gt_style if gt_style in names else image_style)
        else:
            missing.append(gt_style)
    if both:
        raise ValueError(f"{pred_dir}: ambiguous, both {both[0]}.png and its _road_ name exist "
                         f"({len(both)} frame(s))")
    if missing:
        hint = (f"; it has maps for {len(found)} of the {len(frames)} frames: select those with --frames "
                "(frames= in Python), or predict the rest (sneroadseg predict --missing-depth rgb predicts "
                "the frames without depth)") if found else ""
        raise FileNotFoundError(f"{pred_dir}: {len(missing)} prediction file(s) missing: "
                                + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "") + hint)
    return found


def select_frames(ds: KittiRoad, names: Sequence[str] | None) -> list[Frame]:
    """The frames of ``ds`` named in ``names`` (all for None); ``ValueError`` naming unknown ones."""
    if names is None:
        return list(ds.frames)
    by_name = {f.name: f for f in ds.frames}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValueError(f"{ds.dir}: no frame {', '.join(unknown[:5])}" + (" ..." if len(unknown) > 5 else ""))
    if not names:
        raise ValueError("frames is empty: nothing to evaluate")
    return [by_name[n] for n in dict.fromkeys(names)]


def evaluate_dir(pred_dir: PathLike, kitti_root: PathLike, split: str = "training",
                 space: str = "bev", *, workers: int | None = None,
                 progress: bool = False, frames: Sequence[str] | None = None) -> dict[str, Metrics]:
    """Evaluate a folder of 8-bit confidence maps against ``kitti_root/<split>/gt_image_2``.

    ``frames``: only these frame names (``uu_000000``, ...); each must exist
    and have ground truth, and only they need a prediction.
    """
    if space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, got {space!r}")
    ds = KittiRoad(kitti_root, split)
    chosen = select_frames(ds, frames)
    if frames is not None and any(f.gt is None for f in chosen):
        raise ValueError(f"{ds.dir}: no ground truth for "
                         f"{', '.join(f.name for f in chosen if f.gt is None)[:200]}")
    with_gt = [f for f in chosen if f.gt is not None]
    if not with_gt:
        raise ValueError(f"{ds.dir}: no ground truth (gt_image_2/*_road_*.png) to evaluate against")
    if space == "bev":
        ds.require("calib", frames=with_gt)
    preds = find_predictions(pred_dir, with_gt)
    return evaluate_frames(with_gt, preds, space, workers=workers, progress=progress)
