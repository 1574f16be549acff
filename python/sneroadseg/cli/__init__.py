"""The ``sneroadseg`` command line.

Each subcommand lives in its own module ``sneroadseg.cli.<name>`` with two
functions: ``add_parser(subparsers)`` (returns the argparse parser) and
``run(args) -> int``. Modules are imported lazily when their command runs, so
``sneroadseg normals`` never imports torch.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import importlib.util
import sys
import warnings

# command name -> (module, one-line help). Order is the order of --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "render scenes, train RoadSeg+, evaluate every level, write a report"),
    "normals": ("normals", "surface normals from a depth image (SNE+ and baselines)"),
    "evaluate": ("evaluate", "KITTI road evaluation (MaxF, AP, ...) of confidence maps"),
    "bev": ("bev", "perspective confidence maps to 400x800 bird's-eye-view PNGs"),
    "synth": ("synth", "render a synthetic RGB-D road scene set in the KITTI layout"),
    "depth": ("depth", "dense depth from LiDAR scans or stereo disparity"),
    "train": ("train", "train RoadSeg+"),
    "predict": ("predict", "confidence maps and overlays from a RoadSeg+ checkpoint"),
    "export": ("export", "export a (pruned) RoadSeg+ to ONNX or TorchScript"),
}


class CLIError(Exception):
    """An error to show the user as one line, without a traceback."""


def _one_line(exc: BaseException) -> str:
    """The message of a user error on one line; OS errors as ``FILE: what went wrong``."""
    from ..io import DiskFullError

    if isinstance(exc, OSError) and not isinstance(exc, DiskFullError) and exc.strerror and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
    elif isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT) and not exc.filename:
        text = "cannot write: disk full (no space left on device)"
    else:
        text = str(exc)
    return " ".join(text.split()) or type(exc).__name__


def _available() -> dict[str, tuple[str, str]]:
    found = {}
    for name, (module, help_) in COMMANDS.items():
        if importlib.util.find_spec(f"sneroadseg.cli.{module}") is not None:
            found[name] = (module, help_)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sneroadseg",
        description="Freespace detection from RGB-D: SNE+ normals, KITTI road evaluation, RoadSeg+.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in _available().items():
        mod = importlib.import_module(f"sneroadseg.cli.{module}")
        p = mod.add_parser(sub, name, help_)
        if p.description:  # module docstrings are reST: no ``literal`` markup in --help
            p.description = p.description.replace("``", "")
        p.set_defaults(_run=mod.run)
    return parser


@contextlib.contextmanager
def _collected_warnings(command: str):
    """Warnings of a run, shown when it ends: one line each (``sneroadseg CMD: warning: ...``).

    Yields a list; the caller clears it when the run ends in an error, whose
    one line is then all the user sees. Where the user asked for warnings
    their own way (``python -W``, ``PYTHONWARNINGS``) they are left alone.
    """
    if sys.warnoptions:
        yield []
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # each distinct warning once per place
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=PendingDeprecationWarning)
        try:
            yield caught
        finally:
            seen = set()
            for w in caught:
                line = " ".join(str(w.message).split()) or w.category.__name__
                if line not in seen:
                    seen.add(line)
                    print(f"sneroadseg {command}: warning: {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    with _collected_warnings(args.command) as caught:
        rc = _run(args)
        if rc != 0:
            caught.clear()  # the error's one line only
    return rc


def _run(args: argparse.Namespace) -> int:
    from ..io import is_disk_full

    try:
        return int(args._run(args) or 0)
    except (CLIError, ValueError, FileNotFoundError) as exc:
        print(f"sneroadseg {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, a folder where a file goes, permissions, ...
        print(f"sneroadseg {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        if not is_disk_full(exc):  # torch's writers report a full disk as a RuntimeError
            raise
        print(f"sneroadseg {args.command}: error: cannot write: disk full (no space left on device)",
              file=sys.stderr)
        return 2
    except MemoryError:
        print(f"sneroadseg {args.command}: error: out of memory (try a smaller size or fewer frames)",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sneroadseg {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
