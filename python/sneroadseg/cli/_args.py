"""Command-line arguments that several subcommands share: one spelling of each flag.

Sizes are ``--size WxH``, outputs ``-o/--out``, frame lists ``--frames a,b``,
thread counts ``--threads N|auto``, seeds ``--seed S`` (0 to 2**32 - 1), and every command with a progress bar
has ``--quiet`` (see :func:`sneroadseg.progress.progress_bar`).
"""
from __future__ import annotations

import argparse
import re

from . import CLIError


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H): the one spelling of an image or network size on the command line.

    >>> parse_size("1248x384")
    (1248, 384)
    """
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"size must look like WxH, e.g. 1242x375, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def add_size_option(p: argparse.ArgumentParser, help: str, default=None) -> None:
    """``--size WxH`` as ``(W, H)``."""
    p.add_argument("--size", type=parse_size, default=default, metavar="WxH", help=help)


def add_out_option(p: argparse.ArgumentParser, help: str, **kwargs) -> None:
    """``-o/--out``: the one spelling of a command's output (file or folder)."""
    p.add_argument("-o", "--out", help=help, **kwargs)


def parse_frames(text: str) -> list[str]:
    """``"uu_000000,uu_000001"`` -> the names; an empty list or a name given twice is refused."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated frame names, got {text!r}")
    from collections import Counter

    twice = sorted(n for n, k in Counter(names).items() if k > 1)
    if twice:
        raise argparse.ArgumentTypeError(f"frame {twice[0]} is listed twice in {text!r}")
    return names


def parse_seed(text: str) -> int:
    """``--seed S``: an integer from 0 to 2**32 - 1 (:data:`sneroadseg._checks.MAX_SEED`).

    >>> parse_seed("42")
    42
    """
    from .._checks import MAX_SEED

    try:
        seed = int(text.strip())
    except ValueError:
        seed = None
    if seed is None or not 0 <= seed <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed must be an integer from 0 to {MAX_SEED}, got {text!r}")
    return seed


FRAMES_HELP = "only these frames, comma-separated, e.g. uu_000000,uu_000001 (default: all)"
REQUIRE_DEPTH_HELP = ("fail naming the frames that have no depth map (default: leave them out and "
                      "print how many)")


def parse_threads(text: str) -> int | str:
    """``"auto"`` (the free cores, see :mod:`sneroadseg.workflows.threads`) or a thread count >= 0
    (0 = the default of the code that runs; the upper limit is checked where the count is used).

    >>> parse_threads("auto"), parse_threads("4")
    ('auto', 4)
    """
    if text.strip().lower() == "auto":
        return "auto"
    try:
        n = int(text)
        if n < 0:
            raise ValueError
        return n
    except ValueError:
        raise argparse.ArgumentTypeError(f"threads must be auto or a number >= 0, got {text!r}") from None


def add_threads_option(p: argparse.ArgumentParser, what: str, zero: str, auto: str,
                       default: int | str = 0) -> None:
    """``--threads N|auto``: the one spelling of a thread count. ``what`` says whose threads,
    ``zero`` what 0 means, ``auto`` when the free cores are counted (see :func:`threads_count`)."""
    p.add_argument("--threads", type=parse_threads, default=default, metavar="N|auto",
                   help=f"{what}: N, 0 = {zero}, or auto = the cores free {auto} (default {default})")


def threads_count(value: int | str) -> int:
    """A ``--threads`` value as a count for code that takes one number: ``auto`` is the cores
    free now; a count above :data:`sneroadseg._checks.MAX_THREADS` is a CLIError naming ``--threads``."""
    if value == "auto":
        from ..workflows.threads import auto_threads

        return auto_threads()
    from .._checks import check_threads

    try:
        return check_threads(value, "--threads")
    except ValueError as exc:
        raise CLIError(str(exc)) from None


def add_normal_options(p: argparse.ArgumentParser, *, from_checkpoint: bool = False) -> None:
    """``--normals METHOD`` and ``--normal-radius R``: the estimator of the network's normal input."""
    from ..normals import MAX_RADIUS, METHODS

    method_default, radius_default = ("the checkpoint's", "the checkpoint's") if from_checkpoint else ("sne_plus", "1")
    p.add_argument("--normals", choices=METHODS, default=None if from_checkpoint else "sne_plus",
                   metavar="METHOD", help=f"normal estimator of the network input, one of {', '.join(METHODS)} "
                   f"(default: {method_default}; inverse_depth_fit with --normal-radius 10 for LiDAR depth)")
    p.add_argument("--normal-radius", type=int, default=None if from_checkpoint else 1, metavar="R",
                   help=f"window radius of --normals, 1..{MAX_RADIUS} (default: {radius_default})")


def normal_choice(args: argparse.Namespace, trained=None):
    """The NormalChoice of ``--normals``/``--normal-radius``; ``None`` where neither is given
    (prediction: the checkpoint's). A missing half comes from ``trained`` (or the default)."""
    from ..normals import NormalChoice

    if args.normals is None and args.normal_radius is None:
        return None
    base = trained or NormalChoice()
    try:
        return NormalChoice(args.normals or base.method,
                            base.radius if args.normal_radius is None else args.normal_radius)
    except ValueError as exc:
        raise CLIError(f"--normals/--normal-radius: {exc}") from None
