"""The encoder registry and loading of local torchvision-format weights.

Example:
    >>> enc = build_encoder("resnet18", in_channels=1)
    >>> ENCODERS["resnet50"].widths
    (64, 256, 512, 1024, 2048)
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

import torch

from .resnet import BasicBlock, Bottleneck, ResNetEncoder
from .weights import describe_mismatch, safe_load


@dataclass(frozen=True)
class EncoderSpec:
    """How to build one backbone, and its channel width per level c0..c4."""

    block: type
    layers: tuple[int, int, int, int]
    widths: tuple[int, int, int, int, int]


_BASIC_W = (64, 64, 128, 256, 512)
_BOTTLE_W = (64, 256, 512, 1024, 2048)

ENCODERS: dict[str, EncoderSpec] = {
    "resnet18": EncoderSpec(BasicBlock, (2, 2, 2, 2), _BASIC_W),
    "resnet34": EncoderSpec(BasicBlock, (3, 4, 6, 3), _BASIC_W),
    "resnet50": EncoderSpec(Bottleneck, (3, 4, 6, 3), _BOTTLE_W),
    "resnet101": EncoderSpec(Bottleneck, (3, 4, 23, 3), _BOTTLE_W),
    "resnet152": EncoderSpec(Bottleneck, (3, 8, 36, 3), _BOTTLE_W),
}


def encoder_spec(name: str) -> EncoderSpec:
    """The registry entry for ``name``, or a ValueError listing the known backbones."""
    if name not in ENCODERS:
        raise ValueError(f"backbone must be one of {sorted(ENCODERS)}, got {name!r}")
    return ENCODERS[name]


def build_encoder(name: str, in_channels: int = 3, num_levels: int = 5) -> ResNetEncoder:
    """A Kaiming-initialised encoder of backbone ``name`` owning levels 0..num_levels-1."""
    spec = encoder_spec(name)
    return ResNetEncoder(spec.block, spec.layers, in_channels=in_channels, num_levels=num_levels)


# torchvision's classifier; RoadSeg+ has none, so these keys are dropped on load.
_CLASSIFIER = re.compile(r"^fc\.")
_LAYER = re.compile(r"^layer(\d)\.")


def adapt_state_dict(encoder: ResNetEncoder, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Fit a torchvision ResNet state dict to ``encoder``.

    - ``fc.*`` (the ImageNet classifier) is dropped: the encoders have no head.
    - ``layerK.*`` beyond the encoder's levels is dropped (a pruned encoder).
    - A 3-channel ``conv1.weight`` loaded into a conv1 with another channel
      count: for 1 channel the kernel is summed over RGB, which makes a grey
      input (R = G = B = d) give exactly the ImageNet response to that grey
      image; other counts repeat the mean kernel (scaled by 3 / C, same reason).
    """
    out = {}
    for key, value in state.items():
        if _CLASSIFIER.match(key):
            continue
        m = _LAYER.match(key)
        if m and int(m.group(1)) >= encoder.num_levels:
            continue
        out[key] = value
    w = out.get("conv1.weight")
    if w is not None and w.ndim == 4 and w.shape[1] != encoder.in_channels:
        if w.shape[1] != 3:
            raise ValueError(f"conv1.weight has {w.shape[1]} input channels; only 3-channel "
                             f"weights can be adapted to {encoder.in_channels} channels")
        c = encoder.in_channels
        mean = w.sum(dim=1, keepdim=True) / c
        out["conv1.weight"] = mean.repeat(1, c, 1, 1)
    return out


def load_pretrained(encoder: ResNetEncoder, path: str | os.PathLike) -> ResNetEncoder:
    """Load a local torchvision-format ResNet state dict file into ``encoder`` (in place).

    The file is read with ``torch.load(weights_only=True)``, so it cannot run
    code. Nothing is downloaded. BN affine parameters and running statistics
    are kept as loaded (not re-initialised). Raises ValueError when keys or
    shapes do not match, e.g. ResNet-50 weights into a ResNet-18 encoder.

    Example:
        >>> import tempfile, os
        >>> enc = build_encoder("resnet18")
        >>> p = os.path.join(tempfile.mkdtemp(), "r18.pth")
        >>> torch.save(enc.state_dict(), p)
        >>> load_pretrained(build_encoder("resnet18"), p).num_levels
        5
    """
    state = safe_load(path, "weights")
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path}: expected a state dict (name -> tensor), got {type(state).__name__}")
    state = adapt_state_dict(encoder, state)
    problem = describe_mismatch(encoder.state_dict(), state)
    if problem:
        raise ValueError(f"{path}: does not fit this encoder: {problem}")
    encoder.load_state_dict(state, strict=True)
    return encoder
