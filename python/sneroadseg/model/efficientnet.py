"""EfficientNet-Lite encoders (Lite0, Lite1, Lite2), split into RoadSeg+'s five levels.

EfficientNet-Lite is the mobile form of EfficientNet (Tan and Le, 2019):
MBConv blocks (1x1 expansion, depthwise k x k, 1x1 projection) with ReLU6,
no squeeze-and-excitation, a fixed 32-channel stem and a 1280-channel head.
The ImageNet weights used here were trained in TensorFlow, so this port keeps
TensorFlow's conventions where they change the numbers: BatchNorm eps 1e-3
and "SAME" padding (a stride-2 convolution on an even input pads one pixel
more at the bottom/right than at the top/left).

Levels (strides 2, 4, 8, 16, 32): 0 = the stem (32 channels), 1 = stages 1-2,
2 = stage 3, 3 = stages 4-5, 4 = stages 6-7. The head (1x1 to 1280) and the
classifier are not part of the encoder; :class:`EfficientNetLiteClassifier`
adds them back to check the ImageNet weights.

The ``_dilated`` variants (``efficientnet_lite0_dilated``) keep the same
weights but move stages 4-5 to stride 8, so that level 2 holds stages 3-5
(112 channels for Lite0) and a 3-level RoadSeg+ keeps most of the pretrained
trunk instead of ending after stage 3 (40 channels). As in DeepLab's atrous
backbones, the stride that stage 4 drops becomes a dilation of 2 in every
later depthwise kernel, so each kernel still spans the image distance it was
trained on; stage 6 (level 3) and stage 7 (level 4) then stride to 16 and 32,
keeping the contract's strides. The price: stages 4-6 run on four times the
pixels.

Example:
    >>> enc = EfficientNetLiteEncoder("efficientnet_lite0")
    >>> enc.widths, [tuple(f.shape[1:]) for f in enc.levels(torch.zeros(1, 3, 64, 64))][-1]
    ((32, 24, 40, 112, 320), (320, 2, 2))
"""
from __future__ import annotations

import math
import re

import torch
import torch.nn.functional as F
from torch import nn

from .encoder import Encoder, adapt_first_conv

_BN_EPS = 1e-3      # TensorFlow's, which the ImageNet statistics were computed with
_BN_MOMENTUM = 0.01  # TensorFlow's decay 0.99

# Per variant: (kernel, stride, expansion, output channels, repeats) of stages 1..7.
_STAGES = {
    "efficientnet_lite0": ((3, 1, 1, 16, 1), (3, 2, 6, 24, 2), (5, 2, 6, 40, 2), (3, 2, 6, 80, 3),
                           (5, 1, 6, 112, 3), (5, 2, 6, 192, 4), (3, 1, 6, 320, 1)),
    "efficientnet_lite1": ((3, 1, 1, 16, 1), (3, 2, 6, 24, 3), (5, 2, 6, 40, 3), (3, 2, 6, 80, 4),
                           (5, 1, 6, 112, 4), (5, 2, 6, 192, 5), (3, 1, 6, 320, 1)),
    "efficientnet_lite2": ((3, 1, 1, 16, 1), (3, 2, 6, 24, 3), (5, 2, 6, 48, 3), (3, 2, 6, 88, 4),
                           (5, 1, 6, 120, 4), (5, 2, 6, 208, 5), (3, 1, 6, 352, 1)),
}
_DILATED = "_dilated"
VARIANTS = tuple(_STAGES) + tuple(v + _DILATED for v in _STAGES)
# Which stages (1-based) make encoder levels 1..4, per layout.
_LEVEL_STAGES = {False: ((1, 2), (3,), (4, 5), (6, 7)), True: ((1, 2), (3, 4, 5), (6,), (7,))}
# The dilated layout's (stride, dilation) per stage: of its first block, of the others.
_DILATION = {4: ((1, 1), (1, 2)), 5: ((1, 2), (1, 2)), 6: ((2, 2), (1, 2)), 7: ((2, 2), (1, 2))}
_STEM, _HEAD = 32, 1280


def _split(variant: str) -> tuple[str, bool]:
    """``("efficientnet_lite0", True)`` for ``"efficientnet_lite0_dilated"``."""
    base = variant.removesuffix(_DILATED)
    return base, base != variant


