"""Test-time augmentation: the mean road probability over a few views of one input.

Views:

- ``"flip"``: the input mirrored left to right (the x component of the
  normals changes sign, as in training's flip augmentation), its prediction
  mirrored back;
- ``"normals"``: the same input with its normal map zeroed, i.e. the network's
  RGB-only prediction. A model trained with normal dropout (``TrainConfig.normal_dropout``)
  or on RGB-only frames has learnt both ways of seeing a frame; on real depth,
  whose normals differ from the synthetic ones it learnt the normal stream
  on, the mean of the two leans less on the normals. Only for 3-channel
  normal input (SNE+ or any estimator); a depth-channel model has no
  RGB-only form it was trained for.

``"flip+normals"`` averages all four combinations. ``"none"`` is the plain
prediction. The cost is one forward pass per view.

>>> import torch
>>> def fake(rgb, normals):  # left half road; "knows" the normals' sign convention
...     p = torch.zeros(rgb.shape[0], rgb.shape[2], rgb.shape[3])
...     p[..., : rgb.shape[3] // 2] = 1.0
...     return p
>>> rgb, nrm = torch.rand(1, 3, 2, 4), torch.rand(1, 3, 2, 4)
>>> tta_mean(fake, rgb, nrm, "flip")[0, 0].tolist()
[0.5, 0.5, 0.5, 0.5]
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

TTA_MODES = ("none", "flip", "normals", "flip+normals")


def check_tta(mode: str) -> str:
    """``mode`` if it is one of :data:`TTA_MODES`, else ``ValueError`` naming the valid ones."""
    if mode not in TTA_MODES:
        raise ValueError(f"tta must be one of {', '.join(TTA_MODES)}, got {mode!r}")
    return mode


def flip_normals(normals: torch.Tensor) -> torch.Tensor:
    """B x C x H x W normal map mirrored left to right; for 3 channels the x component negated."""
    out = normals.flip(-1)
    if out.shape[1] == 3:
        out = out * torch.tensor([-1.0, 1.0, 1.0], dtype=out.dtype, device=out.device).view(1, 3, 1, 1)
    return out


def views(rgb: torch.Tensor, normals: torch.Tensor, mode: str) -> list[tuple[torch.Tensor, torch.Tensor, bool]]:
    """The (rgb, normals, flipped) inputs that ``mode`` averages over, the plain input first."""
    check_tta(mode)
    if mode in ("normals", "flip+normals") and normals.shape[1] != 3:
        raise ValueError(f"tta {mode!r} zeroes a 3-channel normal map; this input has {normals.shape[1]} channel(s)")
    out = [(rgb, normals, False)]
    if mode in ("normals", "flip+normals") and bool(normals.any()):  # zero normals: the same view twice
        out.append((rgb, torch.zeros_like(normals), False))
    if mode in ("flip", "flip+normals"):
        out += [(r.flip(-1), flip_normals(n), True) for r, n, _ in list(out)]
    return out


Prediction = torch.Tensor | Sequence[torch.Tensor]


def tta_mean(predict: Callable[[torch.Tensor, torch.Tensor], Prediction], rgb: torch.Tensor,
             normals: torch.Tensor, mode: str = "none") -> Prediction:
    """The mean of ``predict(rgb, normals)`` over the views of ``mode``, flipped views mirrored back.

    ``predict`` returns a B x H x W probability or a list of them (one per
    level, as :func:`sneroadseg.model.inference.level_probabilities` does);
    the mean has the same form. With ``"none"`` it is ``predict``'s own result.
    """
    vs = views(rgb, normals, mode)
    if len(vs) == 1:
        return predict(rgb, normals)
    acc: list[torch.Tensor] = []
    for r, n, flipped in vs:
        y = predict(r, n)
        ys = [y] if isinstance(y, torch.Tensor) else list(y)
        ys = [p.flip(-1) if flipped else p for p in ys]
        acc = [a + p for a, p in zip(acc, ys)] if acc else ys
    mean = [a / len(vs) for a in acc]
    return mean[0] if isinstance(y, torch.Tensor) else mean


__all__ = ["TTA_MODES", "check_tta", "flip_normals", "tta_mean", "views"]
