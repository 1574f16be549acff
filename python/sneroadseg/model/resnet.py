"""ResNet encoders with torchvision's parameter names, split into five levels.

The module tree mirrors torchvision's ``ResNet`` (``conv1``, ``bn1``,
``layer1.0.conv1``, ``layer1.0.downsample.0``, ...) so a state dict saved by
torchvision loads by name, but there is no classifier: RoadSeg+ only needs the
feature levels. An encoder built with ``num_levels < 5`` simply does not own
the deeper layers, which is how pruned networks stay small.

Encoder levels (docs/model.md): 0 = conv1+bn1+relu (stride 2),
1 = maxpool+layer1 (stride 4), 2 = layer2, 3 = layer3, 4 = layer4 (stride 32).
"""
from __future__ import annotations

import re

import torch
from torch import nn

from .encoder import Encoder, adapt_first_conv, sequential_pairs

# torchvision's classifier; RoadSeg+ has none, so these keys are dropped on load.
_CLASSIFIER = re.compile(r"^fc\.")
_LAYER = re.compile(r"^layer(\d)(?:\.|$)")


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


class ResNetEncoder(Encoder):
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
        self._check(in_channels, num_levels)
        self.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.widths = tuple([64] + [64 * 2 ** s * block.expansion for s in range(4)])[:num_levels]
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
        self._check_index(index)
        if index == 0:
            return self.relu(self.bn1(self.conv1(x)))
        if index == 1:
            x = self.maxpool(x)
        return getattr(self, f"layer{index}")(x)

    @classmethod
    def level_of(cls, name: str) -> int:
        """Encoder level (0..4) of a name below the encoder: ``conv1``/``bn1`` 0, ``maxpool`` 1,
        ``layerK...`` K; the encoder itself ("") 0."""
        m = _LAYER.match(name)
        if m:
            return int(m.group(1))
        return 1 if name.split(".")[0] == "maxpool" else 0

    def conv_bn_pairs(self) -> list[tuple[nn.Module, str, str]]:
        """The downsample ``Sequential(conv, bn)`` pairs, and torchvision's ``convK``/``bnK``
        attributes, which the stem and every block apply back to back."""
        pairs = sequential_pairs(self)
        for mod in self.modules():
            kids = mod._modules
            for k in (1, 2, 3):
                a, b = f"conv{k}", f"bn{k}"
                if isinstance(kids.get(a), nn.Conv2d) and isinstance(kids.get(b), nn.BatchNorm2d):
                    pairs.append((mod, a, b))
        return pairs

    def adapt_state_dict(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A torchvision ResNet state dict fitted to this encoder: ``fc.*`` (the ImageNet
        classifier) dropped, ``layerK.*`` beyond its levels dropped (a pruned encoder), a
        3-channel ``conv1.weight`` adapted to ``in_channels`` (:func:`adapt_first_conv`)."""
        out = {}
        for key, value in state.items():
            if _CLASSIFIER.match(key) or self.level_of(key) >= self.num_levels:
                continue
            out[key] = value
        if "conv1.weight" in out:
            out["conv1.weight"] = adapt_first_conv(out["conv1.weight"], self.in_channels, "conv1.weight")
        return out
