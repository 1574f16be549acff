"""Every command with a bad output: one line on stderr, exit 2, no input changed, no temp file left.

The outputs: an existing folder where a file goes (or a file where a folder
goes), a path under a file, one of the command's own inputs, and a full disk
(a small filled tmpfs where the test may mount one, else an injected ENOSPC).
"""
from __future__ import annotations

import pytest
import torch

from helpers.reliability import full_filesystem, make_dataset, temp_files, tree_digest, write_predictions
from sneroadseg.cli import main


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    from sneroadseg.model import RoadSegPlus
    from sneroadseg.model.checkpoint import save_checkpoint

    base = tmp_path_factory.mktemp("cliout")
    root = make_dataset(base / "data", 3, lidar=True)
    pred = write_predictions(root, base / "pred")
    torch.manual_seed(0)
    ck = base / "ck" / "best.pt"
    save_checkpoint(ck, RoadSegPlus("resnet18", levels=1), extra={"input_size": [64, 32]})
    split = root / "training"
    first = sorted((split / "image_2").glob("*.png"))[0].stem
    return {"base": base, "root": root, "pred": pred, "ck": ck, "split": split,
            "image": split / "image_2" / f"{first}.png", "depth": split / "depth_u16" / f"{first}.png",
            "calib": split / "calib" / f"{first}.txt", "scan": split / "velodyne" / f"{first}.bin"}


# command -> (output kind, output suffix, argv builder, an input to give as the output or None)
def _spec(w: dict) -> dict:
    s = lambda p: str(p)  # noqa: E731
    return {
        "normals": ("file", ".png", lambda o: ["normals", s(w["depth"]), "--calib", s(w["calib"]), "-o", o],
                    w["depth"]),
        "evaluate": ("file", ".json", lambda o: ["evaluate", "--pred", s(w["pred"]), "--kitti", s(w["root"]),
                                                 "--json", o, "--quiet"],
                     sorted(w["pred"].glob("*.png"))[0]),
        "bev": ("dir", "", lambda o: ["bev", "--pred", s(w["pred"]), "--kitti", s(w["root"]), "--out", o,
                                      "--quiet"], w["split"] / "gt_image_2"),
        "synth": ("dir", "", lambda o: ["synth", "--out", o, "--count", "1", "--size", "64x32", "--quiet"], None),
        "depth": ("file", ".png", lambda o: ["depth", "--velodyne", s(w["scan"]), "--calib", s(w["calib"]),
                                             "--image", s(w["image"]), "-o", o], w["image"]),
        "train": ("dir", "", lambda o: ["train", "--data", s(w["root"]), "--out", o, "--epochs", "1", "--levels",
                                        "1", "--size", "64x32", "--device", "cpu", "--quiet",
                                        "--val-fraction", "0.34"], w["root"]),
        "predict": ("dir", "", lambda o: ["predict", "--checkpoint", s(w["ck"]), "--data", s(w["root"]),
                                          "--levels", "1", "--out", o, "--quiet"], w["split"] / "gt_image_2"),
        "export": ("file", ".pt", lambda o: ["export", "--checkpoint", s(w["ck"]), "--torchscript", o,
                                             "--size", "64x64"], w["ck"]),
        "demo": ("dir", "", lambda o: ["demo", "--quick", "--quiet", "--out", o], None),
    }


COMMANDS = ("normals", "evaluate", "bev", "synth", "depth", "train", "predict", "export", "demo")


def _check(world, capsys, argv, *needles):
    def digest():
        return {**{k: tree_digest(world[k]) for k in ("root", "pred")}, "ck": world["ck"].read_bytes()}

    inputs = digest()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, f"{argv}: exit {rc}, stderr {err!r}"
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    assert inputs == digest()
    assert temp_files(world["base"]) == []
    return err


@pytest.mark.parametrize("command", COMMANDS)
def test_existing_folder_or_file_of_the_wrong_kind(world, tmp_path, capsys, command):
    kind, suffix, argv, _ = _spec(world)[command]
    if kind == "file":
        out = tmp_path / f"afolder{suffix}"
        out.mkdir()
        _check(world, capsys, argv(str(out)), "is a folder")
    else:
        out = tmp_path / "afile"
        out.write_text("mine")
        _check(world, capsys, argv(str(out)), "not a folder")
        assert out.read_text() == "mine"


@pytest.mark.parametrize("command", COMMANDS)
def test_output_under_a_file(world, tmp_path, capsys, command):
    kind, suffix, argv, _ = _spec(world)[command]
    (tmp_path / "afile").write_text("mine")
    _check(world, capsys, argv(str(tmp_path / "afile" / f"x{suffix}")), "is a file, not a folder")
    assert (tmp_path / "afile").read_text() == "mine"


@pytest.mark.parametrize("command", COMMANDS)
def test_input_as_output(world, tmp_path, capsys, command):
    kind, suffix, argv, inp = _spec(world)[command]
    if inp is None:  # synth and demo read nothing: a folder that is not theirs instead
        out = tmp_path / "foreign"
        (out / "training").mkdir(parents=True)
        (out / "training" / "notes.txt").write_text("mine")
        _check(world, capsys, argv(str(out if command == "demo" else out)), "not")
        assert (out / "training" / "notes.txt").read_text() == "mine"
        return
    _check(world, capsys, argv(str(inp)), "input")


@pytest.mark.parametrize("command", COMMANDS)
def test_full_disk(world, tmp_path, capsys, monkeypatch, command):
    kind, suffix, argv, _ = _spec(world)[command]
    with full_filesystem(tmp_path / "full", monkeypatch) as full:
        before = sorted(p.name for p in full.rglob("*"))
        err = _check(world, capsys, argv(str(full / f"out{suffix}")), "disk full")
        assert str(full) in err
        assert temp_files(full) == []
        left = [p for p in full.rglob("*") if p.is_file() and p.stat().st_size > 0 and p.name != ".filler"]
        assert left == [], f"half-written files: {left} (before: {before})"
