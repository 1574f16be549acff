"""From the network's logits to what is written and evaluated: probabilities and 8-bit confidences.

The ``L``-level RoadSeg+ predicts the mean of its first ``L`` heads' road
softmax. Every path that turns logits into numbers (the network's own
``predict``, the ONNX export, validation, prediction, the demo) goes
through these functions, so they cannot drift apart.

>>> import torch
>>> logits = [torch.zeros(1, 2, 1, 2), torch.tensor([[[[0.0, 0.0]], [[9.0, -9.0]]]])]
>>> [p.flatten().tolist() for p in level_probabilities(logits)]
[[0.5, 0.5], [0.749938..., 0.250061...]]
>>> to_confidence_u8(torch.tensor([0.0, 0.5, 1.0])).tolist()
[0, 128, 255]
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F


def road_softmax(logits: torch.Tensor) -> torch.Tensor:
    """B x 2 x H x W logits -> B x H x W probability of the road class."""
    return torch.softmax(logits, dim=1)[:, 1]


def road_probability(logits: Sequence[torch.Tensor]) -> torch.Tensor:
    """The mean of the heads' road softmax: what the ``len(logits)``-level network predicts."""
    prob = road_softmax(logits[0])
    for y in logits[1:]:
        prob = prob + road_softmax(y)
    return prob / len(logits)


def level_probabilities(logits: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """Per level L the mean of the first L heads' road softmax (B x H x W each).

    This is what the L-level pruned network returns, computed from one full
    forward pass instead of L pruned ones (the same sums in the same order,
    so the last entry equals :func:`road_probability` bit for bit).
    """
    out, acc = [], None
    for i, y in enumerate(logits, start=1):
        p = road_softmax(y.float())
        acc = p if acc is None else acc + p
        out.append(acc / i)
    return out


def upsample_prob(prob: torch.Tensor, *, size: tuple[int, int]) -> torch.Tensor:
    """h x w probability -> the frame's ``size = (W, H)``, bilinear (the network's grid to the frame's).

    >>> upsample_prob(torch.zeros(2, 4), size=(8, 3)).shape
    torch.Size([3, 8])
    """
    width, height = size
    if prob.shape[-2:] == (height, width):
        return prob
    return F.interpolate(prob[None, None], size=(height, width), mode="bilinear", align_corners=False)[0, 0]


def to_confidence_u8(prob: torch.Tensor) -> np.ndarray:
    """Probabilities in [0, 1] to the 8-bit confidence a PNG holds: ``round(255 p)``."""
    return torch.round(prob.clamp(0, 1) * 255).to(torch.uint8).cpu().numpy()


def confidence_map(prob: torch.Tensor, *, size: tuple[int, int]) -> np.ndarray:
    """An h x w probability as the frame's 8-bit confidence map at ``size = (W, H)`` (an H x W array)."""
    return to_confidence_u8(upsample_prob(prob.float().cpu(), size=size))


__all__ = ["road_softmax", "road_probability", "level_probabilities", "upsample_prob", "to_confidence_u8",
           "confidence_map"]
