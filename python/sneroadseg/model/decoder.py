"""The nested (UNet++-style) decoder and the five prediction heads of RoadSeg+.

Node ``F^{i,j}`` (j >= 1, i + j <= 4) concatenates the same-level nodes
``F^{i,0..j-1}`` with ``Up(F^{i+1,j-1})`` and runs a Block. Node ``(i, j)``
belongs to network level ``i + j + 1``: it is the first level whose pruned
network needs it. Head ``j`` (``Y_{j+1}``) reads ``F^{0,j}``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _conv_bn_relu(c_in: int, c_out: int) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]


class Up(nn.Module):
    """Bilinear x2, then conv3x3 (c_{i+1} -> c_i) + BN + ReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(*_conv_bn_relu(c_in, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
        return self.conv(x)


class Block(nn.Module):
    """(conv3x3 -> BN -> ReLU) twice, output width c_i."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.body = nn.Sequential(*_conv_bn_relu(c_in, c_out), *_conv_bn_relu(c_out, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class Node(nn.Module):
    """Decoder node F^{i,j}: Up of the deeper node, concat with the skips, Block."""

    def __init__(self, c_i: int, c_deeper: int, j: int) -> None:
        super().__init__()
        self.up = Up(c_deeper, c_i)
        self.block = Block((j + 1) * c_i, c_i)

    def forward(self, skips: list[torch.Tensor], deeper: torch.Tensor) -> torch.Tensor:
        return self.block(torch.cat([*skips, self.up(deeper)], dim=1))


class Head(nn.Module):
    """Bilinear x2 to the input size, then conv3x3 to 2 logits (no BN/ReLU on logits)."""

    def __init__(self, c0: int, num_classes: int = 2) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c0, num_classes, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
        return self.conv(x)


class NestedDecoder(nn.Module):
    """All nodes F^{i,j} with j >= 1 and i + j <= levels - 1.

    Nodes are stored as ``nodes["i_j"]`` so parameter names say where they sit.

    Example:
        >>> dec = NestedDecoder((64, 64, 128, 256, 512), levels=3)
        >>> sorted(dec.nodes)
        ['0_1', '0_2', '1_1']
    """

    def __init__(self, widths: tuple[int, ...], levels: int) -> None:
        super().__init__()
        self.levels = levels
        self.nodes = nn.ModuleDict()
        for j in range(1, levels):
            for i in range(0, levels - j):
                self.nodes[f"{i}_{j}"] = Node(widths[i], widths[i + 1], j)

    def forward(self, encoded: list[torch.Tensor], levels: int) -> list[torch.Tensor]:
        """``F^{0,0..levels-1}`` from the fused encoder features ``F^{0..levels-1,0}``.

        Only the nodes of network level ``levels`` are run; column by column
        so every node's inputs exist when it runs.
        """
        grid: dict[tuple[int, int], torch.Tensor] = {(i, 0): f for i, f in enumerate(encoded[:levels])}
        for j in range(1, levels):
            for i in range(0, levels - j):
                skips = [grid[(i, k)] for k in range(j)]
                grid[(i, j)] = self.nodes[f"{i}_{j}"](skips, grid[(i + 1, j - 1)])
        return [grid[(0, j)] for j in range(levels)]
