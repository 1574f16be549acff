"""RoadSeg+ in PyTorch: ResNet encoders, the nested decoder, pruning, checkpoints.

Example:
    >>> import torch
    >>> from sneroadseg.model import RoadSegPlus
    >>> model = RoadSegPlus("resnet18").eval()
    >>> prob = model.predict(torch.rand(1, 3, 64, 96), torch.zeros(1, 3, 64, 96), levels=3)
    >>> tuple(prob.shape)
    (1, 64, 96)
"""
from .complexity import count_macs, count_parameters
from .encoders import ENCODERS, EncoderSpec, build_encoder, load_pretrained
from .fuse import fold_batchnorm
from .resnet import ResNetEncoder
from .roadseg import MAX_INPUT_PIXELS, MAX_LEVELS, RoadSegPlus, check_input_shape, check_levels, check_size, level_of

__all__ = [
    "ENCODERS", "EncoderSpec", "MAX_INPUT_PIXELS", "MAX_LEVELS", "check_size", "ResNetEncoder", "RoadSegPlus",
    "build_encoder", "check_input_shape", "check_levels", "count_macs",
    "count_parameters", "fold_batchnorm", "level_of", "load_pretrained",
]
