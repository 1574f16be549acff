"""RoadSeg+ in PyTorch: the encoders (ResNet, EfficientNet-Lite), the nested decoder, pruning, checkpoints.

Example:
    >>> import torch
    >>> from sneroadseg.model import RoadSegPlus
    >>> model = RoadSegPlus("resnet18").eval()
    >>> prob = model.predict(torch.rand(1, 3, 64, 96), torch.zeros(1, 3, 64, 96), levels=3)
    >>> tuple(prob.shape)
    (1, 64, 96)
"""
from .complexity import count_macs, count_parameters
from .efficientnet import EfficientNetLiteEncoder
from .encoder import Encoder
from .encoders import ENCODERS, EncoderSpec, build_encoder, imagenet_weights_path, load_imagenet, load_pretrained
from .fuse import fold_batchnorm
from .resnet import ResNetEncoder
from .roadseg import MAX_INPUT_PIXELS, MAX_LEVELS, RoadSegPlus, check_input_shape, check_levels, check_size, level_of

__all__ = [
    "ENCODERS", "EfficientNetLiteEncoder", "Encoder", "EncoderSpec", "MAX_INPUT_PIXELS", "MAX_LEVELS", "check_size", "ResNetEncoder", "RoadSegPlus",
    "build_encoder", "check_input_shape", "check_levels", "count_macs",
    "count_parameters", "fold_batchnorm", "imagenet_weights_path", "level_of", "load_imagenet", "load_pretrained",
]
