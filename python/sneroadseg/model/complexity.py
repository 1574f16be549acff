"""Parameters and multiply-accumulates (MACs) of a RoadSeg+ network per level.

MACs count convolutions only (``C_in / groups * k_h * k_w`` per output
element, batch 1): they are >99 % of the arithmetic. BatchNorm folds into the
preceding convolution at inference, and the bilinear upsampling, additions,
ReLUs and softmax are a few operations per element, so they are left out, as
is usual when papers quote MACs/FLOPs of segmentation networks.
"""
from __future__ import annotations

import torch
from torch import nn

from .roadseg import RoadSegPlus, check_input_shape, check_levels


def count_parameters(model: RoadSegPlus, levels: int | None = None) -> int:
    """Learnable parameters of the ``levels``-level network (default: the model's own).

    Example:
        >>> m = RoadSegPlus("resnet18")
        >>> count_parameters(m, levels=3) == count_parameters(m.prune(3))
        True
    """
    levels = model.levels if levels is None else check_levels(levels, model.levels)
    return sum(p.numel() for name, p in model.named_parameters() if model.level_of(name) <= levels)


def count_macs(model: RoadSegPlus, levels: int | None = None, *, size: tuple[int, int] = (1248, 384)) -> int:
    """Multiply-accumulates of one forward pass at ``size = (W, H)``, batch 1.

    The count comes from forward hooks on a weightless copy of the
    architecture on PyTorch's ``meta`` device: shapes are propagated, nothing
    is computed, so even ResNet-152 at 1248 x 384 costs milliseconds.

    Example:
        >>> m = RoadSegPlus("resnet18")
        >>> count_macs(m, 1, size=(64, 32)) < count_macs(m, 5, size=(64, 32))
        True
    """
    levels = model.levels if levels is None else check_levels(levels, model.levels)
    if not (isinstance(size, (tuple, list)) and len(size) == 2):
        raise ValueError(f"size must be (W, H), got {size!r}")
    w, h = check_input_shape(size=size)
    with torch.device("meta"):
        ghost = RoadSegPlus(**{**model.config, "levels": levels}).eval()  # BN in train mode rejects 1x1 maps
        rgb = torch.empty(1, 3, h, w)
        normals = torch.empty(1, model.normal_channels, h, w)
    total = 0

    def hook(mod: nn.Conv2d, _inp, out: torch.Tensor) -> None:
        nonlocal total
        k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
        total += out.numel() * k

    handles = [m.register_forward_hook(hook) for m in ghost.modules() if isinstance(m, nn.Conv2d)]
    try:
        ghost._logits(rgb, normals, levels)
    finally:
        for hd in handles:
            hd.remove()
    return int(total)
