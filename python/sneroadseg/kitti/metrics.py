"""KITTI road metrics: counts at the 256 thresholds, pooled, then MaxF, AP, ...

A frame contributes, for each threshold ``t_k = k / 255``, the road pixels it
misses (FN) and the non-road pixels it accepts (FP); categories pool these
counts over frames. :class:`Accumulator` does exactly that (C++ per frame),
so it serves both the benchmark evaluation and validation during training.

>>> import numpy as np
>>> acc = Accumulator()
>>> road = np.array([[True, True, False, False]])
>>> acc.add(np.array([[0.9, 0.6, 0.4, 0.1]]), road)      # valid defaults to all pixels
>>> m = acc.result()
>>> round(m.maxf, 6), m.precision, m.recall, m.fpr
(1.0, 1.0, 1.0, 0.0)
>>> print(format_table({"um_road": m}))
category     MaxF     AP       PRE      REC      FPR     FNR
um_road      100.00   100.00   100.00   100.00   0.00    0.00
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from .. import _core
from .constants import NUM_THRESHOLDS

__all__ = ["Accumulator", "Metrics", "compute_metrics", "format_table", "CATEGORIES"]

#: The benchmark's road categories, in its order; ``urban_road`` pools the three.
CATEGORIES = ("um_road", "umm_road", "uu_road", "urban_road")


@dataclass
class Metrics:
    """Metrics of one category as fractions in [0, 1] (``as_percent`` for the table).

    ``threshold`` is the confidence ``t_k = k / 255`` of the MaxF operating point;
    ``precision_curve`` / ``recall_curve`` hold one point per threshold, those
    with P = R = 0 (nothing detected) dropped as the benchmark does.
    """

    maxf: float
    ap: float
    precision: float
    recall: float
    fpr: float
    fnr: float
    accuracy: float
    threshold: float
    threshold_index: int
    pos: int
    neg: int
    precision_curve: np.ndarray = field(repr=False)
    recall_curve: np.ndarray = field(repr=False)

    def as_percent(self) -> dict[str, float]:
        """MaxF, AP, PRE, REC, FPR, FNR and accuracy in percent, as the benchmark prints them."""
        return {k: 100.0 * getattr(self, k)
                for k in ("maxf", "ap", "precision", "recall", "fpr", "fnr", "accuracy")}

    def to_dict(self) -> dict:
        """JSON-friendly: fractions, the threshold, counts and the curves as lists."""
        d = {k: getattr(self, k) for k in ("maxf", "ap", "precision", "recall", "fpr", "fnr",
                                           "accuracy", "threshold", "threshold_index", "pos", "neg")}
        d["precision_curve"] = self.precision_curve.tolist()
        d["recall_curve"] = self.recall_curve.tolist()
        return d


def compute_metrics(fn: np.ndarray, fp: np.ndarray, pos: int, neg: int) -> Metrics:
    """:class:`Metrics` from pooled counts (``fn``, ``fp``: 256 int64 each).

    Raises ``ValueError`` when ``pos == 0`` (no road: recall is undefined); when
    ``neg == 0`` (everything road) FPR is NaN and a ``RuntimeWarning`` says so.
    """
    d = _core.kitti_metrics(np.asarray(fn, np.int64), np.asarray(fp, np.int64), int(pos), int(neg))
    if neg == 0:
        warnings.warn("no non-road pixels in the valid area: FPR is undefined (NaN)",
                      RuntimeWarning, stacklevel=2)
    k = int(d["threshold_index"])
    return Metrics(maxf=d["maxf"], ap=d["ap"], precision=d["precision"], recall=d["recall"],
                   fpr=d["fpr"], fnr=d["fnr"], accuracy=d["accuracy"], threshold=k / 255.0,
                   threshold_index=k, pos=int(pos), neg=int(neg),
                   precision_curve=d["precision_curve"], recall_curve=d["recall_curve"])


class Accumulator:
    """Pools threshold counts over frames (or batches) and turns them into :class:`Metrics`.

    ``add`` takes a confidence map (uint8, or float in [0, 1]; any shape, e.g. a
    batch N x H x W), the road mask and the valid mask (bool or uint8, same
    shape; ``None`` = all valid). Adding is integer-exact and order-free.
    ``num_threads``: 0 (the default) to 1024, else ``ValueError``.
    """

    def __init__(self, *, num_threads: int = 0) -> None:
        from .._checks import check_threads

        self.num_threads = check_threads(num_threads)
        self.fn = np.zeros(NUM_THRESHOLDS, np.int64)
        self.fp = np.zeros(NUM_THRESHOLDS, np.int64)
        self.pos = 0
        self.neg = 0
        self.frames = 0

    def add(self, confidence: np.ndarray, road: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Count one frame (or batch). ``ValueError`` on shape/dtype/range problems."""
        fn, fp, pos, neg = _core.kitti_frame_counts(
            np.asarray(confidence), np.asarray(road),
            None if valid is None else np.asarray(valid), self.num_threads)
        self.add_counts(fn, fp, pos, neg)

    def add_counts(self, fn: np.ndarray, fp: np.ndarray, pos: int, neg: int) -> None:
        """Add counts computed elsewhere (e.g. by a worker thread)."""
        self.fn += fn
        self.fp += fp
        self.pos += int(pos)
        self.neg += int(neg)
        self.frames += 1

    def merge(self, other: Accumulator) -> None:
        """Pool another accumulator's counts into this one (e.g. um + umm + uu)."""
        self.fn += other.fn
        self.fp += other.fp
        self.pos += other.pos
        self.neg += other.neg
        self.frames += other.frames

    def result(self) -> Metrics:
        """Metrics of everything added so far (see :func:`compute_metrics` for edge cases)."""
        return compute_metrics(self.fn, self.fp, self.pos, self.neg)


def format_table(results: dict[str, Metrics]) -> str:
    """The benchmark-style table: one row per category, percentages with two decimals."""
    lines = [f"{'category':<12} {'MaxF':<8} {'AP':<8} {'PRE':<8} {'REC':<8} {'FPR':<7} FNR"]
    for cat, m in results.items():
        p = m.as_percent()
        lines.append(f"{cat:<12} {p['maxf']:<8.2f} {p['ap']:<8.2f} {p['precision']:<8.2f} "
                     f"{p['recall']:<8.2f} {p['fpr']:<7.2f} {p['fnr']:.2f}")
    return "\n".join(lines)
