"""Pure-NumPy references of the KITTI kernels in ``sneroadseg._core``.

Written for clarity, not speed: each function follows the text of
the benchmark's definitions (docs/kitti.md) step by step. The parity tests require the C++ kernels
to give identical integers and images and metrics equal to 1e-12.

>>> import numpy as np
>>> fn, fp, pos, neg = frame_counts(np.array([0, 128, 255], np.uint8),
...                                 np.array([False, True, True]), np.ones(3, bool))
>>> int(pos), int(neg), int(fn[129]), int(fp[1])
(2, 1, 1, 0)
>>> m = metrics(fn, fp, pos, neg)
>>> round(m["maxf"], 6), m["threshold_index"]
(1.0, 1)
"""
from __future__ import annotations

import numpy as np

from .constants import BEV_HEIGHT, BEV_RES, BEV_WIDTH, BEV_X_RANGE, BEV_Z_RANGE, NUM_THRESHOLDS


def bev_centres() -> tuple[np.ndarray, np.ndarray]:
    """Cell centres ``(X of each column, Z of each row)``: float64 ``start + i*step``, then float32."""
    cols = np.arange(BEV_WIDTH, dtype=np.float64)
    rows = np.arange(BEV_HEIGHT, dtype=np.float64)
    x = (BEV_X_RANGE[0] + BEV_RES / 2) + cols * BEV_RES
    z = (BEV_Z_RANGE[1] - BEV_RES / 2) + rows * -BEV_RES
    return x.astype(np.float32), z.astype(np.float32)


def bev_lookup(tr33: np.ndarray, width: int, height: int) -> np.ndarray:
    """``BEV_HEIGHT x BEV_WIDTH`` int64: flat source pixel ``row * width + col`` per cell, -1 if none.

    Each centre ``(X, 0, Z)`` is projected in float64, ``(a, b, c) = Tr33 @ (X, Z, 1)``
    summed left to right, ``u = a / c``, ``v = b / c`` (1-based). The cell is valid
    for ``1 <= u <= width``, ``1 <= v <= height`` and ``c > 0`` (in front of the camera).
    """
    t = np.asarray(tr33, dtype=np.float64)
    xf, zf = bev_centres()
    x = xf.astype(np.float64)[None, :]
    z = zf.astype(np.float64)[:, None]
    a = t[0, 0] * x + t[0, 1] * z + t[0, 2]
    b = t[1, 0] * x + t[1, 1] * z + t[1, 2]
    c = t[2, 0] * x + t[2, 1] * z + t[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = a / c
        v = b / c
    ok = (c > 0) & (u >= 1) & (u <= width) & (v >= 1) & (v <= height)
    col = np.floor(np.where(ok, u, 1)).astype(np.int64) - 1
    row = np.floor(np.where(ok, v, 1)).astype(np.int64) - 1
    return np.where(ok, row * width + col, -1)


def bev_gather(image: np.ndarray, lookup: np.ndarray) -> np.ndarray:
    """Copy the looked-up pixel (all channels) into each cell; cells without one are 0."""
    h, w = image.shape[:2]
    flat = image.reshape((h * w,) + image.shape[2:])
    out = np.zeros(lookup.shape + image.shape[2:], image.dtype)
    ok = lookup >= 0
    out[ok] = flat[lookup[ok]]
    return out


def decode_gt(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(road, valid, first_bad)``: B > 0, R > 0, and the flat index of the first
    pixel that is none of the four KITTI colours (-1 when all are)."""
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    known = (g == 0) & ((r == 0) | (r == 255)) & ((b == 0) | (b == 255))
    bad = np.flatnonzero(~known.ravel())
    return b > 0, r > 0, int(bad[0]) if bad.size else -1


def confidence_bins(conf: np.ndarray) -> np.ndarray:
    """Histogram bin of each value: the largest k with ``p >= k / 255`` (float64 thresholds).

    For uint8 this is the value itself. For floats ``p`` in [0, 1] it is found by
    counting the thresholds ``p`` reaches, which is exact by construction.
    """
    if conf.dtype == np.uint8:
        return conf.astype(np.int64)
    p = conf.astype(np.float64)
    thresholds = np.arange(NUM_THRESHOLDS, dtype=np.float64) / 255.0
    return np.searchsorted(thresholds, p, side="right") - 1


def frame_counts(conf: np.ndarray, road: np.ndarray, valid: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``(FN, FP, pos, neg)`` at the 256 thresholds over the valid pixels.

    ``FN_k`` = road pixels with ``p < t_k``, ``FP_k`` = non-road pixels with ``p >= t_k``.
    """
    bins = confidence_bins(np.asarray(conf)).ravel()
    road = np.asarray(road, bool).ravel()
    valid = np.asarray(valid, bool).ravel()
    hist_road = np.bincount(bins[road & valid], minlength=NUM_THRESHOLDS)
    hist_other = np.bincount(bins[~road & valid], minlength=NUM_THRESHOLDS)
    fn = np.concatenate(([0], np.cumsum(hist_road)[:-1])).astype(np.int64)   # bins < k
    fp = np.cumsum(hist_other[::-1])[::-1].astype(np.int64)                 # bins >= k
    return fn, fp, int(hist_road.sum()), int(hist_other.sum())


def reduce_counts(fn: np.ndarray, fp: np.ndarray, pos: np.ndarray, neg: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Pool per-frame counts (``F x 256``, ``F``) over frames: plain integer sums."""
    return (np.asarray(fn, np.int64).sum(axis=0), np.asarray(fp, np.int64).sum(axis=0),
            int(np.sum(pos, dtype=np.int64)), int(np.sum(neg, dtype=np.int64)))


def metrics(fn: np.ndarray, fp: np.ndarray, pos: int, neg: int) -> dict:
    """The benchmark's metrics from pooled counts, as fractions.

    ``pos == 0`` raises ``ValueError`` (no road: recall and MaxF undefined);
    ``neg == 0`` gives ``fpr = nan``.
    """
    if pos <= 0:
        raise ValueError("no road pixels in the valid area: recall and MaxF are undefined")
    tp = (pos - np.asarray(fn, np.int64)).astype(np.float64)
    fpf = np.asarray(fp, np.int64).astype(np.float64)
    recall = tp / float(pos)
    precision = tp / (tp + fpf + 1e-10)
    keep = ~((recall == 0) & (precision == 0))   # a suffix: recall only falls with k
    recall, precision = recall[keep], precision[keep]
    ap = 0.0
    for j in range(11):
        level = j * 0.1
        ap += float(np.max(precision[recall >= level]))
    ap /= 11
    f = 2.0 * (precision * recall) / (precision + recall + 1e-10)
    k = int(np.argmax(f))
    TP = float(pos - int(fn[k]))
    FP = float(int(fp[k]))
    FN = float(int(fn[k]))
    TN = float(neg - int(fp[k]))
    return {
        "maxf": float(f[k]),
        "ap": ap,
        "precision": TP / (TP + FP),
        "recall": TP / (TP + FN),
        "fpr": FP / (FP + TN) if neg > 0 else float("nan"),
        "fnr": FN / (TP + FN),
        "accuracy": (TP + TN) / float(pos + neg),
        "threshold_index": k,
        "precision_curve": precision,
        "recall_curve": recall,
        "f_curve": f,
    }
