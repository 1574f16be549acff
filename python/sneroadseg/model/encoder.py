"""The encoder contract: what RoadSeg+ asks of a backbone, whatever its family.

RoadSeg+ never parses a backbone's parameter names. It asks the encoder:

* ``widths`` and ``strides``: channels and stride (2, 4, 8, 16, 32) of each
  level it owns; the decoder is sized from them;
* ``level(i, x)``: run level ``i`` on level ``i - 1``'s output;
* ``level_of(name)``: which level (0-based) a parameter or submodule name
  below the encoder belongs to, which is what pruning keeps and what
  ``count_parameters`` counts;
* ``conv_bn_pairs()``: the (parent, conv, BatchNorm) triples that folding
  may merge;
* ``adapt_state_dict(state)``: an ImageNet state dict of the family's own
  published names mapped onto this encoder (classifier dropped, deeper
  levels dropped, first layer adapted to ``in_channels``).

Every registered encoder passes the same contract tests
(``tests/test_encoder_contract.py``).
"""
from __future__ import annotations

import torch
from torch import nn

#: Output stride of encoder levels 0..4.
STRIDES = (2, 4, 8, 16, 32)


class Encoder(nn.Module):
    """Base class of RoadSeg+ backbones; subclasses fill in the methods below."""

    in_channels: int
    num_levels: int
    widths: tuple[int, ...]

    def _check(self, in_channels: int, num_levels: int) -> None:
        if isinstance(num_levels, bool) or not isinstance(num_levels, int) or not 1 <= num_levels <= 5:
            raise ValueError(f"num_levels must be in 1..5, got {num_levels!r}")
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels!r}")
        self.in_channels, self.num_levels = in_channels, num_levels

    @property
    def strides(self) -> tuple[int, ...]:
        return STRIDES[:self.num_levels]

    def level(self, index: int, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def levels(self, x: torch.Tensor) -> list[torch.Tensor]:
        """All level outputs of a single stream (no fusion), shallow to deep."""
        feats = []
        for i in range(self.num_levels):
            x = self.level(i, x)
            feats.append(x)
        return feats

    @classmethod
    def level_of(cls, name: str) -> int:
        raise NotImplementedError

    def conv_bn_pairs(self) -> list[tuple[nn.Module, str, str]]:
        """``(parent, conv name, bn name)`` where the BN directly consumes the conv's output.

        The default finds ``Sequential(..., conv, bn, ...)``; families with
        other patterns add theirs.
        """
        return sequential_pairs(self)

    def adapt_state_dict(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.num_levels:
            raise ValueError(f"level index must be in 0..{self.num_levels - 1}, got {index}")


def sequential_pairs(root: nn.Module) -> list[tuple[nn.Module, str, str]]:
    """Adjacent ``Conv2d`` -> ``BatchNorm2d`` children of every ``Sequential`` below ``root``."""
    pairs: list[tuple[nn.Module, str, str]] = []
    for mod in root.modules():
        if isinstance(mod, nn.Sequential):
            kids = mod._modules
            names = list(kids)
            pairs += [(mod, a, b) for a, b in zip(names, names[1:])
                      if isinstance(kids[a], nn.Conv2d) and isinstance(kids[b], nn.BatchNorm2d)]
    return pairs


def adapt_first_conv(weight: torch.Tensor, in_channels: int, key: str) -> torch.Tensor:
    """A 3-channel ImageNet first-layer kernel for ``in_channels`` inputs.

    For 1 channel the kernel is summed over RGB, so a grey input (R = G = B = d)
    gives exactly the ImageNet response to that grey image; other counts repeat
    the mean kernel scaled by 3 / C, for the same reason.
    """
    if weight.ndim != 4 or weight.shape[1] == in_channels:
        return weight
    if weight.shape[1] != 3:
        raise ValueError(f"{key} has {weight.shape[1]} input channels; only 3-channel "
                         f"weights can be adapted to {in_channels} channels")
    return (weight.sum(dim=1, keepdim=True) / in_channels).repeat(1, in_channels, 1, 1)
