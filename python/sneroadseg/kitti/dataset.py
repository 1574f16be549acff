"""Index of a KITTI road root: which frames exist and which files each has.

A frame is ``<cat>_<id>`` (``um_000000``); its files are paired by name
across ``image_2``, ``depth_u16``, ``calib`` and ``gt_image_2`` (where the
ground truth is ``<cat>_road_<id>.png``; lane ground truth is ignored).
Nothing is read until asked for; absent files are ``None`` and
:meth:`KittiRoad.require` names what is missing.

>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> for rel in ["training/image_2/um_000000.png", "training/calib/um_000000.txt",
...             "training/image_2/uu_000003.png"]:
...     (root / rel).parent.mkdir(parents=True, exist_ok=True); (root / rel).touch()
>>> ds = KittiRoad(root)
>>> [f.name for f in ds.frames], ds.missing("calib")
(['um_000000', 'uu_000003'], ['uu_000003'])
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

PathLike = str | os.PathLike

CATEGORY_NAMES = ("um", "umm", "uu")
_FRAME = re.compile(r"^(um|umm|uu)_(\d{6})$")
_GT = re.compile(r"^(um|umm|uu)_road_(\d{6})$")

#: kind -> (sub-folder, file suffix)
KINDS: dict[str, tuple[str, str]] = {
    "image": ("image_2", ".png"),
    "depth": ("depth_u16", ".png"),
    "calib": ("calib", ".txt"),
    "gt": ("gt_image_2", ".png"),
}


@dataclass(frozen=True)
class Frame:
    """One frame: its name, category and the paths of its files (``None`` if absent)."""

    name: str
    category: str
    image: Path | None = None
    depth: Path | None = None
    calib: Path | None = None
    gt: Path | None = None

    @property
    def gt_name(self) -> str:
        """The ground-truth style name, ``um_road_000000``: also the name of predictions."""
        cat, idx = self.name.rsplit("_", 1)
        return f"{cat}_road_{idx}"

    @property
    def gt_file(self) -> str:
        """The file name of the ground truth and of a prediction, ``um_road_000000.png``."""
        return self.gt_name + KINDS["gt"][1]


def frame_name(stem: str) -> str | None:
    """``um_000000`` for ``um_000000`` or ``um_road_000000``; ``None`` for anything else."""
    m = _FRAME.match(stem) or _GT.match(stem)
    return f"{m.group(1)}_{m.group(2)}" if m else None


class KittiRoad:
    """The frames of ``root/<split>`` (``training`` or ``testing``), sorted by name."""

    def __init__(self, root: PathLike, split: str = "training") -> None:
        self.root = Path(root)
        self.split = split
        self.dir = self.root / split
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such KITTI road root")
        if not self.dir.is_dir():
            raise FileNotFoundError(f"{self.dir}: no '{split}' split in the KITTI road root")
        found: dict[str, dict[str, Path]] = {}
        for kind, (sub, suffix) in KINDS.items():
            folder = self.dir / sub
            if not folder.is_dir():
                continue
            pattern = _GT if kind == "gt" else _FRAME
            for p in folder.iterdir():
                name = frame_name(p.stem) if p.suffix == suffix and pattern.match(p.stem) else None
                if name is not None:
                    found.setdefault(name, {})[kind] = p
        if not found:
            raise ValueError(f"{self.dir}: no KITTI road frames (expected image_2/, calib/, "
                             "gt_image_2/ with files like um_000000.png)")
        self.frames: list[Frame] = [
            Frame(name=n, category=n.split("_")[0], **files) for n, files in sorted(found.items())]
        self._by_name = {f.name: f for f in self.frames}

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    def __getitem__(self, name: str) -> Frame:
        """The frame called ``name`` (``um_000000`` or ``um_road_000000``)."""
        key = frame_name(name) or name
        if key not in self._by_name:
            raise KeyError(f"{self.dir}: no frame {name}")
        return self._by_name[key]

    def categories(self) -> dict[str, list[Frame]]:
        """Frames per category (``um``, ``umm``, ``uu``), only categories that occur."""
        out: dict[str, list[Frame]] = {}
        for f in self.frames:
            out.setdefault(f.category, []).append(f)
        return out

    def missing(self, kind: str) -> list[str]:
        """Names of the frames without a file of ``kind`` (image, depth, calib, gt)."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
        return [f.name for f in self.frames if getattr(f, kind) is None]

    def path_of(self, frame: Frame, kind: str) -> Path:
        """Where the file of ``kind`` for ``frame`` is, or would be (for messages about a missing one)."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
        sub, suffix = KINDS[kind]
        return self.dir / sub / f"{frame.gt_name if kind == 'gt' else frame.name}{suffix}"

    def require(self, *kinds: str, frames: list[Frame] | None = None) -> list[Frame]:
        """``frames`` (default: all), after checking each has every file of ``kinds``.

        Raises ``FileNotFoundError`` listing the first few missing files and the count.
        """
        frames = self.frames if frames is None else frames
        problems = []
        for kind in kinds:
            if kind not in KINDS:
                raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
            for f in frames:
                if getattr(f, kind) is None:
                    problems.append(self.path_of(f, kind).relative_to(self.dir).as_posix())
        if problems:
            raise FileNotFoundError(f"{self.dir}: {len(problems)} file(s) missing: "
                                    + ", ".join(problems[:5]) + (" ..." if len(problems) > 5 else ""))
        return frames
