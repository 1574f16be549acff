"""ResNet encoders with torchvision's parameter names, split into five levels.

The module tree mirrors torchvision's ``ResNet`` (``conv1``, ``bn1``,
``layer1.0.conv1``, ``layer1.0.downsample.0``, ...) so a state dict saved by
torchvision loads by name, but there is no classifier: RoadSeg+ only needs the
feature levels. An encoder built with ``num_levels < 5`` simply does not own
the deeper layers, which is how pruned networks stay small.

Encoder levels (``roadseg_plus.md``): 0 = conv1+bn1+relu (stride 2),
1 = maxpool+layer1 (stride 4), 2 = layer2, 3 = layer3, 4 = layer4 (stride 32).
"""
from __future__ import annotations

import torch
from torch import nn


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


def _conv1x1(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut."""

    expansion = 1

    def __init__(self, c_in: int, width: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + shortcut)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (strided, as torchvision's "ResNet v1.5") -> 1x1 expansion."""

    expansion = 4

    def __init__(self, c_in: int, width: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv1x1(c_in, width)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = _conv1x1(width, width * self.expansion)
        self.bn3 = nn.BatchNorm2d(width * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return self.relu(y + shortcut)


class ResNetEncoder(nn.Module):
    """A ResNet trunk returning one feature map per level.

    Args:
        block: ``BasicBlock`` or ``Bottleneck``.
        layers: blocks per stage, e.g. ``(2, 2, 2, 2)`` for ResNet-18.
        in_channels: input channels (3 for RGB/normals, 1 for raw depth).
        num_levels: how many encoder levels (1..5) this module owns.

    Example:
        >>> enc = ResNetEncoder(BasicBlock, (2, 2, 2, 2))
        >>> [tuple(f.shape) for f in enc.levels(torch.zeros(1, 3, 64, 64))][-1]
        (1, 512, 2, 2)
    """

    def __init__(self, block: type[BasicBlock] | type[Bottleneck], layers: tuple[int, ...],
                 in_channels: int = 3, num_levels: int = 5) -> None:
        super().__init__()
        if not 1 <= num_levels <= 5:
            raise ValueError(f"num_levels must be in 1..5, got {num_levels}")
        if in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels}")
        self.in_channels = in_channels
        self.num_levels = num_levels
        self.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.widths = [64] + [64 * 2 ** s * block.expansion for s in range(4)]
        self.widths = self.widths[:num_levels]
        c_in = 64
        for stage in range(num_levels - 1):
            width = 64 * 2 ** stage
            stride = 1 if stage == 0 else 2
            setattr(self, f"layer{stage + 1}", self._stage(block, c_in, width, layers[stage], stride))
            c_in = width * block.expansion
        if num_levels >= 2:
            self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self._kaiming_init()

    @staticmethod
    def _stage(block, c_in: int, width: int, blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or c_in != width * block.expansion:
            downsample = nn.Sequential(_conv1x1(c_in, width * block.expansion, stride),
                                       nn.BatchNorm2d(width * block.expansion))
        mods = [block(c_in, width, stride, downsample)]
        mods += [block(width * block.expansion, width) for _ in range(blocks - 1)]
        return nn.Sequential(*mods)

    def _kaiming_init(self) -> None:
        # The standard ResNet init (He et al.): fan-out Kaiming for convs, BN = identity.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def level(self, index: int, x: torch.Tensor) -> torch.Tensor:
        """Run encoder level ``index`` (0..num_levels-1) on the previous level's output."""
        if not 0 <= index < self.num_levels:
            raise ValueError(f"level index must be in 0..{self.num_levels - 1}, got {index}")
        if index == 0:
            return self.relu(self.bn1(self.conv1(x)))
        if index == 1:
            x = self.maxpool(x)
        return getattr(self, f"layer{index}")(x)

    def levels(self, x: torch.Tensor) -> list[torch.Tensor]:
        """All level outputs of a single stream (no fusion), shallow to deep."""
        feats = []
        for i in range(self.num_levels):
            x = self.level(i, x)
            feats.append(x)
        return feats
