"""Real appearance on synthetic geometry: a synthetic sample's colours taken from a real frame.

Synthetic scenes carry exact geometry (normals) and labels but flat,
procedural colours; the real RGB-only frames carry real appearance and real
labels but no normals. A network trained on both learns "normals present"
together with "synthetic colours", and on a real RGB-D frame it meets a pair
it has never seen. :func:`borrow_appearance` makes that pair: every pixel of
the synthetic sample takes the colour of the nearest pixel of the *same class*
(road / not road) in a real frame, so that the synthetic road is painted
with real asphalt, markings and shadows, and the synthetic sidewalks, verges
and walls with what real frames have beside their roads. Normals and labels
stay the synthetic ones: the road edge of the picture is the synthetic road
edge, where the geometry (kerb, verge) is.

Where the two frames' road masks agree, a pixel keeps the real frame's own
colour (its nearest same-class pixel is itself); elsewhere the nearest
same-class pixel is repeated, so the real frame is chosen among a few random
candidates as the one whose road overlaps the synthetic road best.

Measured on the real KITTI frames (docs/training.md, "Real roads"), this
does not raise the real RGB-D scores; it is an opt-in for such studies.

>>> import numpy as np, torch
>>> syn = {"rgb": torch.zeros(3, 4, 6), "label": torch.zeros(4, 6, dtype=torch.long),
...        "valid": torch.ones(4, 6, dtype=torch.bool), "normals": torch.zeros(3, 4, 6)}
>>> syn["label"][2:] = 1                         # synthetic road: the bottom two rows
>>> real = {"rgb": torch.zeros(3, 4, 6), "label": torch.zeros(4, 6, dtype=torch.long),
...         "valid": torch.ones(4, 6, dtype=torch.bool)}
>>> real["label"][3:] = 1                        # real road: the bottom row, painted grey
>>> real["rgb"][:, 3] = 0.5
>>> out = borrow_appearance(syn, real)
>>> out["rgb"][0, :, 0].tolist()                 # row 2 is synthetic road: it gets the road's grey
[0.0, 0.0, 0.5, 0.5]
>>> bool(torch.equal(out["label"], syn["label"]))
True
"""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

#: Real frames drawn per borrowing; the one whose road overlaps the synthetic road best is used.
CANDIDATES = 4


def _nearest_of_class(have: np.ndarray) -> np.ndarray:
    """For every pixel, the flat index of the nearest pixel where ``have`` (H x W bool, not empty)."""
    # OpenCV numbers the zero pixels of its input 1, 2, ... in raster order
    # (DIST_LABEL_PIXEL); np.flatnonzero lists them in the same order.
    _, labels = cv2.distanceTransformWithLabels((~have).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    # The stubs type the labels as "integer or floating"; they are int32.
    return np.flatnonzero(have)[np.asarray(labels, dtype=np.intp).ravel() - 1]


def borrow_appearance(sample: dict, real: dict) -> dict:
    """``sample`` with its RGB taken from ``real``, class by class (see the module docstring).

    Both are network samples (:func:`~sneroadseg.workflows.data.to_network_sample`)
    of the same size. A class that ``real`` lacks (no road pixel, say) keeps
    the synthetic colours.
    """
    rgb, road = sample["rgb"], sample["label"].numpy() == 1
    if real["rgb"].shape != rgb.shape:
        raise ValueError(f"the real frame is {tuple(real['rgb'].shape)} but the sample {tuple(rgb.shape)}")
    src_road = real["label"].numpy() == 1
    src_valid = real["valid"].numpy()
    src = real["rgb"].reshape(3, -1)
    out = rgb.clone().reshape(3, -1)
    for cls in (True, False):
        have = (src_road == cls) & (src_valid | (not cls))  # void pixels count as "not road"
        want = np.flatnonzero(road == cls)
        if not have.any() or want.size == 0:
            continue
        take = torch.from_numpy(_nearest_of_class(have)[want])
        out[:, torch.from_numpy(want)] = src[:, take]
    return {**sample, "rgb": out.reshape(rgb.shape)}


def pick_real(sample: dict, reals: Sequence[dict]) -> dict:
    """The candidate whose road mask overlaps ``sample``'s best (intersection over union)."""
    road = sample["label"] == 1

    def iou(r: dict) -> float:
        other = r["label"] == 1
        union = int((road | other).sum())
        return int((road & other).sum()) / union if union else 0.0

    return max(reals, key=iou)  # the first of equals


def flip_sample(s: dict) -> dict:
    """A real sample mirrored left-right (its colours and labels; it has no normals to mirror)."""
    return {**s, "rgb": s["rgb"].flip(-1), "label": s["label"].flip(-1), "valid": s["valid"].flip(-1)}


class BorrowAppearance:
    """Paint synthetic samples with real frames' colours: with probability ``chance`` per sample.

    ``source`` is a dataset of real frames with ground truth (e.g. the
    RGB-only real frames of training); its samples are read without their
    augmentation and kept (at the input size: about 0.5 MB a frame at
    320 x 96), since each painting reads several. Draws come from the
    generator the dataset passes, so runs are reproducible.
    """

    def __init__(self, source, chance: float, candidates: int = CANDIDATES):
        if not 0.0 <= chance <= 1.0:
            raise ValueError(f"the chance of real appearance must be in [0, 1], got {chance}")
        if len(source) == 0:
            raise ValueError("real appearance needs at least one real frame")
        if not any(f.gt is not None for f in source.frames):
            raise ValueError(f"{source.root}: the frames to take real appearance from have no ground truth")
        self.source, self.chance, self.candidates = source, float(chance), int(candidates)
        self._kept: dict[int, dict] = {}

    def _real(self, j: int) -> dict:
        if j not in self._kept:
            self._kept[j] = self.source.base_sample(j)
        return self._kept[j]

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        if self.chance == 0.0 or rng.random() >= self.chance:
            return sample
        picks = rng.integers(0, len(self.source), self.candidates)
        flips = rng.random(self.candidates) < 0.5
        reals = [flip_sample(r) if f else r for r, f in
                 zip((self._real(int(j)) for j in picks), flips)]
        return borrow_appearance(sample, pick_real(sample, reals))


__all__ = ["borrow_appearance", "pick_real", "flip_sample", "BorrowAppearance", "CANDIDATES"]
