"""A size is (W, H) everywhere in the Python API (DEVELOPING.md, "Sizes and shapes").

Each function that takes a size is called with one that is not square and the
result's shape (H first, NumPy's order) is checked; a size of the network input
is keyword-only, so a pair in the other order cannot pass by position.
"""
from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch

from sneroadseg import _core
from sneroadseg.model.inference import confidence_map, upsample_prob
from sneroadseg.model.roadseg import check_input_shape

W, H = 8, 3


def test_upsample_prob_and_confidence_map_take_width_first():
    prob = torch.linspace(0, 1, 2 * 4).reshape(2, 4)
    assert upsample_prob(prob, size=(W, H)).shape == (H, W)
    conf = confidence_map(prob, size=(W, H))
    assert conf.shape == (H, W) and conf.dtype == np.uint8
    assert upsample_prob(prob, size=(4, 2)) is prob      # already the size asked for: (W, H) = (4, 2)


def test_check_input_shape_reads_width_then_height():
    assert check_input_shape(size=(64, 32)) == (64, 32)
    with pytest.raises(ValueError, match=r"input size 32 x 48 \(W x H\).*nearest valid size is 32 x 64"):
        check_input_shape(size=(32, 48))
    with pytest.raises(ValueError, match="height must be a positive integer"):
        check_input_shape(size=(64, 0))


def test_count_macs_reads_width_then_height():
    from sneroadseg.model import RoadSegPlus, count_macs

    model = RoadSegPlus("resnet18", levels=1)
    assert count_macs(model, 1, size=(64, 32)) > 0
    with pytest.raises(ValueError, match="nearest valid size is 64 x 32"):
        count_macs(model, 1, size=(64, 40))


def test_densify_points_takes_width_and_height_by_keyword():
    u, v = np.array([0.0, W - 1, 0.0]), np.array([0.0, 0.0, H - 1])
    depth, _ = _core.densify_points(u, v, np.ones(3), width=W, height=H)
    assert depth.shape == (H, W)
    with pytest.raises(TypeError):
        _core.densify_points(u, v, np.ones(3), W, H)     # by position: refused, not read in some order


def test_two_plain_numbers_go_width_first():
    from sneroadseg.io import check_pixels
    from sneroadseg.workflows.data import resize_rgb

    assert resize_rgb(torch.rand(3, 10, 10), W, H).shape == (3, H, W)
    with pytest.raises(ValueError, match=f"image size {W} x 0 is empty"):
        check_pixels(W, 0, "here")


@pytest.mark.parametrize("name", ["sneroadseg.model.inference:upsample_prob",
                                  "sneroadseg.model.inference:confidence_map",
                                  "sneroadseg.model.roadseg:check_input_shape",
                                  "sneroadseg.model.complexity:count_macs",
                                  "sneroadseg.model.export:export_onnx",
                                  "sneroadseg.model.export:export_torchscript",
                                  "sneroadseg.model.export:onnx_model_bytes"])
def test_a_network_size_is_keyword_only(name):
    import importlib

    module, func = name.split(":")
    params = inspect.signature(getattr(importlib.import_module(module), func)).parameters
    assert params["size"].kind is inspect.Parameter.KEYWORD_ONLY
