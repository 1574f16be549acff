"""Checks of the command line's output paths, made before any work is done.

Every command passes each output it will write through :func:`check_output`
with the files and folders it reads. An output is refused, with one line
naming both paths, when

- a folder on its way is a file (``out/afile/x``),
- a file output is an existing folder, or a folder output an existing file,
- it is one of the inputs, or (for a folder) it holds one of them.
"""
from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from . import CLIError

PathLike = str | os.PathLike


def _real(p: PathLike) -> Path:
    return Path(os.path.realpath(os.fspath(p)))


def _same(a: Path, b: Path) -> bool:
    if a == b:
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def check_output(path: PathLike, flag: str, *, kind: str = "file",
                 inputs: Iterable[tuple[str, PathLike | None]] = ()) -> Path:
    """``path`` as a Path, or :class:`CLIError` when writing it would fail or overwrite an input.

    Args:
        path: the output the command will write.
        flag: the option that named it (``--out``), for the message.
        kind: ``"file"`` (``path`` is written) or ``"dir"`` (files are written inside it).
        inputs: ``(label, path)`` of every file or folder the command reads
            (``None`` paths are skipped).
    """
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir', got {kind!r}")
    out = Path(path)
    if not os.fspath(path):
        raise CLIError(f"{flag}: the path is empty")
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise CLIError(f"{flag} {out}: {parent} is a file, not a folder")
            break
    if kind == "file" and out.is_dir():
        raise CLIError(f"{flag} {out}: is a folder; give a file name")
    if kind == "dir" and out.exists() and not out.is_dir():
        raise CLIError(f"{flag} {out}: exists and is not a folder")
    real = _real(out)
    for label, inp in inputs:
        if inp is None:
            continue
        rin = _real(inp)
        if _same(real, rin):
            raise CLIError(f"{flag} {out}: is the input {label} {inp}; refusing to overwrite it")
        if kind == "dir" and real in rin.parents:
            raise CLIError(f"{flag} {out}: holds the input {label} {inp}; choose another folder")
    return out


def check_distinct(outputs: Iterable[tuple[str, PathLike | None]]) -> None:
    """:class:`CLIError` when two outputs of one command are the same file."""
    seen: list[tuple[str, PathLike, Path]] = []
    for flag, p in outputs:
        if p is None:
            continue
        r = _real(p)
        for f0, p0, r0 in seen:
            if _same(r, r0):
                raise CLIError(f"{flag} {p}: is also the {f0} output {p0}; give two different files")
        seen.append((flag, p, r))


#: The sub-folders of a KITTI-layout split that commands read.
KITTI_INPUT_FOLDERS = ("image_2", "depth_u16", "calib", "gt_image_2", "velodyne", "normal_gt")


def folder_inputs(label: str, folder: PathLike | None, files: bool = False) -> list[tuple[str, Path]]:
    """``(label, path)`` of ``folder`` and, with ``files``, of every file directly in it."""
    if folder is None:
        return []
    folder = Path(folder)
    out = [(label, folder)]
    if files and folder.is_dir():
        out += [(label, p) for p in sorted(folder.iterdir()) if p.is_file()]
    return out


def kitti_inputs(label: str, root: PathLike | None, split: str, files: bool = False) -> list[tuple[str, Path]]:
    """The input folders of ``root/split`` (and their files, with ``files``)."""
    if root is None:
        return []
    out: list[tuple[str, Path]] = []
    for sub in KITTI_INPUT_FOLDERS:
        folder = Path(root) / split / sub
        if folder.is_dir():
            out += folder_inputs(f"{label} {sub}/", folder, files)
    return out
