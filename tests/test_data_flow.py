"""Each frame is decoded once, and its normals computed once, per prediction and per validation pass.

The file readers and the normal estimator are wrapped with counters; a
frame read twice (or normals computed twice) fails here.
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import torch

from helpers import synth_root
from sneroadseg import io as sio
from sneroadseg.model import RoadSegPlus
from sneroadseg.model.checkpoint import save_checkpoint
from sneroadseg.normals.choice import NormalChoice
from sneroadseg.workflows.data import RoadDataset

NATIVE, INPUT = (100, 40), (96, 32)


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("flow")
    synth_root(base / "data", 3, 4, NATIVE)
    torch.manual_seed(0)
    model = RoadSegPlus("resnet18", levels=3).eval()
    save_checkpoint(base / "ck.pt", model, extra={"input_size": list(INPUT)})
    return {"data": base / "data", "ck": base / "ck.pt", "model": model}


@pytest.fixture()
def counts(monkeypatch) -> dict[str, Counter]:
    """Counters of files decoded (by path) and of normals computed (by depth-map size and content)."""
    seen = {"read": Counter(), "normals": Counter()}
    for name in ("read_rgb", "read_depth_u16"):
        real = getattr(sio, name)

        def counted(path, *a, _real=real, **k):
            seen["read"][Path(path).name + ":" + Path(path).parent.name] += 1
            return _real(path, *a, **k)

        monkeypatch.setattr(sio, name, counted)
    real_compute = NormalChoice.compute

    def compute(self, depth, K):
        seen["normals"][depth.tobytes()] += 1
        return real_compute(self, depth, K)

    monkeypatch.setattr(NormalChoice, "compute", compute)
    return seen


def test_predict_decodes_each_frame_once(setup, counts, tmp_path) -> None:
    from sneroadseg.workflows.predict import predict_dir

    predict_dir(setup["ck"], setup["data"], tmp_path / "out", levels=2, bev=True, progress=False,
                engine="torch")
    files = counts["read"]
    # image, depth and ground truth of 3 frames, each read exactly once (overlays included)
    assert len(files) == 9 and set(files.values()) == {1}, files
    assert len(counts["normals"]) == 3 and set(counts["normals"].values()) == {1}
    assert len(list((tmp_path / "out" / "overlay").glob("*.png"))) == 3


def test_predict_with_a_fixed_overlay_threshold_decodes_once_too(setup, counts, tmp_path) -> None:
    from sneroadseg.workflows.predict import predict_dir

    predict_dir(setup["ck"], setup["data"], tmp_path / "out", levels=1, progress=False, engine="torch",
                overlay_threshold=0.5)
    assert len(counts["read"]) == 9 and set(counts["read"].values()) == {1}, counts["read"]


def test_a_validation_pass_decodes_each_frame_once(setup, counts) -> None:
    from sneroadseg.workflows.train import validate

    ds = RoadDataset(setup["data"], size=INPUT)
    validate(setup["model"], ds, torch.device("cpu"), batch_size=2)
    assert len(counts["read"]) == 9 and set(counts["read"].values()) == {1}, counts["read"]
    assert len(counts["normals"]) == 3 and set(counts["normals"].values()) == {1}


def test_the_demo_evaluation_decodes_each_frame_once(setup, counts) -> None:
    from sneroadseg.workflows.demo import evaluate_levels

    ev = evaluate_levels(setup["model"], setup["data"], INPUT)
    assert len(ev["frames"]) == 3
    assert len(counts["read"]) == 9 and set(counts["read"].values()) == {1}, counts["read"]
    assert len(counts["normals"]) == 3 and set(counts["normals"].values()) == {1}


def test_the_counters_see_a_second_read(setup, counts) -> None:
    ds = RoadDataset(setup["data"], size=INPUT)
    ds[0], ds[0]
    assert set(counts["read"].values()) == {2}
