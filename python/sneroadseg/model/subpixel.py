"""The prediction heads in sub-pixel form: the same road probability without the full-size upsampling.

A RoadSeg+ head upsamples its 64-channel feature map bilinearly x2 to the
input size and applies a 3 x 3 convolution to two logits; the network
predicts the mean over its heads of ``softmax(logits)[road]``. At 1248 x 384
each head thus writes a 64 x 384 x 1248 tensor (123 MB) that only feeds a
two-channel convolution, the most wasteful step of inference on a CPU.

Both steps are linear, so for each of the four output phases ``(a, b)``
(output pixel ``(2i + a, 2j + b)``) the pair is one 3 x 3 convolution of the
*low-resolution* map ``F`` around ``(i, j)``: away from the image border,
bilinear x2 with half-pixel centres makes up-sampled row ``2i + a + t - 1``
(tap ``t``) a fixed blend of rows ``i - 1, i, i + 1`` of ``F``, and composing
those blends with the kernel gives the phase kernel
``K_ab = A_a^T W A_b``. The four phase outputs, computed at low resolution and
interleaved by a pixel shuffle, are the head's output everywhere except on
the two outermost output rows and columns on each side: there the original
convolution reads its zero padding instead of an upsampled row, and the
upsampling clamps at the edge where the phase convolution (which zero-pads
``F``, so that no separate padding pass is needed) reads zeros. Those lines
are computed the original way from two-row (two-column) strips of ``F``,
which hold every up-sampled row they need. The result equals
the original head to float rounding (about 1e-6 on the logits).

Two more exact simplifications: ``softmax(y)[road] = sigmoid(y_road -
y_other)``, so a head needs only the difference of its two kernels (one
output channel, four phase channels), and the mean of the heads' sigmoids is
what the network predicts. Inference engines use :class:`SubpixelHead`
through :func:`subpixel_probability`; training keeps the original heads.

Example:
    >>> import torch
    >>> from sneroadseg.model.decoder import Head
    >>> head = Head(8).eval()
    >>> x = torch.rand(1, 8, 6, 10)
    >>> want = torch.softmax(head(x), dim=1)[:, 1]
    >>> got = torch.sigmoid(SubpixelHead(head)(x))
    >>> tuple(got.shape), bool((got - want).abs().max() < 1e-6)
    ((1, 12, 20), True)
"""
from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import nn

#: ``BLEND[a, t, r]``: weight of low-resolution row ``i - 1 + r`` in the up-sampled row that tap ``t``
#: of a 3 x 3 kernel reads for output row ``2i + a`` (bilinear x2, half-pixel centres, interior rows).
BLEND = torch.tensor([[[0.75, 0.25, 0.0], [0.25, 0.75, 0.0], [0.0, 0.75, 0.25]],
                      [[0.25, 0.75, 0.0], [0.0, 0.75, 0.25], [0.0, 0.25, 0.75]]], dtype=torch.float64)


def phase_kernels(weight: torch.Tensor) -> torch.Tensor:
    """``O x C x 3 x 3`` kernel (applied after bilinear x2) -> ``4O x C x 3 x 3`` low-resolution phase kernels.

    Output channel ``4o + 2a + b`` is phase ``(a, b)`` of channel ``o``, the
    order :func:`torch.nn.functional.pixel_shuffle` interleaves. Composed in
    float64, returned in the kernel's dtype.
    """
    if weight.ndim != 4 or tuple(weight.shape[2:]) != (3, 3):
        raise ValueError(f"phase_kernels needs an O x C x 3 x 3 kernel, got shape {tuple(weight.shape)}")
    w = weight.detach().to(torch.float64)
    k = torch.einsum("atr,octu,bus->oabcrs", BLEND, w, BLEND)
    return k.reshape(4 * w.shape[0], w.shape[1], 3, 3).to(weight.dtype)


class SubpixelHead(nn.Module):
    """A trained :class:`~sneroadseg.model.decoder.Head` as ``F -> road logit difference`` at twice F's size.

    ``forward`` returns B x 2H x 2W ``y_road - y_other`` of the original
    head on ``F`` (B x C x H x W, H and W at least 2); its sigmoid is the
    head's road softmax.
    """

    weight: torch.Tensor
    bias: torch.Tensor

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        conv = getattr(head, "conv", None)
        if not isinstance(conv, nn.Conv2d) or conv.bias is None:
            raise ValueError(f"SubpixelHead needs a Head (a biased 3 x 3 convolution after bilinear x2), got {head}")
        w, b = conv.weight.detach(), conv.bias.detach()
        if w.shape[0] != 2:
            raise ValueError(f"SubpixelHead needs a two-class head, got {w.shape[0]} output channels")
        diff_w = (w[1] - w[0]).unsqueeze(0)  # 1 x C x 3 x 3
        diff_b = (b[1] - b[0]).reshape(1)
        self.register_buffer("weight", diff_w.clone())
        self.register_buffer("bias", diff_b.clone())
        # A module (not a functional call), so that engines can swap its implementation.
        self.phase_conv = nn.Conv2d(w.shape[1], 4, 3, padding=1).requires_grad_(False)
        with torch.no_grad():
            self.phase_conv.weight.copy_(phase_kernels(diff_w))
            self.phase_conv.bias.copy_(diff_b.repeat(4))  # type: ignore[union-attr]  # Conv2d(bias=True)

    def _direct(self, strip: torch.Tensor) -> torch.Tensor:
        """The original head (upsample, then convolve with zero padding) on a strip of F."""
        up = F.interpolate(strip, scale_factor=2.0, mode="bilinear", align_corners=False)
        return F.conv2d(up, self.weight, self.bias, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.pixel_shuffle(self.phase_conv(x), 2)  # B x 1 x 2H x 2W; right except on two lines per side
        # Rows first, over the full width; then columns over the full height (corners from either agree).
        y = torch.cat([self._direct(x[:, :, :2])[:, :, :2], y[:, :, 2:-2],
                       self._direct(x[:, :, -2:])[:, :, -2:]], dim=2)
        y = torch.cat([self._direct(x[:, :, :, :2])[:, :, :, :2], y[:, :, :, 2:-2],
                       self._direct(x[:, :, :, -2:])[:, :, :, -2:]], dim=3)
        return y[:, 0]


def subpixel_heads(heads: Iterable[nn.Module]) -> nn.ModuleList:
    """:class:`SubpixelHead` copies of ``heads`` (the originals are not changed)."""
    return nn.ModuleList(SubpixelHead(h) for h in heads)


def subpixel_probability(heads: nn.ModuleList, features: list[torch.Tensor]) -> torch.Tensor:
    """The mean of the heads' road probability (B x H x W) from their sub-pixel logit differences."""
    prob = torch.sigmoid(heads[0](features[0]))
    for head, f in zip(list(heads)[1:], features[1:]):
        prob = prob + torch.sigmoid(head(f))
    return prob / len(features)