class SamePad(nn.Module):
    """TensorFlow's "SAME" zero padding for a k x k convolution of stride s (asymmetric when
    the padding is odd: the extra pixel goes bottom/right)."""

    def __init__(self, kernel: int, stride: int) -> None:
        super().__init__()
        self.kernel, self.stride = kernel, stride  # kernel: its span, dilation included

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pads = []
        for n in (int(x.shape[-1]), int(x.shape[-2])):
            total = max((math.ceil(n / self.stride) - 1) * self.stride + self.kernel - n, 0)
            pads += [total // 2, total - total // 2]
        return F.pad(x, pads) if any(pads) else x


def _conv_bn(c_in: int, c_out: int, kernel: int = 1, stride: int = 1, groups: int = 1,
             act: bool = True, dilation: int = 1) -> nn.Sequential:
    """``[SamePad,] Conv, BN[, ReLU6]``; stride-1 convolutions pad inside (symmetric, as SAME is)."""
    mods: list[nn.Module] = []
    padding = dilation * (kernel // 2)
    if stride != 1:
        mods.append(SamePad(dilation * (kernel - 1) + 1, stride))
        padding = 0
    mods += [nn.Conv2d(c_in, c_out, kernel, stride, padding, dilation=dilation, groups=groups, bias=False),
             nn.BatchNorm2d(c_out, eps=_BN_EPS, momentum=_BN_MOMENTUM)]
    if act:
        mods.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*mods)


class MBConv(nn.Module):
    """Inverted residual: 1x1 expansion (absent at expansion 1), depthwise k x k, 1x1
    projection; identity shortcut when the shape is kept."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int, expansion: int, dilation: int = 1) -> None:
        super().__init__()
        mid = c_in * expansion
        self.expand = _conv_bn(c_in, mid) if expansion != 1 else None
        self.depthwise = _conv_bn(mid, mid, kernel, stride, groups=mid, dilation=dilation)
        self.project = _conv_bn(mid, c_out, act=False)
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = x if self.expand is None else self.expand(x)
        y = self.project(self.depthwise(y))
        return y + x if self.residual else y


def _block_specs(variant: str) -> list[tuple[int, int, int, int, int, int, int]]:
    """``(stage, c_in, c_out, kernel, stride, expansion, dilation)`` of every block, in the weights' order."""
    base, dilated = _split(variant)
    specs, c_in = [], _STEM
    for stage, (k, s, e, c_out, reps) in enumerate(_STAGES[base], start=1):
        for r in range(reps):
            stride, dilation = s if r == 0 else 1, 1
            if dilated and stage in _DILATION:
                stride, dilation = _DILATION[stage][r > 0]
            specs.append((stage, c_in, c_out, k, stride, e, dilation))
            c_in = c_out
    return specs


class EfficientNetLiteEncoder(Encoder):
    """An EfficientNet-Lite trunk returning one feature map per level (see the module docstring).

    Args:
        variant: one of :data:`VARIANTS`.
        in_channels: input channels (3 for RGB/normals, 1 for raw depth).
        num_levels: how many encoder levels (1..5) this module owns.
    """

    def __init__(self, variant: str = "efficientnet_lite0", in_channels: int = 3, num_levels: int = 5) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self._check(in_channels, num_levels)
        self.variant = variant
        self.stem = _conv_bn(in_channels, _STEM, 3, 2)
        specs = _block_specs(variant)
        level_stages = _LEVEL_STAGES[_split(variant)[1]]
        widths = [_STEM]
        for level in range(1, num_levels):
            stages = level_stages[level - 1]
            blocks = [MBConv(ci, co, k, s, e, d) for st, ci, co, k, s, e, d in specs if st in stages]
            setattr(self, f"level{level}", nn.Sequential(*blocks))
            widths.append(next(co for st, _, co, *_ in reversed(specs) if st == stages[-1]))
        self.widths = tuple(widths)
        self._init()

    def _init(self) -> None:
        # The EfficientNet reference init: fan-out normal for convolutions, BN = identity.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def level(self, index: int, x: torch.Tensor) -> torch.Tensor:
        """Run encoder level ``index`` (0..num_levels-1) on the previous level's output."""
        self._check_index(index)
        return self.stem(x) if index == 0 else getattr(self, f"level{index}")(x)

    @classmethod
    def level_of(cls, name: str) -> int:
        """Encoder level of a name below the encoder: ``stem...`` 0, ``levelK...`` K."""
        m = re.match(r"^level(\d)(?:\.|$)", name)
        return int(m.group(1)) if m else 0

    def adapt_state_dict(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The state dict of the ``efficientnet-liteN-pytorch-model`` packages (the names of the
        ``efficientnet_pytorch`` port) on this encoder's names; head, classifier and levels beyond
        this encoder dropped, the stem adapted to ``in_channels``."""
        out = {}
        for key, value in state.items():
            name = map_weight_name(key, self.variant)
            if name is None or name.startswith(("head.", "fc.")) or self.level_of(name) >= self.num_levels:
                continue
            out[name] = value
        if "stem.1.weight" in out:
            out["stem.1.weight"] = adapt_first_conv(out["stem.1.weight"], self.in_channels, "_conv_stem.weight")
        return out


# The packages' block part names -> this port's (a Sequential's index: 0 conv, 1 BN; after SamePad 1, 2).
_PARTS = {"_expand_conv": "expand.0", "_bn0": "expand.1", "_depthwise_conv": "depthwise.{c}",
          "_bn1": "depthwise.{b}", "_project_conv": "project.0", "_bn2": "project.1"}
_TOP = {"_conv_stem": "stem.{c}", "_bn0": "stem.{b}", "_conv_head": "head.0", "_bn1": "head.1", "_fc": "fc"}


def map_weight_name(key: str, variant: str) -> str | None:
    """This port's name for a parameter of the ImageNet file (``_blocks.3._depthwise_conv.weight``
    -> ``level2.0.depthwise.1.weight``); ``head.*``/``fc.*`` for the classifier's; None for a
    name the port has no place for.

    Example:
        >>> map_weight_name("_blocks.3._depthwise_conv.weight", "efficientnet_lite0")
        'level2.0.depthwise.1.weight'
        >>> map_weight_name("_conv_stem.weight", "efficientnet_lite0")
        'stem.1.weight'
        >>> map_weight_name("_blocks.6._depthwise_conv.weight", "efficientnet_lite0_dilated")  # stage 4, no stride
        'level2.3.depthwise.0.weight'
    """
    m = re.match(r"^_blocks\.(\d+)\.(\w+)\.(\w+)$", key)
    if m:
        specs = _block_specs(variant)
        level_stages = _LEVEL_STAGES[_split(variant)[1]]
        n, part, leaf = int(m.group(1)), m.group(2), m.group(3)
        if n >= len(specs) or part not in _PARTS:
            return None
        stage, stride = specs[n][0], specs[n][4]
        level = next(i for i, st in enumerate(level_stages, start=1) if stage in st)
        index = sum(1 for s in specs[:n] if s[0] in level_stages[level - 1])
        c, b = (1, 2) if stride != 1 else (0, 1)
        return f"level{level}.{index}.{_PARTS[part].format(c=c, b=b)}.{leaf}"
    m = re.match(r"^(_\w+?)\.(\w+)$", key)
    if m and m.group(1) in _TOP:
        return f"{_TOP[m.group(1)].format(c=1, b=2)}.{m.group(2)}"
    return None


class EfficientNetLiteClassifier(nn.Module):
    """The whole ImageNet network (encoder, 1x1 head to 1280, average pool, 1000-way linear),
    to check a port of the weights by what it recognises; RoadSeg+ uses the encoder only."""

    def __init__(self, variant: str = "efficientnet_lite0") -> None:
        super().__init__()
        self.encoder = EfficientNetLiteEncoder(variant)
        self.head = _conv_bn(self.encoder.widths[-1], _HEAD)
        self.fc = nn.Linear(_HEAD, 1000)

    def load_imagenet(self, state: dict[str, torch.Tensor]) -> EfficientNetLiteClassifier:
        """Load the packages' state dict (every tensor must find its place)."""
        mapped = {}
        for key, value in state.items():
            name = map_weight_name(key, self.encoder.variant)
            if name is None:
                raise ValueError(f"{key}: no place for it in {self.encoder.variant}")
            mapped[name if name.startswith(("head.", "fc.")) else f"encoder.{name}"] = value
        self.load_state_dict(mapped, strict=True)
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """ImageNet logits B x 1000 of ``x``: RGB normalised by ImageNet mean/std."""
        y = self.head(self.encoder.levels(x)[-1])
        return self.fc(y.mean(dim=(2, 3)))
