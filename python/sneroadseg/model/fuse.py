"""Fold BatchNorm into the preceding convolution for faster inference.

In eval mode BN is an affine map per channel, ``y = a * x + b``, so it can be
absorbed into the convolution before it (scale the kernel by ``a``, add
``b`` to the bias). The folded network computes the same function (to float
rounding) with one pass over each feature map fewer; on the CPU that is
roughly 1.3-1.7x faster for RoadSeg+, whose decoder works at stride 2.

A folded model has no BN statistics left to update, so it is inference only:
it refuses ``train()`` and ``save_checkpoint``. Keep the unfolded model for
training and checkpoints.
"""
from __future__ import annotations

import copy

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .encoder import Encoder, sequential_pairs


def _fold_pairs(model: nn.Module) -> list[tuple[nn.Module, str, str]]:
    """``(parent, conv name, bn name)`` of every pair to fold: each encoder says which of its own
    (``Encoder.conv_bn_pairs``); elsewhere (the decoder) ``Sequential(conv, bn, ...)``."""
    encoders = [m for m in model.modules() if isinstance(m, Encoder)]
    inside = {id(m) for enc in encoders for m in enc.modules()}
    pairs = [p for enc in encoders for p in enc.conv_bn_pairs()]
    return pairs + [p for p in sequential_pairs(model) if id(p[0]) not in inside]


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """An eval-mode copy of ``model`` with every conv -> BN pair folded into one conv.

    Example:
        >>> import torch
        >>> from sneroadseg.model import RoadSegPlus
        >>> m = RoadSegPlus("resnet18", levels=2).eval()
        >>> x, n = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
        >>> f = fold_batchnorm(m)
        >>> bool((f.predict(x, n) - m.predict(x, n)).abs().max() < 1e-5)
        True
    """
    folded = copy.deepcopy(model).eval()
    for mod, conv_name, bn_name in _fold_pairs(folded):
        conv, bn = mod._modules[conv_name], mod._modules[bn_name]
        assert isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)  # as _fold_pairs found them
        mod._modules[conv_name] = fuse_conv_bn_eval(conv, bn)
        mod._modules[bn_name] = nn.Identity()
    # A plain flag (read by RoadSegPlus.train and save_checkpoint); nn.Module's stubs type every
    # attribute set on a module as a Tensor or Module.
    folded.folded = True  # type: ignore[assignment]
    return folded
