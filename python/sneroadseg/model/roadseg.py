"""RoadSeg+: two encoder streams fused by summation, a nested decoder, five heads.

See ``docs/model.md``. The one idea that shapes this file:
network level ``L`` needs encoder levels ``0..L-1``, decoder nodes with
``i + j <= L - 1`` and heads ``Y_1..Y_L`` -- so every computation below takes
``levels`` and runs nothing deeper, and :func:`level_of` tells, for any
submodule name, the first network level that uses it.
"""
from __future__ import annotations

import copy
import re
from collections.abc import Sequence

import torch
from torch import nn

from .decoder import Head, NestedDecoder
from .encoders import build_encoder, encoder_class, encoder_spec
from .inference import road_probability

MAX_LEVELS = 5
NORMALIZATIONS = ("none", "imagenet")
MISSING_NORMALS = ("zeros", "skip")  # see RoadSegPlus(missing_normals=...)
# ImageNet statistics used by torchvision's pretrained ResNets.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def nearest_valid_size(n: int, multiple: int = 32) -> int:
    """The multiple of ``multiple`` closest to ``n`` (at least one multiple)."""
    return max(multiple, int(round(n / multiple)) * multiple)


def check_input_shape(*, size: tuple[int, int]) -> tuple[int, int]:
    """``size = (W, H)`` of a network input, or ValueError unless both are positive multiples of 32.

    The message names the nearest valid size, so the fix is one copy-paste.

    Example:
        >>> check_input_shape(size=(1248, 384))
        (1248, 384)
        >>> check_input_shape(size=(1242, 375))
        Traceback (most recent call last):
        ...
        ValueError: input size 1242 x 375 (W x H) is not a multiple of 32 on both sides; the nearest valid size is 1248 x 384
    """
    w, h = size
    for name, v in (("height", h), ("width", w)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"input {name} must be a positive integer, got {v!r}")
    if h % 32 or w % 32:
        raise ValueError(
            f"input size {w} x {h} (W x H) is not a multiple of 32 on both sides; the nearest "
            f"valid size is {nearest_valid_size(w)} x {nearest_valid_size(h)}")
    return w, h


#: Largest network input (W x H pixels) that training, prediction and export accept:
#: 2048 x 2048, 8.7 times a KITTI frame (1248 x 384). Checked before anything is allocated.
MAX_INPUT_PIXELS = 2048 * 2048


def check_size(size: Sequence[int], name: str = "size") -> tuple[int, int]:
    """``size`` as ``(W, H)`` ints, or ``ValueError`` naming the nearest valid size.

    Sides must be whole numbers (``(1.5, 2.7)`` is refused, not truncated)
    and ``W * H`` at most :data:`MAX_INPUT_PIXELS`.
    """
    try:
        if isinstance(size, (str, bytes)) or len(size) != 2:
            raise TypeError
        vals = [v.item() if hasattr(v, "item") else v for v in size]
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v for v in vals):
            raise TypeError
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be (W, H) whole numbers, got {size!r}") from None
    w, h = (int(v) for v in vals)
    if w <= 0 or h <= 0 or w % 32 or h % 32:
        nw, nh = nearest_valid_size(max(w, 1)), nearest_valid_size(max(h, 1))
        raise ValueError(f"{name} {w}x{h} is not a multiple of 32; nearest valid size is {nw}x{nh}")
    if w * h > MAX_INPUT_PIXELS:
        raise ValueError(f"{name} {w}x{h} is more than the limit of {MAX_INPUT_PIXELS} pixels "
                         "(sneroadseg.model.MAX_INPUT_PIXELS, e.g. 2048x2048)")
    return w, h


def check_levels(levels: int, available: int = MAX_LEVELS) -> int:
    """``levels`` as an int in 1..available, or a ValueError saying what is allowed."""
    if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= available:
        raise ValueError(f"levels must be an integer in 1..{available}, got {levels!r}")
    return levels


