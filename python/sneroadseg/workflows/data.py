"""RoadSeg+ training data: RGB, surface normals (SNE+ by default) and road labels from a KITTI-layout root.

:class:`RoadDataset` works on any folder in the KITTI road layout, real or
rendered by :mod:`sneroadseg.synth`::

    <root>/<split>/image_2/<name>.png     8-bit RGB
    <root>/<split>/depth_u16/<name>.png   16-bit depth in mm (0 = none)
    <root>/<split>/calib/<name>.txt       P2 gives the intrinsics
    <root>/<split>/gt_image_2/<cat>_road_<id>.png   optional ground truth

Each sample is a dict of tensors at the network's input size ``(W, H)``
(multiples of 32)::

    rgb     3 x H x W float32 in [0, 1]
    normals 3 x H x W float32 in [-1, 1]   (SNE+ at native resolution, then resized)
    label   H x W int64, 1 = road          (0 where there is no ground truth)
    valid   H x W bool, pixels that count  (all False without ground truth)
    index   int, name str

Normals are computed at the frame's native resolution (where SNE+ sees the
true pixel neighbourhoods and the true intrinsics) and then area-averaged to
the input size and renormalised; see ``docs/decisions.md``.

>>> from sneroadseg.workflows.data import split_frames
>>> train, val = split_frames(["um_000000", "um_000001", "uu_000000", "uu_000001"], 0.5, seed=0)
>>> sorted(train + val) == ["um_000000", "um_000001", "uu_000000", "uu_000001"]
True
"""
from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .. import io as sio
from ..kitti.dataset import Frame
from ..model.roadseg import MAX_INPUT_PIXELS, check_size, nearest_valid_size  # noqa: F401 (re-exported)
from ..normals.choice import DEFAULT as DEFAULT_NORMALS
from ..normals.choice import NormalChoice

#: Bump when the cached normals would change (method, orientation, dtype).
NORMALS_CACHE_VERSION = "sne_plus-v1"


# --------------------------------------------------------------------------- splits


def split_frames(names: Sequence[str], val_fraction: float, seed: int = 0) -> tuple[list[str], list[str]]:
    """Deterministic train/validation split of frame names, stratified by category.

    Within each category (``um``, ``umm``, ``uu``, ...: the text before the
    first ``_``) frames are ranked by ``sha1(f"{seed}:{name}")`` and the first
    ``round(n * val_fraction)`` go to validation. The result depends only on
    the set of names and the seed, not on their order, and a frame keeps its
    side when unrelated categories change.

    >>> split_frames(["a_1", "a_2", "a_3", "a_4"], 0.25, seed=1)[1]
    ['a_1']
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if len(set(names)) != len(names):
        raise ValueError("split_frames: names contain duplicates")
    by_cat: dict[str, list[str]] = {}
    for n in names:
        by_cat.setdefault(n.split("_", 1)[0], []).append(n)
    train, val = [], []
    for cat in sorted(by_cat):
        ranked = sorted(by_cat[cat], key=lambda n: hashlib.sha1(f"{seed}:{n}".encode()).hexdigest())
        k = int(round(len(ranked) * val_fraction))
        val += ranked[:k]
        train += ranked[k:]
    if val_fraction > 0 and not val and len(names) >= 2:
        # Too few frames per category to round up: still give validation one frame.
        val, train = train[:1], train[1:]
    return sorted(train), sorted(val)


# --------------------------------------------------------------------------- frames


def list_frames(root: str | os.PathLike, split: str = "training",
                names: Sequence[str] | None = None, skipped: list[str] | None = None,
                keep_without_depth: bool = False) -> list[Frame]:
    """The frames of ``root/split`` (:class:`sneroadseg.kitti.Frame`) that RoadSeg+ can read.

    :class:`sneroadseg.kitti.KittiRoad` finds the files; this checks what
    RoadSeg+ needs beyond the benchmark's layout: an image, a depth map and a
    calib file for every frame (ground truth is optional). Raises
    ``ValueError`` for an empty root and ``FileNotFoundError`` naming the
    first missing file. With ``names`` only those frames are returned and
    checked (e.g. the few real KITTI frames that have depth).

    With a list as ``skipped``, frames without a depth map are left out and
    their names appended to it instead (a KITTI root where only some frames
    have depth); ``ValueError`` when no frame is left. With
    ``keep_without_depth`` they are kept (their ``depth`` is ``None``: RGB-only
    frames, see :class:`RoadDataset`). A missing calib file is always an error.
    """
    from ..kitti import KittiRoad

    root = Path(root)
    if not (root / split).is_dir():
        raise FileNotFoundError(f"{root / split}: no such data folder (expected the KITTI road layout)")
    image_dir = root / split / "image_2"
    if not image_dir.is_dir() or not any(image_dir.glob("*.png")):
        raise ValueError(f"{image_dir}: no images, the data root is empty")
    ds = KittiRoad(root, split)
    frames = ds.frames
    _check_scene_list(ds.dir, [f.name for f in frames])
    if names is not None:
        unknown = [n for n in names if n not in {f.name for f in frames}]
        if unknown:
            raise ValueError(f"{ds.dir}: unknown frames {unknown[:5]}")
        if not names:
            raise ValueError("frames is empty: nothing to load")
        from collections import Counter

        twice = sorted(n for n, k in Counter(names).items() if k > 1)
        if twice:
            raise ValueError(f"{ds.dir}: frame {twice[0]} is listed twice")
        frames = [ds[n] for n in names]
    out = []
    for f in frames:
        for kind in ("image", "depth", "calib"):
            if getattr(f, kind) is None and not (kind == "depth" and (skipped is not None or keep_without_depth)):
                raise FileNotFoundError(f"{ds.path_of(f, kind)}: missing {kind} file for frame {f.name}")
        if f.depth is None and not keep_without_depth:
            skipped.append(f.name)  # type: ignore[union-attr]  # (None only raises above)
            continue
        out.append(f)
    if not out:
        raise ValueError(f"{ds.dir}: none of the {len(skipped or [])} frames has a depth map "
                         f"(depth_u16/), e.g. {(skipped or ['?'])[0]}")
    return out


def required_file(frame: Frame, kind: str) -> Path:
    """The frame's file of ``kind`` (image, depth, calib, gt); ``FileNotFoundError`` where it has none."""
    path = getattr(frame, kind)
    if path is None:
        raise FileNotFoundError(f"frame {frame.name} has no {kind} file")
    return path


