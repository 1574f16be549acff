"""Fuzz the command line: random values of the right and wrong types for every option of every command.

Whatever the arguments, a run ends with exit 0, 2 (a one-line error or
argparse's usage error) and never with a traceback. The values come from a
seeded generator; paths point at broken files, folders, missing paths and a
few small valid inputs, never at a complete data set or checkpoint, so no
run starts a long job.
"""
from __future__ import annotations

import argparse
import random
from pathlib import Path

import numpy as np
import pytest

from helpers.reliability import make_dataset, png_bytes
from sneroadseg.cli import build_parser, main

RUNS_PER_COMMAND = 40
#: Chance that an option gets a value of the wrong type (argparse refuses it: a usage error).
WRONG_TYPE = 0.05
# (values of the option's type, some out of range; values argparse refuses)
INTS = (["0", "1", "3", "-1", "2147483648", str(2 ** 40)], ["abc", "1.5", ""])
FLOATS = (["0", "-1", "0.5", "nan", "inf", "-inf", "1e308"], ["abc", ""])
SIZES = (["64x32", "0x0", "99999x99999", "32X32", "8x8"], ["1.5x2", "x", "64", "-32x32"])


@pytest.fixture(scope="module")
def pools(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("fuzz")
    data = make_dataset(base / "data", 1, lidar=True)
    split = data / "training"
    name = sorted((split / "image_2").glob("*.png"))[0].stem
    (base / "empty").write_bytes(b"")
    (base / "text.txt").write_text("hello\nP2: 1 2 3\n")
    (base / "trunc.png").write_bytes(png_bytes(8, 10, 16, 0, rows=3))
    (base / "dir").mkdir()
    (base / "foreign").mkdir()
    (base / "foreign" / "mine.txt").write_text("mine")
    np.save(base / "z.npy", np.ones((4, 4), np.float32))
    hostile = [str(base / n) for n in ("empty", "text.txt", "trunc.png", "dir", "foreign", "missing",
                                       "empty/x", "z.npy")] + [""]
    valid = [str(split / "depth_u16" / f"{name}.png"), str(split / "calib" / f"{name}.txt"),
             str(split / "velodyne" / f"{name}.bin"), str(split / "image_2" / f"{name}.png")]
    outputs = [str(base / "out" / n) for n in ("o.png", "o.json", "o.pt", "o.npy", "o")]
    return {"base": base, "hostile": hostile, "valid": valid, "outputs": outputs}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


#: Options whose valid values would start real work (a training, a demo, a set):
#: only hostile paths for them.
LONG_JOB_OPTIONS = {("demo", "--out"), ("synth", "--out"), ("train", "--data"), ("train", "--val"),
                    ("predict", "--checkpoint"), ("export", "--checkpoint"), ("evaluate", "--kitti"),
                    ("bev", "--kitti"), ("depth", "--kitti"), ("predict", "--data")}


def _long_flag(action: argparse.Action) -> str:
    """The option's long spelling (``--out`` for ``-o/--out``), which the tables above use."""
    return next((s for s in action.option_strings if s.startswith("--")), action.option_strings[0])


def _value(rng: random.Random, command: str, action: argparse.Action, pools: dict) -> list[str]:
    flag = _long_flag(action) if action.option_strings else action.dest
    if action.choices:
        good, bad = [str(c) for c in action.choices], ["bogus", ""]
    elif action.type is int:
        good, bad = INTS
    elif action.type is float:
        good, bad = FLOATS
    elif action.type is not None and "size" in getattr(action.type, "__name__", ""):
        good, bad = SIZES
    elif getattr(action.type, "__name__", "") == "parse_floats":
        good, bad = ["1,1,1,1,1", "1", "nan,1,1,1,1", "-1,1,1,1,1", "0,0,0,0,0", "inf"], ["a,b"]
    elif action.type is not None and action.dest == "frames":
        good, bad = ["uu_000000", "um_000000,uu_000001", "nope"], [","]
    elif action.type is not None and action.type not in (str,):  # another parser (e.g. "auto" or a count)
        good, bad = INTS[0] + ["auto", "0.5"], ["abc"]
    elif (command, flag) in LONG_JOB_OPTIONS:
        # no empty or missing folder here: the demo or synth would start in it
        good, bad = [p for p in pools["hostile"] if not p.endswith(("/dir", "/missing"))], []
    else:
        good, bad = pools["hostile"] + pools["valid"] + pools["outputs"], INTS[0][:3]
    picks = bad if bad and rng.random() < WRONG_TYPE else good
    n = action.nargs if isinstance(action.nargs, int) else 1
    return [rng.choice(picks) for _ in range(n)]


#: Flags left out: with them a valid demo would run into the fuzz folder (tested elsewhere).
SKIP = {("demo", "--overwrite")}


def _argv(rng: random.Random, command: str, parser: argparse.ArgumentParser, pools: dict) -> list[str]:
    argv = [command]
    # one option of each mutually exclusive group (two would only be argparse's usage error)
    excluded = set()
    for group in parser._mutually_exclusive_groups:
        keep = rng.choice(group._group_actions)
        excluded |= {id(a) for a in group._group_actions if a is not keep}
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or id(action) in excluded:
            continue
        if action.option_strings and (command, _long_flag(action)) in SKIP:
            continue
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            if rng.random() < 0.3:
                argv.append(action.option_strings[0])
            continue
        if not action.option_strings:               # positional
            argv += _value(rng, command, action, pools)
            continue
        if action.required or (command, _long_flag(action)) in LONG_JOB_OPTIONS or any(id(action) in {id(a) for a in g._group_actions}
                                  for g in parser._mutually_exclusive_groups) or rng.random() < 0.5:
            flag, values = rng.choice(action.option_strings), _value(rng, command, action, pools)
            # --opt=value: a value such as -inf would otherwise read as an option
            argv += [f"{flag}={values[0]}"] if len(values) == 1 else [flag, *values]
    if command == "demo":
        argv.append("--quick")                       # a valid --out never reaches it, but be safe
    return argv


@pytest.mark.parametrize("command", ["demo", "normals", "evaluate", "bev", "synth", "depth", "train",
                                     "predict", "export"])
def test_cli_fuzz_never_prints_a_traceback(pools, capsys, monkeypatch, command):
    monkeypatch.chdir(pools["base"])                 # default outputs (runs/, demo_report/) land here
    parser = _subparsers()[command]
    rng = random.Random(f"sneroadseg-fuzz-{command}")
    for _ in range(RUNS_PER_COMMAND):
        argv = _argv(rng, command, parser, pools)
        try:
            rc = main(argv)
        except SystemExit as exc:                    # argparse: usage error, exit 2
            rc = exc.code
        except BaseException as exc:                 # anything else would be a traceback
            pytest.fail(f"{argv}: {type(exc).__name__}: {exc}")
        out = capsys.readouterr()
        assert rc in (0, 1, 2), f"{argv}: exit {rc}: {out.err}"
        assert "Traceback" not in out.err + out.out, f"{argv}: {out.err}"
        if rc == 2 and not out.err.startswith("usage:"):
            assert len(out.err.strip().splitlines()) == 1, f"{argv}: {out.err}"
    assert Path(pools["base"] / "foreign" / "mine.txt").read_text() == "mine"


def test_shared_flags_have_one_spelling_in_every_command():
    """--threads, -o/--out and --size come from cli/_args.py wherever a command has them."""
    from sneroadseg.cli import _args

    seen = {"--threads": [], "--out": [], "--size": []}
    for command, parser in _subparsers().items():
        for action in parser._actions:
            flag = _long_flag(action) if action.option_strings else ""
            if flag == "--threads":
                assert action.type is _args.parse_threads and action.metavar == "N|auto", command
            elif flag == "--out":
                assert action.option_strings == ["-o", "--out"] and action.dest == "out", command
            elif flag == "--size":
                assert action.type is _args.parse_size and action.nargs is None, command
            else:
                continue
            seen[flag].append(command)
    assert {"normals", "depth", "train", "demo"} <= set(seen["--threads"])
    assert {"normals", "depth", "train", "demo", "synth", "predict", "bev"} <= set(seen["--out"])
    assert "depth" in seen["--size"]
