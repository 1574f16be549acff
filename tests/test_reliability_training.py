"""Training and data writers keep their terms, their folders and the user's files.

Each test drives one failure a hostile user found (a second synth into one
root, resumes that changed the split, validation on training frames, Ctrl-C
during a checkpoint write, clean-ups by name pattern, ...): it failed before
the fix.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.reliability import make_dataset, temp_files
from sneroadseg.cli import main

TRAIN = ["--epochs", "1", "--levels", "1", "--size", "64x32", "--device", "cpu", "--quiet"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three 64 x 32 frames with ground truth."""
    return make_dataset(tmp_path_factory.mktemp("relt") / "data", 3)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory) -> Path:
    """A one-epoch run (seed 0, a third of the frames held out) to resume from; copy it before changing it."""
    out = tmp_path_factory.mktemp("relt_run") / "run"
    assert main(["train", "--data", str(data), "--out", str(out), "--val-fraction", "0.34", *TRAIN]) == 0
    return out


def _one_line_error(capsys, rc, *needles, status=2):
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


def _env() -> dict:
    import sneroadseg

    # The package the tests import (the installed one in CI, python/ in a dev tree).
    return dict(os.environ, PYTHONPATH=str(Path(sneroadseg.__file__).resolve().parents[1]))


def _copy_run(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


# --------------------------------------------------------------------------- one writer per folder


def test_a_second_synth_into_one_root_is_refused(tmp_path, capsys):
    """Started while a first synth renders, a second one is refused and the first one's set is whole."""
    import json

    root = tmp_path / "s"
    first = subprocess.Popen([sys.executable, "-m", "sneroadseg", "synth", "--out", str(root), "--count", "60",
                              "--size", "64x32", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=_env())
    deadline = time.monotonic() + 120
    while not list(root.glob(".training.sneroadseg-tmp.*")) and first.poll() is None:  # rendering now
        assert time.monotonic() < deadline
        time.sleep(0.02)
    assert first.poll() is None, "the first synth ended before the second one started"
    rc = main(["synth", "--out", str(root), "--count", "3", "--size", "64x32", "--quiet"])
    _one_line_error(capsys, rc, "another synth run", "choose another --out")
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    split = root / "training"
    assert len(list((split / "image_2").glob("*.png"))) == 60
    assert len(list((split / "gt_image_2").glob("*.png"))) == 60
    assert json.loads((split / "scenes.json").read_text())["count"] == 60
    assert not (root / ".sneroadseg.lock").exists() and not temp_files(root)


def test_synth_and_train_take_one_lock_that_is_removed_when_released(tmp_path, capsys):
    from sneroadseg._lock import LOCK_NAME, lock_folder
    from sneroadseg.workflows.train import lock_run_dir

    root = tmp_path / "s"
    with lock_run_dir(root):  # a training writing there blocks a synth too
        rc = main(["synth", "--out", str(root), "--count", "2", "--size", "64x32", "--quiet"])
        _one_line_error(capsys, rc, "another training run", f"pid {os.getpid()}")
        assert sorted(p.name for p in root.iterdir()) == [LOCK_NAME]   # the refused run removed nothing
        with pytest.raises(ValueError, match="another training run"):  # still held
            with lock_folder(root, "synth"):
                pass
    assert not (root / LOCK_NAME).exists()
    # A locker that opened the file just before the holder removed it locks a deleted file: it
    # must not keep a later run out, and the later run locks (and removes) a file of its own.
    with lock_folder(root, "synth") as path:
        stale = os.open(path, os.O_RDWR)
    try:
        import fcntl

        fcntl.flock(stale, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(["synth", "--out", str(root), "--count", "2", "--size", "64x32", "--quiet"]) == 0
    finally:
        os.close(stale)
    assert not (root / LOCK_NAME).exists()
    assert len(list((root / "training" / "image_2").glob("*.png"))) == 2


@pytest.mark.slow
def test_a_finished_training_leaves_no_lock_file(run):
    assert not any(p.name.endswith(".lock") for p in run.iterdir()), sorted(p.name for p in run.iterdir())


# --------------------------------------------------------------------------- the user's files


@pytest.mark.slow
def test_resume_keeps_user_files_named_like_checkpoints(data, run, tmp_path, capsys):
    out = _copy_run(run, tmp_path)
    mine = [".log.csv.original", ".best.pt.20261222", ".best.pt.backup01.pt", ".last.pt.abcd1234.pt"]
    for n in mine:
        (out / n).write_text("the user's")
    stale = out / ".last.pt.sneroadseg-tmp.k2j4h5g6.pt"   # what the atomic writer leaves when killed
    stale.write_bytes(b"partial")
    rc = main(["train", "--data", str(data), "--out", str(out), "--val-fraction", "0.34", "--resume",
               *TRAIN[:-1], "--epochs", "2", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert all((out / n).read_text() == "the user's" for n in mine)
    assert not stale.exists()


def test_demo_overwrite_keeps_the_users_report(tmp_path, capsys):
    from sneroadseg.workflows.demo import prepare_out

    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my report")
    (out / "notes.txt").write_text("my notes")
    rc = main(["demo", "--quick", "--quiet", "--overwrite", "--kitti", "none", "--out", str(out)])
    _one_line_error(capsys, rc, "report.md", "did not create")
    assert (out / "report.md").read_text() == "my report" and (out / "notes.txt").read_text() == "my notes"
    (out / "report.md").unlink()
    (out / "levels.png").write_bytes(b"my figure")
    with pytest.raises(ValueError, match="levels.png"):
        prepare_out(out, overwrite=True)
    (out / "levels.png").unlink()
    assert prepare_out(out, overwrite=True) == out     # only files of other names: accepted, kept
    assert (out / "notes.txt").read_text() == "my notes"


# --------------------------------------------------------------------------- the run's terms


@pytest.mark.slow
def test_resume_refuses_other_terms(data, run, tmp_path, capsys):
    from sneroadseg.model.checkpoint import load_checkpoint

    out = _copy_run(run, tmp_path)
    before = (out / "last.pt").read_bytes()
    other = tmp_path / "other"
    shutil.copytree(data, other)
    base = ["train", "--out", str(out), "--resume", "--levels", "1", "--size", "64x32", "--device", "cpu",
            "--quiet", "--epochs", "2"]
    cases = [
        (["--data", str(data), "--val-fraction", "0.34", "--seed", "1"], ("--seed 0", "not 1")),
        (["--data", str(data), "--val-fraction", "0.5"], ("--val-fraction 0.34", "not 0.5")),
        (["--data", str(other), "--val-fraction", "0.34"], ("--data " + os.path.abspath(data), os.path.abspath(other))),
        (["--data", str(data), "--val-fraction", "0.34", "--lr", "0.01"], ("--lr 0.001", "not 0.01")),
        (["--data", str(data), "--val-fraction", "0.34", "--normalize", "imagenet"],
         ("--normalize none", "not imagenet")),
    ]
    for extra, needles in cases:
        _one_line_error(capsys, main(base + extra), "last.pt", "--allow-changes", *needles)
        assert (out / "last.pt").read_bytes() == before
    # Asked for, a change is applied and recorded; the checkpoint says what the run used.
    rc = main(base + ["--data", str(data), "--val-fraction", "0.34", "--lr", "0.01", "--allow-changes"])
    assert rc == 0, capsys.readouterr().err
    ck = load_checkpoint(out / "last.pt")
    assert ck["extra"]["train_config"]["lr"] == 0.01
    assert ck["extra"]["changes"] == [{"epoch": 2, "option": "--lr", "was": 0.001, "now": 0.01}]
    assert ck["optimizer"]["param_groups"][0]["lr"] == pytest.approx(0.01)
    assert ck["extra"]["history"][1]["lr"] == pytest.approx(0.01)      # epoch 2 trained at it
    assert ck["extra"]["normalize"] == ck["config"]["normalize"] == "none"


@pytest.mark.slow
def test_validation_frames_that_are_training_frames_are_refused(data, tmp_path, capsys):
    from sneroadseg.kitti import KittiRoad

    names = [f.name for f in KittiRoad(data)]
    out = tmp_path / "r"
    cases = [
        (["--data", str(data), "--val", str(data)], "--data"),
        (["--data", str(data), "--frames", ",".join(names[:2]), "--val", str(data), "--val-frames",
          ",".join(names[1:])], names[1]),
        (["--data", str(data), "--val-fraction", "0.34", "--rgb-data", str(data)], "--rgb-data"),
    ]
    for argv, needle in cases:
        rc = main(["train", "--out", str(out), *argv, *TRAIN])
        _one_line_error(capsys, rc, "also training frames", "--allow-val-overlap", needle)
        assert not (out / "last.pt").exists()
    # Disjoint frames of one root are fine; the overlap itself when asked for.
    rc = main(["train", "--out", str(tmp_path / "ok"), "--data", str(data), "--frames", ",".join(names[:2]),
               "--val", str(data), "--val-frames", names[2], *TRAIN])
    assert rc == 0, capsys.readouterr().err
    rc = main(["train", "--out", str(tmp_path / "asked"), "--data", str(data), "--val", str(data),
               "--allow-val-overlap", *TRAIN])
    assert rc == 0, capsys.readouterr().err


# --------------------------------------------------------------------------- signals, memory, numbers


_INTERRUPT_DURING_SAVE = textwrap.dedent("""
    import os, signal, sys
    import sneroadseg.model.checkpoint as ck

    saves, armed = [], []
    real_save, real_write = ck.save_checkpoint, ck._WriteErrors.write

    def save(path, *a, **k):
        saves.append(os.path.basename(str(path)))
        if saves.count("last.pt") == 2:     # epoch 2's last.pt: Ctrl-C in the middle of its bytes
            armed.append(0)
        try:
            return real_save(path, *a, **k)
        finally:
            armed.clear()

    def write(self, data):
        if armed:
            armed[0] += 1
            if armed[0] == 3:
                os.kill(os.getpid(), signal.SIGINT)
        return real_write(self, data)

    ck.save_checkpoint, ck._WriteErrors.write = save, write
    from sneroadseg.cli import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.slow
def test_ctrl_c_during_a_checkpoint_write_keeps_a_good_checkpoint(data, tmp_path):
    from sneroadseg.model.checkpoint import load_checkpoint

    out = tmp_path / "run"
    argv = ["train", "--data", str(data), "--out", str(out), "--val-fraction", "0.34", "--patience", "0",
            *TRAIN[2:], "--epochs", "3"]
    p = subprocess.run([sys.executable, "-c", _INTERRUPT_DURING_SAVE, *argv], capture_output=True, text=True,
                       env=_env(), timeout=600)
    assert p.returncode == 130, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "interrupted" in p.stderr
    last = load_checkpoint(out / "last.pt")       # complete, its hash verified
    assert last["epoch"] in (0, 1)
    load_checkpoint(out / "best.pt")
    assert not temp_files(out) and not (out / ".sneroadseg.lock").exists()
    p = subprocess.run([sys.executable, "-m", "sneroadseg", *argv, "--resume"], capture_output=True, text=True,
                       env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr
    assert load_checkpoint(out / "last.pt")["epoch"] == 2


def test_out_of_memory_in_training_is_one_line(data, tmp_path, capsys, monkeypatch):
    from sneroadseg.model import RoadSegPlus

    def no_memory(self, *a, **k):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] data. DefaultCPUAllocator: can't allocate memory: "
                           "you tried to allocate 68719476736 bytes. Error code 12 (Cannot allocate memory)")

    monkeypatch.setattr(RoadSegPlus, "forward", no_memory)
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--val-fraction", "0.34", *TRAIN])
    _one_line_error(capsys, rc, "out of memory", "64x32", "--size", "--batch-size")


@pytest.mark.parametrize("option, value", [("--lr", "1e300"), ("--weight-decay", "1e308"),
                                           ("--lr-gamma", "1e300")])
def test_overflowing_optimiser_terms_are_refused(data, tmp_path, capsys, option, value):
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--val-fraction", "0.34", *TRAIN,
               option, value])
    _one_line_error(capsys, rc, option.lstrip("-").replace("-", "_"), "at most")
    assert not (tmp_path / "r" / "last.pt").exists()


# --------------------------------------------------------------------------- promises kept


@pytest.mark.slow
def test_the_time_limit_is_judged_by_the_slowest_epoch_and_step(data, tmp_path, monkeypatch):
    """Epochs of 20 s and then a slower one: training ends within the limit, not one slow epoch past it."""
    from sneroadseg.model.checkpoint import load_checkpoint
    from sneroadseg.workflows import train as train_mod

    clock = [0.0]
    step_cost: list[float] = []       # seconds each training step takes, in order
    monkeypatch.setattr(train_mod, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    real_loss = train_mod.deep_supervision_loss

    def timed_loss(*a, **k):
        clock[0] += step_cost.pop(0)
        return real_loss(*a, **k)

    monkeypatch.setattr(train_mod, "deep_supervision_loss", timed_loss)

    def train(name: str, costs: list[float], limit: float):
        step_cost[:] = costs
        clock[0] = 0.0
        return train_mod.train(train_mod.TrainConfig(
            data=str(data), val_fraction=0.34, size=(64, 32), levels=1, epochs=6, batch_size=1, device="cpu",
            out=str(tmp_path / name), progress=False, patience=None, time_limit_s=limit, time_limit_ahead=True))

    # Two steps an epoch. 10+10, 10+10, then 25 s steps: the third epoch would end at 90 s > 70 s.
    r = train("step", [10, 10, 10, 10, 25, 25, 25, 25], 70.0)
    assert r.time_limited and r.epochs_run == 2 and clock[0] <= 70.0, clock[0]
    assert load_checkpoint(tmp_path / "step" / "last.pt")["epoch"] == 1
    saved = load_checkpoint(tmp_path / "step" / "last.pt")["state_dict"]
    assert all(torch.equal(saved[k], v) for k, v in r.model.state_dict().items())  # the last complete epoch
    # Epochs of 20, 20, 40 s: a mean of 26.7 s says a fourth fits before 110 s; the slowest (40 s) says not.
    r = train("epoch", [10, 10, 10, 10, 20, 20, 20, 20, 20, 20], 110.0)
    assert r.time_limited and r.epochs_run == 3 and clock[0] == 80.0, clock[0]


def test_a_frame_listed_twice_is_refused(data, tmp_path, capsys):
    import argparse

    from sneroadseg.cli._args import parse_frames
    from sneroadseg.kitti import KittiRoad
    from sneroadseg.workflows.data import list_frames

    name = KittiRoad(data).frames[0].name
    with pytest.raises(argparse.ArgumentTypeError, match="listed twice"):
        parse_frames(f"{name},{name}")
    with pytest.raises(ValueError, match="listed twice"):
        list_frames(data, names=[name, name])
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data), "--frames", f"{name}, {name}", "--out", str(tmp_path / "r"), *TRAIN])
    assert exc.value.code == 2 and "listed twice" in capsys.readouterr().err


def test_any_worker_count_gives_the_same_samples(tmp_path):
    """Augmented samples made in the main process (workers=0) and in two workers are the same bits."""
    from sneroadseg.workflows.data import Augment, RoadDataset
    from sneroadseg.workflows.train import APPEARANCE

    root = make_dataset(tmp_path / "big", 2, size=(512, 160))
    ds = RoadDataset(root, size=(512, 160), augment=Augment(zoom=0.3, **APPEARANCE["camera"]),
                     cache_dir=str(tmp_path / "cache"))
    before = torch.get_num_threads()
    torch.set_num_threads(2)       # the main process splits kernels in two, a worker never does
    try:
        for epoch in (0, 1):
            ds.set_epoch(epoch)
            got = [list(torch.utils.data.DataLoader(ds, batch_size=1, num_workers=w)) for w in (0, 2)]
            for a, b in zip(*got):
                for key in ("rgb", "normals", "label", "valid"):
                    assert torch.equal(a[key], b[key]), (epoch, key, (a[key].double() - b[key].double()).abs().max())
    finally:
        torch.set_num_threads(before)
    assert torch.get_num_threads() == before


def test_a_stereo_pair_of_one_image_is_refused(tmp_path, capsys):
    from sneroadseg.depth import stereo_disparity
    from sneroadseg.synth import SceneConfig, write_dataset

    write_dataset(tmp_path / "s", 1, 0, SceneConfig(size=(128, 64)), stereo=True, progress=False)
    split = tmp_path / "s" / "training"
    left = next((split / "image_2").glob("*.png"))
    calib = next((split / "calib").glob("*.txt"))
    copy = tmp_path / "copy.png"
    shutil.copy(left, copy)
    for right in (left, copy):
        rc = main(["depth", "--stereo", str(left), str(right), "--calib", str(calib), "-o", str(tmp_path / "z.png")])
        _one_line_error(capsys, rc, "the same image", str(right))
        assert not (tmp_path / "z.png").exists()
    rc = main(["depth", "--stereo", str(left), str(split / "image_3" / left.name), "--calib", str(calib),
               "-o", str(tmp_path / "z.png")])
    assert rc == 0, capsys.readouterr().err
    grey = np.zeros((32, 64), np.uint8)
    with pytest.raises(ValueError, match="same image"):
        stereo_disparity(grey, grey)