def _check_scene_list(split_dir: Path, names: list[str]) -> None:
    """A rendered set (with ``scenes.json``) must hold exactly the frames its list names."""
    import json

    listing = split_dir / "scenes.json"
    if not listing.is_file():
        return
    try:
        listed = [str(f["name"]) for f in json.loads(listing.read_text())["frames"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{listing}: not a readable scene list ({type(exc).__name__}: {exc})") from None
    extra, missing = sorted(set(names) - set(listed)), sorted(set(listed) - set(names))
    if extra or missing:
        detail = "; ".join(p for p in (f"{len(extra)} not listed (e.g. {extra[0]})" if extra else "",
                                       f"{len(missing)} listed but missing (e.g. {missing[0]})" if missing else "")
                           if p)
        raise ValueError(f"{split_dir}: the frames on disk do not match {listing.name} ({detail}); "
                         "the set is incomplete or mixed: render it again")


def _image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` from a PNG's header."""
    h, w = sio.png_size(path)
    return w, h


# --------------------------------------------------------------------------- normals


def _file_digest(*paths: Path, choice: NormalChoice = DEFAULT_NORMALS) -> str:
    """The cache key of normals made from ``paths`` by ``choice``: SHA-1 of the contents, 16 hex digits."""
    h = hashlib.sha1(NORMALS_CACHE_VERSION.encode())
    h.update(choice.label.encode())
    for p in paths:
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _normals_tag(key: str, normals: np.ndarray) -> str:
    """SHA-256 of a cache entry's key, shape and bytes (16 hex digits): the tag its name carries."""
    h = hashlib.sha256(f"{key}:{normals.dtype.str}:{normals.shape}".encode())
    h.update(np.ascontiguousarray(normals).data)
    return h.hexdigest()[:16]


def _cache_entries(cache_dir: Path, name: str, key: str) -> list[Path]:
    """Entries ``<name>.<key>.<tag>.npy`` in ``cache_dir`` (exactly the names :func:`frame_normals` writes)."""
    exact = re.compile(re.escape(f"{name}.{key}.") + "[0-9a-f]{16}" + re.escape(".npy"))
    return sorted(p for p in cache_dir.glob(f"{glob.escape(name)}.{key}.*.npy") if exact.fullmatch(p.name))


def _read_cached_normals(cache_dir: Path, name: str, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """The cached normals of a frame whose content matches the tag in their name, or None.

    An entry that does not match (a changed byte, a truncated or replaced
    file, the wrong shape) is reported in one line on stderr and removed.
    """
    for path in _cache_entries(cache_dir, name, key):
        try:
            n = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError):
            n = None
        if (isinstance(n, np.ndarray) and n.shape == shape and n.dtype == np.float32
                and path.name == f"{name}.{key}.{_normals_tag(key, n)}.npy"):
            return n
        print(f"warning: {path}: the cached normals do not match their hash (a changed or replaced "
              "file); computing them again", file=sys.stderr)
        with contextlib.suppress(OSError):
            path.unlink()
    return None


def compute_normals(depth: np.ndarray, K: np.ndarray, choice: NormalChoice = DEFAULT_NORMALS) -> np.ndarray:
    """Normals (H x W x 3 float32) of ``choice`` (SNE+ by default), invalid pixels 0."""
    return choice.compute(depth, K)


def frame_normals(frame: Frame, depth: np.ndarray, K: np.ndarray,
                  cache_dir: str | os.PathLike | None,
                  choice: NormalChoice = DEFAULT_NORMALS) -> np.ndarray:
    """Normals of a frame, read from or written to ``cache_dir`` when given.

    The cache key hashes the depth and calib file contents, the estimator
    and radius and the method version, so an edited depth map or calibration
    never serves stale normals, nor one estimator another's. An entry is
    ``<frame>.<key>.<tag>.npy``, ``tag`` a SHA-256 of the key and the
    normals: an entry whose content does not give its tag is reported in
    one line on stderr, removed and computed again.
    """
    depth_file, calib_file = required_file(frame, "depth"), required_file(frame, "calib")
    if cache_dir is None:
        return compute_normals(depth, K, choice)
    cache_dir = Path(cache_dir)
    key = _file_digest(depth_file, calib_file, choice=choice)
    cached = _read_cached_normals(cache_dir, frame.name, key, depth.shape + (3,))
    if cached is not None:
        return cached
    n = compute_normals(depth, K, choice)
    entry = cache_dir / f"{frame.name}.{key}.{_normals_tag(key, n)}.npy"
    for old in sio.stale_temps_of(entry):  # a killed writer's (this exact entry's temporary name only)
        old.unlink(missing_ok=True)
    with sio.atomic_path(entry) as tmp, open(tmp, "wb") as fh:
        np.save(fh, n)
    return n


# --------------------------------------------------------------------------- resizing


def resize_rgb(rgb: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """3 x H0 x W0 float -> 3 x h x w, bilinear (antialiased when shrinking)."""
    if rgb.shape[-2:] == (h, w):
        return rgb
    shrink = h < rgb.shape[-2] or w < rgb.shape[-1]
    out = F.interpolate(rgb[None], size=(h, w), mode="bilinear", align_corners=False, antialias=shrink)
    return out[0].clamp_(0.0, 1.0)


def resize_normals(n: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """3 x H0 x W0 unit normals (0 = invalid) -> 3 x h x w, area-averaged and renormalised.

    Averaging then renormalising is the mean direction of the pixels a cell
    covers; nearest sampling would alias the depth noise. Cells whose
    pixels are all invalid stay 0.
    """
    if n.shape[-2:] == (h, w):
        return n
    if h <= n.shape[-2] and w <= n.shape[-1]:
        m = F.adaptive_avg_pool2d(n[None], (h, w))[0]
    else:
        m = F.interpolate(n[None], size=(h, w), mode="bilinear", align_corners=False)[0]
    norm = torch.linalg.vector_norm(m, dim=0, keepdim=True)
    return torch.where(norm > 1e-6, m / norm.clamp_min(1e-6), torch.zeros_like(m))


def resize_mask(mask: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """H0 x W0 integer/bool mask -> h x w, nearest."""
    if mask.shape[-2:] == (h, w):
        return mask
    out = F.interpolate(mask[None, None].to(torch.uint8), size=(h, w), mode="nearest")[0, 0]
    return out.to(mask.dtype)


# --------------------------------------------------------------------------- augmentation


@dataclass(frozen=True)
class Augment:
    """Random horizontal flip and photometric jitter (RGB only); factors are ranges around 1.

    The last five are off by default (and then draw nothing, so the draws of
    the others stay as they were): ``colour`` a per-channel gain range (white
    balance), ``noise`` the largest standard deviation of Gaussian sensor
    noise, ``blur`` the chance of a 3 x 3 box blur (defocus, motion),
    ``normal_dropout`` the chance that the sample's normals are zeroed (so
    that the network also works on RGB-only frames), and ``zoom`` the largest
    zoom minus 1: a random crop of 1/f of the width and height, f uniform in
    [1, 1 + zoom], resized back to the sample's size (a longer focal length
    at another principal point; the normals stay valid, since camera-frame
    normals do not depend on the intrinsics).
    """

    flip: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    colour: float = 0.0
    noise: float = 0.0
    blur: float = 0.0
    normal_dropout: float = 0.0
    zoom: float = 0.0

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        rgb, normals = sample["rgb"], sample["normals"]
        if rng.random() < self.flip:
            rgb = rgb.flip(-1)
            # A mirrored image sees the mirrored scene: the camera-frame x axis
            # changes sign, so does the normals' x component.
            normals = normals.flip(-1) * torch.tensor([-1.0, 1.0, 1.0]).view(3, 1, 1)
            sample = {**sample, "label": sample["label"].flip(-1), "valid": sample["valid"].flip(-1)}
        if self.zoom > 0:
            rgb, normals, sample = zoom_crop(rgb, normals, sample, 1.0 + rng.uniform(0.0, self.zoom), rng)
        # Always three draws, so that turning one jitter off leaves the others' draws unchanged.
        b, c, s = (1.0 + rng.uniform(-r, r) for r in (self.brightness, self.contrast, self.saturation))
        if b != 1.0:
            rgb = rgb * b
        if s != 1.0:
            grey = rgb.mean(dim=0, keepdim=True)
            rgb = grey + (rgb - grey) * s                # saturation around each pixel's grey
        if c != 1.0:
            rgb = rgb.mean() + (rgb - rgb.mean()) * c    # contrast around the image mean
        if self.colour > 0:
            gains = 1.0 + rng.uniform(-self.colour, self.colour, 3)
            rgb = rgb * torch.tensor(gains, dtype=rgb.dtype).view(3, 1, 1)
        if self.blur > 0 and rng.random() < self.blur:
            rgb = F.avg_pool2d(F.pad(rgb[None], (1, 1, 1, 1), mode="replicate"), 3, stride=1)[0]
        if self.noise > 0:
            sigma = rng.uniform(0.0, self.noise)
            g = torch.Generator().manual_seed(int(rng.integers(0, 2**31)))
            rgb = rgb + sigma * torch.randn(rgb.shape, generator=g, dtype=rgb.dtype)
        if self.normal_dropout > 0 and rng.random() < self.normal_dropout:
            normals = torch.zeros_like(normals)
        return {**sample, "rgb": rgb.clamp(0.0, 1.0), "normals": normals}


def zoom_crop(rgb: torch.Tensor, normals: torch.Tensor, sample: dict, factor: float,
              rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """A random crop of 1/``factor`` of the sample's width and height, resized back to its size.

    Image bilinear, normals bilinear and renormalised (:func:`resize_normals`),
    labels and the valid mask nearest. The crop's corner is uniform over the
    positions that keep it inside the image.
    """
    h, w = rgb.shape[-2:]
    cw, ch = max(1, round(w / factor)), max(1, round(h / factor))
    if (cw, ch) == (w, h):
        return rgb, normals, sample
    x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    box = (slice(y0, y0 + ch), slice(x0, x0 + cw))
    return (resize_rgb(rgb[:, box[0], box[1]], w, h), resize_normals(normals[:, box[0], box[1]], w, h),
            {**sample, "label": resize_mask(sample["label"][box], w, h),
             "valid": resize_mask(sample["valid"][box], w, h)})


# --------------------------------------------------------------------------- dataset


@dataclass
class NativeSample:
    """One frame decoded at its native resolution (H x W), before any resizing or augmentation."""

    frame: Frame
    rgb: np.ndarray            # H x W x 3 uint8
    depth: np.ndarray          # H x W float32 metres, 0 = none
    K: np.ndarray              # 3 x 3 intrinsics of the image
    normals: np.ndarray        # H x W x 3 float32, 0 where invalid
    road: np.ndarray | None    # H x W bool ground-truth road, None without ground truth
    valid: np.ndarray | None   # H x W bool evaluated pixels


def load_frame(frame: Frame, normals: NormalChoice = DEFAULT_NORMALS,
               cache_dir: str | os.PathLike | None = None) -> NativeSample:
    """Decode a frame's image, depth and ground truth, and compute (or read cached) normals.

    Each file is read once; ``ValueError`` names the file whose size does
    not match the image.
    """
    from ..calib import intrinsics_from_calib

    image = required_file(frame, "image")
    rgb = sio.read_rgb(image)
    depth: np.ndarray
    if frame.depth is None:  # an RGB-only frame: no depth, so no normals (all zero, "unknown")
        depth = np.zeros(rgb.shape[:2], np.float32)
    else:
        depth = sio.read_depth_u16(frame.depth)
    if depth.shape != rgb.shape[:2]:  # (only a read depth map can differ)
        raise ValueError(f"{frame.depth}: depth is {depth.shape[1]}x{depth.shape[0]} but image "
                         f"{image.name} is {rgb.shape[1]}x{rgb.shape[0]}")
    fx, fy, u0, v0 = intrinsics_from_calib(required_file(frame, "calib"))
    K = np.array([[fx, 0, u0], [0, fy, v0], [0, 0, 1]], np.float64)
    n = (np.zeros(depth.shape + (3,), np.float32) if frame.depth is None
         else frame_normals(frame, depth, K, cache_dir, normals))
    road = valid = None
    if frame.gt is not None:
        from ..kitti import decode_gt

        gt = sio.read_rgb(frame.gt)
        if gt.shape != rgb.shape:
            raise ValueError(f"{frame.gt}: ground truth is {gt.shape[1]}x{gt.shape[0]} but image "
                             f"{image.name} is {rgb.shape[1]}x{rgb.shape[0]}")
        road, valid = decode_gt(gt, name=str(frame.gt))
        road, valid = np.asarray(road, bool), np.asarray(valid, bool)
    return NativeSample(frame, rgb, depth, K, n, road, valid)


def to_network_sample(nat: NativeSample, size: tuple[int, int], index: int = 0) -> dict:
    """The network's sample (tensors at ``size`` = (W, H)) of a native one; see the module docstring."""
    w, h = size
    rgb = torch.tensor(nat.rgb).permute(2, 0, 1).float().div_(255.0)  # copies: decoded arrays may be read-only
    normals = torch.tensor(nat.normals).permute(2, 0, 1).contiguous()
    hh, ww = nat.rgb.shape[:2]
    road = torch.zeros(hh, ww, dtype=torch.bool) if nat.road is None else torch.tensor(nat.road)
    valid = torch.zeros(hh, ww, dtype=torch.bool) if nat.valid is None else torch.tensor(nat.valid)
    return {
        "rgb": resize_rgb(rgb, w, h),
        "normals": resize_normals(normals, w, h),
        "label": resize_mask(road & valid, w, h).long(),
        "valid": resize_mask(valid, w, h),
        "index": index,
        "name": nat.frame.name,
    }


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch thread, as a DataLoader worker does.

    Torch's resizing and element-wise kernels round a few values differently
    with the number of threads that split them (a vectorised chunk and a
    scalar tail); samples made in the main process (``workers=0``) therefore
    use one thread too, so that every worker count gives the same bits.
    """
    n = torch.get_num_threads()
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class RoadDataset(torch.utils.data.Dataset):
    """RGB + SNE+ normals + road labels of a KITTI-layout root, at a network input size.

    Args:
        root: data root holding ``split/image_2`` etc.
        split: ``"training"`` or ``"testing"`` (any sub-folder name works).
        size: ``(W, H)``, multiples of 32; ``None`` = the first frame's size
            rounded to the nearest multiple of 32.
        frames: frame names to keep (e.g. one side of :func:`split_frames`);
            ``None`` = all.
        augment: flip + jitter (``True`` = :class:`Augment` defaults, or an
            :class:`Augment`). Random draws depend only on ``seed``, the
            epoch (:meth:`set_epoch`) and the index, and samples are made on
            one torch thread (:func:`one_torch_thread`), so runs give the same
            bits whatever the worker count.
        cache_dir: folder for cached normals (``.npy``), or ``None``.
        in_memory: keep decoded, resized samples in RAM (small sets, e.g. the demo).
        skip_missing_depth: leave out frames without a depth map (their names
            are in ``self.skipped``) instead of raising ``FileNotFoundError``.
        rgb_only: keep frames without a depth map as RGB-only samples, with
            all-zero normals (what the network sees when normals are
            unknown; train with ``Augment(normal_dropout=...)`` so that it
            learns to work without them).
        normals: the estimator of the normal input
            (:class:`~sneroadseg.normals.NormalChoice`; ``None`` = SNE+, radius 1).
        borrow: paint samples with real frames' colours before the
            augmentation (:class:`~sneroadseg.workflows.appearance.BorrowAppearance`),
            with draws of their own (seed, epoch, index); ``None`` = never.

    >>> ds = RoadDataset("demo_data", size=(320, 96))  # doctest: +SKIP
    >>> ds[0]["rgb"].shape                              # doctest: +SKIP
    torch.Size([3, 96, 320])
    """

    def __init__(self, root: str | os.PathLike, split: str = "training", size: Sequence[int] | None = None,
                 frames: Sequence[str] | None = None, augment: bool | Augment = False,
                 cache_dir: str | os.PathLike | None = None, seed: int = 0, in_memory: bool = False,
                 skip_missing_depth: bool = False, normals: NormalChoice | None = None,
                 rgb_only: bool = False, borrow: Callable[[dict, np.random.Generator], dict] | None = None):
        self.root = Path(root)
        self.normals = normals or DEFAULT_NORMALS
        self.split = split
        self.skipped: list[str] = []
        self.frames = list_frames(root, split, frames, self.skipped if skip_missing_depth else None,
                                  keep_without_depth=rgb_only)
        self.check_sizes()  # fail before training starts, not at epoch 7
        if size is None:
            w0, h0 = _image_size(required_file(self.frames[0], "image"))
            size = nearest_valid_size(w0), nearest_valid_size(h0)
        self.size = check_size(size)
        self.augment = Augment() if augment is True else (augment or None)
        self.cache_dir = cache_dir
        self.seed = int(seed)
        self.epoch = 0
        self._memory: dict[int, dict] | None = {} if in_memory else None
        self.borrow = borrow

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch`` (call before each epoch)."""
        self.epoch = int(epoch)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.frames]

    def load_native(self, i: int) -> NativeSample:
        """Frame ``i`` decoded at its native resolution, with its normals (:func:`load_frame`)."""
        return load_frame(self.frames[i], self.normals, self.cache_dir)

    def base_sample(self, i: int) -> dict:
        """Sample ``i`` before any augmentation (kept in RAM with ``in_memory``)."""
        if self._memory is not None and i in self._memory:
            return self._memory[i]
        sample = to_network_sample(self.load_native(i), self.size, i)
        if self._memory is not None:
            self._memory[i] = sample
        return sample

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        with one_torch_thread():
            sample = self.base_sample(i)
            if self.borrow is not None:  # a stream of its own: the augmentation's draws stay as they were
                sample = self.borrow(sample, np.random.default_rng([self.seed, self.epoch, i, 1]))
            if self.augment is not None:
                rng = np.random.default_rng([self.seed, self.epoch, i])
                sample = self.augment(sample, rng)
        return sample

    def check_sizes(self) -> None:
        """Raise ``ValueError`` when an image and its depth map differ in size (headers only)."""
        for f in self.frames:
            if f.depth is None:
                continue
            image = required_file(f, "image")
            si, sd = _image_size(image), _image_size(f.depth)
            if si != sd:
                raise ValueError(f"{f.depth}: depth is {sd[0]}x{sd[1]} but image {image.name} is {si[0]}x{si[1]}")


class MixedDataset(torch.utils.data.Dataset):
    """Several :class:`RoadDataset` s (e.g. synthetic RGB-D scenes and real RGB-only frames) as one.

    They must share the input size and the normal estimator; each keeps its
    own augmentation. Index ``i`` runs through the parts in order.
    """

    def __init__(self, *parts: RoadDataset) -> None:
        if not parts:
            raise ValueError("MixedDataset needs at least one dataset")
        for p in parts[1:]:
            if p.size != parts[0].size or p.normals != parts[0].normals:
                raise ValueError(f"{p.root}: input size {p.size} / normals {p.normals.label} differ from "
                                 f"{parts[0].root}'s ({parts[0].size}, {parts[0].normals.label})")
        self.parts = list(parts)
        self.size, self.normals = parts[0].size, parts[0].normals
        self.skipped = [n for p in parts for n in p.skipped]
        self.frames = [f for p in parts for f in p.frames]

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.frames]

    def __len__(self) -> int:
        return sum(len(p) for p in self.parts)

    def set_epoch(self, epoch: int) -> None:
        for p in self.parts:
            p.set_epoch(epoch)

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        for p in self.parts:
            if i < len(p):
                return p[i]
            i -= len(p)
        raise AssertionError("unreachable")