_ENC = re.compile(r"^(rgb_encoder|normal_encoder)(?:\.(.*))?$")
_NODE = re.compile(r"^decoder\.nodes\.(\d)_(\d)")
_HEAD = re.compile(r"^heads\.(\d)")


def level_of(name: str, backbone: str = "resnet18") -> int:
    """The first network level (1..5) that computes submodule/parameter ``name`` of a RoadSeg+
    of ``backbone``; the encoder's part is the encoder's answer (``Encoder.level_of``).

    Containers shared by every level (the model itself, ``decoder``,
    ``heads``, ...) are level 1.

    Example:
        >>> level_of("rgb_encoder.layer2.0.conv1.weight"), level_of("decoder.nodes.1_2.up")
        (3, 4)
        >>> level_of("normal_encoder.level3.0.expand.0.weight", "efficientnet_lite0")
        4
    """
    m = _ENC.match(name)
    if m:
        return encoder_class(backbone).level_of(m.group(2) or "") + 1
    m = _NODE.match(name)
    if m:
        return int(m.group(1)) + int(m.group(2)) + 1
    m = _HEAD.match(name)
    if m:
        return int(m.group(1)) + 1
    return 1


class RoadSegPlus(nn.Module):
    """The RoadSeg+ data-fusion network with deep supervision, prunable by level.

    Args:
        backbone: one of ``ENCODERS`` (resnet18..152, efficientnet_lite0..2, efficientnet_lite0/2_dilated),
            both streams.
        levels: network levels this model owns (1..5); a 5-level model can be
            run at, or pruned to, any smaller level.
        normal_channels: channels of the second stream (3 = SNE+ normals, 1 = depth).
        normalize: ``"imagenet"`` applies ImageNet mean/std to the RGB input
            inside the model (use with ImageNet weights), ``"none"`` leaves [0, 1].
        missing_normals: what a sample whose normal map is all zero (a frame
            without depth) does. ``"zeros"`` (the paper's network): the zeros
            pass through the normal stream like any map. ``"skip"``: the
            normal stream adds nothing for that sample, and in training such
            samples stay out of the normal stream's BatchNorm statistics, so
            that frames without depth do not skew what frames with depth see.

    Inputs are ``rgb`` B x 3 x H x W in [0, 1] and ``normals`` B x C x H x W in
    [-1, 1], with H and W multiples of 32.

    Example:
        >>> model = RoadSegPlus("resnet18", levels=5).eval()
        >>> rgb, nrm = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64) * 2 - 1
        >>> [tuple(y.shape) for y in model(rgb, nrm)][0]
        (1, 2, 64, 64)
        >>> model.predict(rgb, nrm, levels=3).shape
        torch.Size([1, 64, 64])
    """

    def __init__(self, backbone: str = "resnet18", levels: int = MAX_LEVELS,
                 normal_channels: int = 3, normalize: str = "none", missing_normals: str = "zeros") -> None:
        super().__init__()
        spec = encoder_spec(backbone)
        check_levels(levels)
        if isinstance(normal_channels, bool) or not isinstance(normal_channels, int) or normal_channels < 1:
            raise ValueError(f"normal_channels must be a positive integer, got {normal_channels!r}")
        if normalize not in NORMALIZATIONS:
            raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
        if missing_normals not in MISSING_NORMALS:
            raise ValueError(f"missing_normals must be one of {MISSING_NORMALS}, got {missing_normals!r}")
        self.backbone = backbone
        self.levels = levels
        self.normal_channels = normal_channels
        self.normalize = normalize
        self.missing_normals = missing_normals
        self.widths = spec.widths
        self.rgb_encoder = build_encoder(backbone, 3, levels)
        self.normal_encoder = build_encoder(backbone, normal_channels, levels)
        self.decoder = NestedDecoder(spec.widths, levels)
        self.heads = nn.ModuleList(Head(spec.widths[0]) for _ in range(levels))
        self.folded = False  # True on the inference-only copies fold_batchnorm() makes

    @property
    def config(self) -> dict:
        """Everything needed to rebuild this architecture (JSON-serialisable)."""
        return {"backbone": self.backbone, "levels": self.levels,
                "normal_channels": self.normal_channels, "normalize": self.normalize,
                "missing_normals": self.missing_normals}

    def level_of(self, name: str) -> int:
        """:func:`level_of` for this model's backbone."""
        return level_of(name, self.backbone)

    # ----------------------------------------------------------------- checks
    def _levels(self, levels: int | None) -> int:
        return self.levels if levels is None else check_levels(levels, self.levels)

    def check_inputs(self, rgb: torch.Tensor, normals: torch.Tensor, *, pad: bool = False) -> None:
        """ValueError naming the argument unless rgb/normals fit this model."""
        for name, t, c in (("rgb", rgb, 3), ("normals", normals, self.normal_channels)):
            if not isinstance(t, torch.Tensor):
                raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
            if t.ndim != 4:
                raise ValueError(f"{name} must be B x {c} x H x W, got shape {tuple(t.shape)}")
            if t.shape[1] != c:
                raise ValueError(f"{name} must have {c} channels (B x {c} x H x W), got shape {tuple(t.shape)}")
            if not t.is_floating_point():
                raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
        if rgb.shape[0] != normals.shape[0] or rgb.shape[2:] != normals.shape[2:]:
            raise ValueError(f"rgb and normals differ in batch or size: {tuple(rgb.shape)} vs {tuple(normals.shape)}")
        h, w = int(rgb.shape[2]), int(rgb.shape[3])
        if rgb.shape[0] == 0 or h == 0 or w == 0:
            raise ValueError(f"rgb and normals are empty (shape {tuple(rgb.shape)}); nothing to pad or predict")
        if not pad:
            check_input_shape(size=(w, h))
        if not bool(torch.isfinite(rgb).all()) or not bool(torch.isfinite(normals).all()):
            raise ValueError("rgb and normals must be finite (found NaN or inf)")

    # ---------------------------------------------------------------- compute
    def _encode(self, rgb: torch.Tensor, normals: torch.Tensor, levels: int) -> list[torch.Tensor]:
        """Fused features F^{0..levels-1,0}: the RGB stream continues with rgb + normal."""
        if self.normalize == "imagenet":
            # Constants made per call rather than buffers: no state to go stale
            # (e.g. after `to_empty`), and they export as graph constants.
            mean = torch.tensor(IMAGENET_MEAN, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
            std = torch.tensor(IMAGENET_STD, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
            rgb = (rgb - mean) / std
        keep = None
        if self.missing_normals == "skip":
            has = normals.flatten(1).abs().amax(dim=1) > 0
            if self.training:
                return self._encode_skipping(rgb, normals, has, levels)
            # Eval: BatchNorm is per-sample affine, so masking the term is the same as
            # skipping the sample, and it exports as a plain graph.
            keep = has.to(rgb.dtype).view(-1, 1, 1, 1)
        x, n = rgb, normals
        fused = []
        for i in range(levels):
            n = self.normal_encoder.level(i, n)
            x = self.rgb_encoder.level(i, x) + (n if keep is None else n * keep)
            fused.append(x)
        return fused

    def _encode_skipping(self, rgb: torch.Tensor, normals: torch.Tensor, has: torch.Tensor,
                         levels: int) -> list[torch.Tensor]:
        """Training-mode _encode where only the samples with normals (``has``) enter the normal
        stream, so that its BatchNorm batch (and running) statistics are those of real normal maps."""
        idx = torch.nonzero(has).flatten()
        x, n, fused = rgb, normals.index_select(0, idx), []
        for i in range(levels):
            x = self.rgb_encoder.level(i, x)
            if idx.numel():
                n = self.normal_encoder.level(i, n)
                x = x.index_add(0, idx, n)
            fused.append(x)
        return fused

    def _logits(self, rgb: torch.Tensor, normals: torch.Tensor, levels: int) -> list[torch.Tensor]:
        top = self.decoder(self._encode(rgb, normals, levels), levels)
        return [self.heads[j](f) for j, f in enumerate(top)]

    def _probability(self, rgb: torch.Tensor, normals: torch.Tensor, levels: int) -> torch.Tensor:
        """Mean over heads 1..levels of softmax(Y_i)[:, 1] (no input checks; used by export)."""
        return road_probability(self._logits(rgb, normals, levels))

    def forward(self, rgb: torch.Tensor, normals: torch.Tensor, levels: int | None = None) -> list[torch.Tensor]:
        """Logits ``[Y_1, ..., Y_levels]``, each B x 2 x H x W (for the deep-supervision loss)."""
        levels = self._levels(levels)
        self.check_inputs(rgb, normals)
        return self._logits(rgb, normals, levels)

    @torch.no_grad()
    def predict(self, rgb: torch.Tensor, normals: torch.Tensor, levels: int | None = None,
                *, pad: bool = False) -> torch.Tensor:
        """Road probability B x H x W of the ``levels``-level network (default: all).

        Nothing beyond ``levels`` is computed. Runs under ``no_grad``; call
        ``model.eval()`` first (in train mode BN uses batch statistics).
        With ``pad=True`` any size is accepted: the inputs are padded at the
        bottom/right by edge replication to the next multiple of 32 and the
        result is cropped back; otherwise a size that is not a multiple of 32
        raises ValueError naming the nearest valid size.
        """
        levels = self._levels(levels)
        self.check_inputs(rgb, normals, pad=pad)
        h, w = rgb.shape[2], rgb.shape[3]
        ph, pw = (-h) % 32, (-w) % 32
        if ph or pw:
            pad_ = (0, pw, 0, ph)
            rgb = torch.nn.functional.pad(rgb, pad_, mode="replicate")
            normals = torch.nn.functional.pad(normals, pad_, mode="replicate")
        return self._probability(rgb, normals, levels)[:, :h, :w]

    def train(self, mode: bool = True) -> RoadSegPlus:
        if mode and getattr(self, "folded", False):
            raise RuntimeError("this model has BatchNorm folded into its convolutions (fold_batchnorm): "
                               "it is for inference only; train the unfolded model")
        return super().train(mode)

    def fold_batchnorm(self) -> RoadSegPlus:
        """An inference-only copy with BN folded into the convolutions (faster, same outputs).

        See :mod:`sneroadseg.model.fuse`. Prune first, then fold:
        ``model.prune(3).fold_batchnorm()``.
        """
        from .fuse import fold_batchnorm

        folded = fold_batchnorm(self)
        assert isinstance(folded, RoadSegPlus)
        return folded

    # ---------------------------------------------------------------- pruning
    def prune(self, levels: int) -> RoadSegPlus:
        """An independent ``levels``-level copy holding only the modules it needs.

        Its outputs equal this model's run with ``levels=levels`` (same weights,
        same BN statistics); its parameter count equals
        ``count_parameters(self, levels=levels)``.

        Example:
            >>> small = RoadSegPlus("resnet18").prune(3)
            >>> small.levels, hasattr(small.rgb_encoder, "layer3")
            (3, False)
        """
        levels = check_levels(levels, self.levels)
        if self.folded:
            raise RuntimeError("prune the unfolded model, then fold: model.prune(L).fold_batchnorm()")
        state = {k: v for k, v in self.state_dict().items() if self.level_of(k) <= levels}
        small = RoadSegPlus.from_state_dict({**self.config, "levels": levels}, copy.deepcopy(state))
        return small.train(self.training)

    @classmethod
    def from_state_dict(cls, config: dict, state: dict) -> RoadSegPlus:
        """Build ``RoadSegPlus(**config)`` holding exactly ``state`` (strict), skipping random init.

        The skeleton is made on the ``meta`` device and the tensors are
        assigned, so no time goes into a Kaiming init that would be overwritten.
        """
        with torch.device("meta"):
            model = cls(**config)
        model.load_state_dict(state, strict=True, assign=True)
        return model
