"""The ``winograd`` engine: the inference form with its 3 x 3 convolutions through NNPACK's Winograd kernels.

95 % of RoadSeg+'s multiply-accumulates are 3 x 3 stride-1 convolutions.
Matrix-product convolutions (oneDNN in PyTorch, MLAS in onnxruntime) run
them at the CPU's fp32 peak at best; Winograd's F(6x6, 3x3) algorithm
computes each 6 x 6 output tile from an 8 x 8 input tile with 64 instead of
324 multiplications per channel pair, so on one core it beats that peak.
PyTorch's CPU builds ship NNPACK, whose Winograd kernels this engine calls
(``torch._nnpack_spatial_convolution``) for every 3 x 3 stride-1
convolution, the sub-pixel heads' included; the few other convolutions (the
7 x 7 stems, the stride-2 and 1 x 1 ones) stay with PyTorch, and the stem's
max-pool runs as the maximum of strided slices (the same values, half the
time of PyTorch's NCHW kernel on one core).

Measured at 1248 x 384 (``bench/roadseg_levels.py``, ``bench/RESULTS.md``) it
is the fastest engine on one thread and slower than onnxruntime on two:
NNPACK's batch-1 inference scales poorly over threads. ``predict``'s
``engine="auto"`` therefore picks it for one thread only. Winograd's
transforms change the rounding: the probabilities differ from PyTorch's by
about 1e-6 (checked to 1e-4 by the tests), and they are the same bits for any
thread count.

NNPACK needs AVX2 on x86 (or NEON on ARM); :func:`winograd_available` says
whether it runs here, after checking one small convolution against
PyTorch's. NNPACK sizes its thread pool once, at its first convolution in
the process, from ``torch.get_num_threads()``.

Example:
    >>> import torch
    >>> from sneroadseg.model import RoadSegPlus
    >>> from sneroadseg.model.export import ProbabilityModel
    >>> model = RoadSegPlus("resnet18", levels=2).eval()
    >>> rgb, nrm = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    >>> fast = to_winograd(ProbabilityModel(model)) if winograd_available() else ProbabilityModel(model)
    >>> with torch.no_grad():
    ...     bool((fast(rgb, nrm) - model.predict(rgb, nrm)).abs().max() < 1e-4)
    True
"""
from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn


@functools.cache
def winograd_available() -> bool:
    """True when NNPACK runs on this machine and agrees with PyTorch's convolution on a small case."""
    op = getattr(torch, "_nnpack_spatial_convolution", None)
    available = getattr(torch, "_nnpack_available", None)
    if op is None or available is None:
        return False
    try:
        if not available():  # also initialises NNPACK: its convolutions fail before this call
            return False
        g = torch.Generator().manual_seed(0)
        x, w, b = torch.randn(1, 8, 12, 14, generator=g), torch.randn(8, 8, 3, 3, generator=g), torch.randn(8, generator=g)
        got = op(x, w, b, [1, 1], [1, 1])
    except RuntimeError:
        return False
    want = F.conv2d(x, w, b, padding=1)
    return bool((got - want).abs().max() <= 1e-5 * want.abs().max())  # Winograd rounds differently


def require_winograd() -> None:
    """ValueError, saying what to use instead, unless NNPACK runs here."""
    if not winograd_available():
        raise ValueError("engine 'winograd' needs PyTorch's NNPACK, which does not run on this machine "
                         "(it needs AVX2 or NEON); use --engine onnxruntime or torch")


def _winograd_able(conv: nn.Module | None) -> bool:
    return (isinstance(conv, nn.Conv2d) and conv.kernel_size == (3, 3) and conv.stride == (1, 1)
            and conv.dilation == (1, 1) and conv.groups == 1 and conv.padding_mode == "zeros"
            and isinstance(conv.padding, tuple) and conv.padding[0] == conv.padding[1] <= 2)


class WinogradConv2d(nn.Module):
    """A 3 x 3 stride-1 :class:`torch.nn.Conv2d` (inference only) computed by NNPACK."""

    weight: torch.Tensor
    bias: torch.Tensor

    def __init__(self, conv: nn.Module | None) -> None:
        super().__init__()
        if not (isinstance(conv, nn.Conv2d) and _winograd_able(conv)):
            raise ValueError(f"WinogradConv2d takes a 3 x 3, stride-1, ungrouped convolution, got {conv}")
        self.register_buffer("weight", conv.weight.detach().contiguous().clone())
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(conv.out_channels)
        self.register_buffer("bias", bias.contiguous().clone())
        self.padding = [int(conv.padding[0])] * 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch._nnpack_spatial_convolution(x.contiguous(), self.weight, self.bias, self.padding, [1, 1])


class SliceMaxPool2d(nn.Module):
    """3 x 3, stride-2, padding-1 max-pool as the maximum of strided slices (the same values)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[2], x.shape[3]
        p = F.pad(x, (1, 1, 1, 1), value=float("-inf"))
        rows = torch.maximum(torch.maximum(p[:, :, 0:h:2], p[:, :, 1:h + 1:2]), p[:, :, 2:h + 2:2])
        return torch.maximum(torch.maximum(rows[..., 0:w:2], rows[..., 1:w + 1:2]), rows[..., 2:w + 2:2])


def _slice_poolable(pool: nn.Module | None) -> bool:
    return (isinstance(pool, nn.MaxPool2d) and pool.kernel_size in (3, (3, 3)) and pool.stride in (2, (2, 2))
            and pool.padding in (1, (1, 1)) and pool.dilation in (1, (1, 1)) and not pool.ceil_mode
            and not pool.return_indices)


def to_winograd(model: nn.Module) -> nn.Module:
    """``model`` (changed in place, and returned) with its 3 x 3 stride-1 convolutions on NNPACK.

    Meant for an inference form (:class:`~sneroadseg.model.export.ProbabilityModel`,
    BatchNorm folded): it is for ``eval`` and ``no_grad`` only. Raises
    ValueError when NNPACK does not run here.
    """
    require_winograd()
    for parent in list(model.modules()):
        for name, child in list(parent._modules.items()):
            if _winograd_able(child):
                parent._modules[name] = WinogradConv2d(child)
            elif _slice_poolable(child):
                parent._modules[name] = SliceMaxPool2d()
    return model.eval()
