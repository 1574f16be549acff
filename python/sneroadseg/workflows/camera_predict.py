"""Prediction on your own camera: a folder, glob or video of images and one camera file (docs/camera.md).

:class:`CameraPredictor` is a checkpoint's network behind one camera:
``predict(rgb, depth=None)`` undistorts the frame (:mod:`sneroadseg.camera`),
computes the normals from the depth (none without it: the network's
missing-normals path), runs the network and returns a :class:`CameraResult`:
the road probability at the frame's size, its 8-bit confidence, the mask at
the threshold, the road plane and the metric freespace grid
(:mod:`sneroadseg.freespace_grid`). The road plane is, in this order, the one
given (camera height and pitch), the camera file's ``Tr_cam_to_road`` (a
KITTI calib file), or fitted to the depth of the pixels the network calls
road (:func:`sneroadseg.road_plane.fit_road_plane`), smoothed over the
stream (:class:`~sneroadseg.road_plane.PlaneSmoother`); a frame without any
has no grid. :meth:`CameraPredictor.stream` runs over a stream of frames.

:func:`predict_images` is what ``sneroadseg predict --images`` runs: for each
input frame (named after its file, or ``<video>_<index>`` for a video) it
writes

    OUT/<name>.png            8-bit confidence round(255 p), the undistorted frame's size
    OUT/overlay/<name>.png    the undistorted image, the road at the threshold in green
    OUT/grid/<name>.png/.npz  the freespace grid (docs/camera.md gives the format)
    OUT/plane/<name>.json     the road plane used, its source, and the inliers' residual
    VIDEO_OUT (video_out)     the overlays as one video (:class:`VideoOut`, codec mp4v)

The frames are pipelined (:mod:`.pipeline`): the next frames are read,
undistorted, given their normals and resized while the network runs, and
the frames before are finished (plane, grid) and written on another thread,
in order; ``prefetch=0`` runs one frame at a time, with the same files.

Depth files pair with images by name (``<name>.png`` 16-bit, ``.npy``,
``.tif``/``.tiff`` or ``.exr``): integer values are multiplied by
``depth_scale`` (metres per stored unit; 0.001 for millimetre PNGs), float
ones are metres. A depth map whose median lies above 1 km or below 1 cm is
refused as the wrong unit.

>>> from sneroadseg.workflows.camera_predict import list_inputs
>>> list_inputs("no/such/folder")
Traceback (most recent call last):
...
FileNotFoundError: no/such/folder: no such folder, image, glob match or video
"""
from __future__ import annotations

import glob as globlib
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import io as sio
from ..camera import Camera, read_camera
from ..freespace_grid import FreespaceGrid, GridSpec, freespace_grid, write_grid
from ..road_plane import PlaneSmoother, RoadPlane, fit_road_plane
from .pipeline import DEFAULT_PREFETCH, DEFAULT_WORKERS, OrderedMap, OrderedSink

if TYPE_CHECKING:
    import torch

    from ..calib import Calibration

PathLike = str | os.PathLike

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
DEPTH_SUFFIXES = (".png", ".npy", ".tif", ".tiff", ".exr")

#: Median depths (m) outside this range are taken for a wrong ``depth_scale``.
DEPTH_MEDIAN_RANGE = (0.01, 1000.0)

__all__ = ["CameraPredictor", "CameraResult", "predict_images", "list_inputs", "read_depth_file",
           "pair_depth", "iter_frames", "check_depth_unit"]


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class Inputs:
    """What ``--images`` names: image files (sorted by name) or one video."""

    images: tuple[Path, ...] = ()
    video: Path | None = None

    @property
    def names(self) -> list[str] | None:
        """The frames' names (file stems); ``None`` for a video (known while it is read)."""
        return None if self.video is not None else [p.stem for p in self.images]


def list_inputs(spec: PathLike) -> Inputs:
    """A folder (its images), a glob pattern, one image or a video; errors name ``spec``."""
    text = os.fspath(spec)
    path = Path(text)
    if path.is_dir():
        images = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not images:
            raise ValueError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    elif path.is_file():
        if path.suffix.lower() in IMAGE_SUFFIXES:
            images = [path]
        else:
            return Inputs(video=path)
    elif any(ch in text for ch in "*?["):
        images = sorted(Path(p) for p in globlib.glob(text)
                        if Path(p).is_file() and Path(p).suffix.lower() in IMAGE_SUFFIXES)
        if not images:
            raise ValueError(f"{text}: the pattern matches no images")
    else:
        raise FileNotFoundError(f"{text}: no such folder, image, glob match or video")
    seen: dict[str, Path] = {}
    for p in images:
        if p.stem in seen:
            raise ValueError(f"{p} and {seen[p.stem]} have the same name {p.stem}: their outputs would collide")
        seen[p.stem] = p
    return Inputs(images=tuple(images))


def read_image(path: Path) -> np.ndarray:
    """An image file as H x W x 3 uint8 RGB."""
    import cv2

    if path.suffix.lower() == ".png":
        return sio.read_rgb(path)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def iter_frames(inputs: Inputs) -> Iterator[tuple[str, np.ndarray]]:
    """``(name, rgb)`` of every frame, read one at a time (a video through ``cv2.VideoCapture``)."""
    import cv2

    if inputs.video is None:
        for p in inputs.images:
            yield p.stem, read_image(p)
        return
    cap = cv2.VideoCapture(str(inputs.video))
    try:
        if not cap.isOpened():
            raise ValueError(f"{inputs.video}: not a readable video (cv2.VideoCapture cannot open it)")
        i = 0
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            yield f"{inputs.video.stem}_{i:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            i += 1
        if i == 0:
            raise ValueError(f"{inputs.video}: not a readable video (no frame could be decoded)")
    finally:
        cap.release()


def pair_depth(folder: PathLike, names: list[str] | None) -> tuple[dict[str, Path], list[str]]:
    """``(name -> depth file, depth files that pair with no image)`` of a depth folder.

    ``names`` None (a video) pairs everything. ``ValueError`` when the folder
    has no depth files, or two for one name.
    """
    d = Path(folder)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such depth folder")
    found: dict[str, Path] = {}
    for p in sorted(d.iterdir()):
        if p.is_file() and p.suffix.lower() in DEPTH_SUFFIXES:
            if p.stem in found:
                raise ValueError(f"{p} and {found[p.stem]}: two depth files for frame {p.stem}")
            found[p.stem] = p
    if not found:
        raise ValueError(f"{d}: no depth files ({', '.join(DEPTH_SUFFIXES)}) in this folder")
    if names is None:
        return found, []
    wanted = set(names)
    return {k: v for k, v in found.items() if k in wanted}, sorted(k for k in found if k not in wanted)


def pair_scans(folder: PathLike, names: list[str] | None) -> tuple[dict[str, Path], list[str]]:
    """``(name -> Velodyne .bin scan, scans that pair with no image)`` of a scan folder (as :func:`pair_depth`)."""
    d = Path(folder)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such Velodyne folder")
    found = {p.stem: p for p in sorted(d.iterdir()) if p.is_file() and p.suffix.lower() == ".bin"}
    if not found:
        raise ValueError(f"{d}: no Velodyne scans (.bin) in this folder")
    if names is None:
        return found, []
    wanted = set(names)
    return {k: v for k, v in found.items() if k in wanted}, sorted(k for k in found if k not in wanted)


def check_lidar_camera(cam: Camera, where: PathLike) -> None:
    """``ValueError`` unless ``cam`` can place LiDAR points: ``Tr_velo_to_cam`` given, no lens distortion.

    A scan is projected with ``P2 R0_rect Tr_velo_to_cam`` straight into the
    pinhole image; with lens distortion the depth would have to skip the
    undistortion that the image goes through, so such cameras are refused.
    """
    if "Tr_velo_to_cam" not in cam.calibration.extra:
        raise ValueError(f"{where}: --velodyne needs the LiDAR-to-camera transform Tr_velo_to_cam, which "
                         "only a KITTI calib file carries; give one with --camera")
    if not cam.is_pinhole:
        raise ValueError(f"{where}: --velodyne needs a camera without lens distortion or rectification")


def depth_from_scan(scan: PathLike, cam: Camera, shape: tuple[int, int]) -> np.ndarray:
    """Dense depth (H x W metres) of a Velodyne ``.bin`` scan in the image of ``cam`` (Delaunay-linear)."""
    from ..depth import read_velodyne
    from ..depth.densify import MARGIN, densify_projection
    from ..depth.velodyne import project_points

    proj = project_points(read_velodyne(scan), cam.calibration, shape, margin=MARGIN)
    h, w = shape
    if not ((proj.u >= -0.5) & (proj.u < w - 0.5) & (proj.v >= -0.5) & (proj.v < h - 0.5)).any():
        raise ValueError(f"{scan}: no scan point projects into the {w} x {h} image")
    return densify_projection(proj, shape, margin=MARGIN)


def _units_per_metre(scale: float) -> float:
    """``1 / scale``, snapped to a whole number when it is one (1000.0 for 0.001, bit for bit as KITTI's reader)."""
    inv = 1.0 / scale
    return float(round(inv)) if abs(inv - round(inv)) <= 1e-9 * inv else inv


def read_depth_file(path: PathLike, scale: float = 0.001) -> np.ndarray:
    """A depth map as H x W float32 metres (0 = none): integers times ``scale``, floats as metres."""
    import cv2

    p = Path(path)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"depth scale must be a positive number of metres per unit, got {scale!r}")
    suffix = p.suffix.lower()
    if suffix == ".png":
        return sio.read_depth_u16(p, _units_per_metre(scale))
    if suffix == ".npy":
        try:
            raw = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{p}: not a readable .npy depth map ({type(exc).__name__})") from None
    else:
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if raw is None:
            raise ValueError(f"{p}: not a readable depth image" + (
                " (OpenCV reads .exr only with OPENCV_IO_ENABLE_OPENEXR=1)" if suffix == ".exr" else ""))
    raw = np.asarray(raw)
    if raw.ndim == 3 and raw.shape[2] >= 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise ValueError(f"{p}: depth must be H x W, got shape {raw.shape}")
    if np.issubdtype(raw.dtype, np.integer):
        depth = raw.astype(np.float64) * scale
    elif np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float64)
    else:
        raise ValueError(f"{p}: depth of dtype {raw.dtype} (integers or floats are read)")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    return depth.astype(np.float32)


def check_depth_unit(depth: np.ndarray, where: str, flag: str = "depth_scale") -> None:
    """``ValueError`` when the median of the depth (m) says the unit is wrong (see :data:`DEPTH_MEDIAN_RANGE`)."""
    valid = depth[depth > 0]
    if valid.size == 0:
        return
    med = float(np.median(valid))
    lo, hi = DEPTH_MEDIAN_RANGE
    if not lo <= med <= hi:
        raise ValueError(f"{where}: median depth {med:.4g} m looks like the wrong unit; {flag} gives metres "
                         "per stored unit (0.001 for millimetre PNGs, 1/256 for some datasets)")


# --------------------------------------------------------------------------- the predictor


@dataclass
class PreparedFrame:
    """A frame ready for the network (:meth:`CameraPredictor.prepare`)."""

    rgb: np.ndarray                  # the undistorted image, H x W x 3 uint8
    depth: np.ndarray | None         # the undistorted depth (m), None without
    calibration: Calibration         # the undistorted frame's
    K: np.ndarray                    # 3 x 3 intrinsics of the undistorted frame
    rgb_t: torch.Tensor              # 3 x h x w at the network's input size
    normals_t: torch.Tensor          # 3 x h x w


@dataclass
class CameraResult:
    """One frame's prediction; arrays at the undistorted frame's size (H x W)."""

    probability: np.ndarray          # float32 in [0, 1]
    confidence: np.ndarray           # uint8, round(255 p): what predict writes
    mask: np.ndarray                 # bool, confidence >= the threshold's k
    rgb: np.ndarray                  # the undistorted image
    depth: np.ndarray | None         # the undistorted depth (m), None without
    plane: RoadPlane | None
    plane_source: str | None         # "given", "calibration", "fitted" or None
    grid: FreespaceGrid | None


class CameraPredictor:
    """A checkpoint's network behind one camera (see the module docstring).

    ``threshold``: the probability at which a pixel counts as road for the
    mask, the overlays and the plane fit (default 0.5). ``plane``: a fixed
    road plane (e.g. ``RoadPlane.from_height_pitch``). ``grid``: the
    freespace grid's cells and ranges (KITTI's BEV by default).
    ``smoothing``: the fitted planes' exponential weight (1 = no smoothing).
    """

    def __init__(self, checkpoint: PathLike, camera: Camera | PathLike, *, levels: int | None = 3,
                 size: tuple[int, int] | None = None, device: str = "cpu", engine: str = "auto",
                 normals=None, tta: str = "none", threshold: float = 0.5, plane: RoadPlane | None = None,
                 grid: GridSpec | None = None, smoothing: float = 0.2, seed: int = 0) -> None:
        from ..model.engine import load_predictor, resolve_engine
        from ..model.tta import check_tta
        from ..normals.choice import NormalChoice
        from .device import resolve_device

        if not (np.isfinite(threshold) and 0.0 <= threshold <= 1.0):
            raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
        self.camera = camera if isinstance(camera, Camera) else read_camera(camera)
        self.tta = check_tta(tta)
        self.device = resolve_device(device)
        resolve_engine(engine, self.device)  # a missing onnxruntime fails before the checkpoint is read
        self.model = load_predictor(checkpoint, levels, self.device, engine=engine, size=size, prepare=False)
        self.trained_normals = self.model.normals or NormalChoice()
        self.normals = normals or self.trained_normals
        self.size = self.model.size
        self.k = int(np.ceil(255 * threshold - 1e-9))
        self.threshold = threshold
        self.fixed_plane = plane
        self.grid_spec = grid or GridSpec()
        self.smoother = PlaneSmoother(alpha=smoothing)
        self.seed = seed

    def input_size(self, frame_size: tuple[int, int]) -> tuple[int, int]:
        """The network's input (W, H): the checkpoint's, else the first frame's in multiples of 32."""
        if self.size is None:
            from ..model.roadseg import check_size, nearest_valid_size

            self.size = check_size((nearest_valid_size(frame_size[0]), nearest_valid_size(frame_size[1])))
        return self.size

    def predict(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> CameraResult:
        """The prediction of one frame (``rgb`` H x W x 3 uint8, ``depth`` H x W metres or None)."""
        prepared = self.prepare(rgb, depth)
        return self.finish(prepared, self.forward(prepared))

    def prepare(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> PreparedFrame:
        """What runs before the network: the frame undistorted, its normals, both resized to the input."""
        import torch

        from .data import resize_normals, resize_rgb

        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be H x W x 3 uint8, got {rgb.dtype} {rgb.shape}")
        h, w = rgb.shape[:2]
        if depth is not None and np.shape(depth) != (h, w):
            raise ValueError(f"depth is {np.shape(depth)[1::-1]} but the image is {w} x {h}")
        und = self.camera.undistorter((w, h))
        rgb_u = und.rgb(rgb)
        depth_u = None if depth is None else und.depth(np.asarray(depth, np.float32))
        fx, fy, u0, v0 = und.calibration.intrinsics
        K = np.array([[fx, 0, u0], [0, fy, v0], [0, 0, 1]], np.float64)
        n = (np.zeros((h, w, 3), np.float32) if depth_u is None else self.normals.compute(depth_u, K))
        nw, nh = self.input_size((w, h))
        with torch.no_grad():
            rgb_t = resize_rgb(torch.tensor(rgb_u).permute(2, 0, 1).float().div_(255.0), nw, nh)
            nrm_t = resize_normals(torch.tensor(n).permute(2, 0, 1).contiguous(), nw, nh)
        return PreparedFrame(rgb_u, depth_u, und.calibration, K, rgb_t, nrm_t)

    def forward(self, prepared: PreparedFrame):
        """The network's road probability (h x w tensor at the input size) of a prepared frame."""
        import torch

        from ..model.tta import tta_mean

        with torch.no_grad():
            return tta_mean(self.model.predict, prepared.rgb_t[None].to(self.device),
                            prepared.normals_t[None].to(self.device), self.tta)[0]

    def finish(self, prepared: PreparedFrame, prob) -> CameraResult:
        """What runs after the network, in frame order (the plane is smoothed over the stream)."""
        from ..model.inference import confidence_map

        h, w = prepared.rgb.shape[:2]
        conf = confidence_map(prob, size=(w, h))
        mask = conf >= self.k
        plane, source = self._plane(prepared.depth, prepared.K, mask)
        grid = None
        if plane is not None or source == "calibration":
            grid = freespace_grid(conf, prepared.calibration, self.grid_spec,
                                  plane=None if source == "calibration" else plane)
        return CameraResult(conf.astype(np.float32) / np.float32(255.0), conf, mask, prepared.rgb, prepared.depth,
                            plane, source, grid)

    def _plane(self, depth: np.ndarray | None, K: np.ndarray, mask: np.ndarray
               ) -> tuple[RoadPlane | None, str | None]:
        if self.fixed_plane is not None:
            return self.fixed_plane, "given"
        calib = self.camera.calibration
        if calib.Tr_cam_to_road is not None:
            return RoadPlane.from_calibration(calib), "calibration"
        fitted = None
        if depth is not None:
            try:
                fitted = fit_road_plane(depth, K, mask, seed=self.seed)
            except ValueError:  # too few road pixels with depth in this frame: keep the last plane
                fitted = None
        smoothed = self.smoother.update(fitted)
        if smoothed is None:
            return None, None
        return smoothed, "fitted" if fitted is not None else "fitted (previous frames)"

    def stream(self, frames: Iterable[tuple[str, np.ndarray, np.ndarray | None]], *,
               prefetch: int = DEFAULT_PREFETCH, workers: int = DEFAULT_WORKERS
               ) -> Iterator[tuple[str, CameraResult]]:
        """``(name, result)`` for each ``(name, rgb, depth or None)``, in order.

        The next ``prefetch`` frames are read and prepared (:meth:`prepare`)
        on ``workers`` threads while the network runs (:mod:`.pipeline`); 0:
        one frame at a time. The results are the same either way.
        """
        for name, prepared in self.prepare_stream(frames, prefetch=prefetch, workers=workers):
            yield name, self.finish(prepared, self.forward(prepared))

    def prepare_stream(self, frames: Iterable[tuple[str, np.ndarray, np.ndarray | None]], *,
                       prefetch: int = DEFAULT_PREFETCH, workers: int = DEFAULT_WORKERS
                       ) -> Iterator[tuple[str, PreparedFrame]]:
        """``(name, prepared frame)`` in order, read and prepared up to ``prefetch`` frames ahead."""
        with OrderedMap(lambda f: (f[0], self.prepare(f[1], f[2])), frames, prefetch=prefetch, workers=workers,
                        name_of=lambda f: f[0]) as prepared:
            yield from prepared


# --------------------------------------------------------------------------- the command


def predict_images(checkpoint: PathLike, images: PathLike, camera: PathLike, out: PathLike, *,
                   depth_dir: PathLike | None = None, depth_scale: float = 0.001,
                   velodyne_dir: PathLike | None = None,
                   camera_height: float | None = None, camera_pitch: float | None = None,
                   levels: int | None = 3, size: tuple[int, int] | None = None, device: str = "cpu",
                   engine: str = "auto", overlays: bool = True, threshold: float = 0.5,
                   grid: GridSpec | None = None, progress: bool = True, info: list | None = None,
                   normals=None, tta: str = "none", video_out: PathLike | None = None,
                   prefetch: int = DEFAULT_PREFETCH, workers: int = DEFAULT_WORKERS) -> list[Path]:
    """Write maps, overlays, grids and planes for every frame of ``images``; returns the maps written.

    See the module docstring for the files. Everything that can be checked
    before the first frame is: the inputs, the camera file, the depth
    pairing, the first depth map's unit and that ``video_out`` can be
    written (``ValueError``, nothing written). ``video_out``: the overlays
    as one video too (:class:`VideoOut`). ``prefetch``, ``workers``: frames
    read and prepared ahead of the network while the frames before are
    written (:mod:`.pipeline`; 0: one frame at a time, the same files).
    """
    from ..progress import progress_bar
    from .predict import rgb_only_note

    if camera_pitch is not None and camera_height is None:
        raise ValueError("a camera pitch needs the camera height too (--camera-height)")
    plane = None if camera_height is None else RoadPlane.from_height_pitch(camera_height, camera_pitch or 0.0)
    inputs = list_inputs(images)
    cam = read_camera(camera)
    for image in inputs.images:  # sizes from the headers: a frame the camera does not fit fails before any work
        if image.suffix.lower() == ".png":
            h, w = sio.png_size(image)
            try:
                cam.for_size((w, h))
            except ValueError as exc:
                raise ValueError(f"{image}: {exc}") from None
    depth_files, scan_files = _depth_sources(inputs, images, cam, camera, depth_dir, depth_scale, velodyne_dir, info)
    video = None if video_out is None else VideoOut(video_out, video_fps(inputs))
    predictor = CameraPredictor(checkpoint, cam, levels=levels, size=size, device=device, engine=engine,
                                normals=normals, tta=tta, threshold=threshold, plane=plane, grid=grid)
    if predictor.normals != predictor.trained_normals and info is not None:
        info.append(f"warning: {checkpoint} was trained on {predictor.trained_normals.label} normals; "
                    f"predicting with {predictor.normals.label} as asked")
    predictor.model.prepare()
    if info is not None:
        info.append(predictor.model.describe() + ("" if tta == "none" else f"; test-time augmentation: {tta}"))
    out = Path(out)
    rgb_only: list[str] = []

    def frames() -> Iterator[tuple[str, np.ndarray, np.ndarray | None]]:
        for name, rgb in iter_frames(inputs):
            depth = None
            if name in depth_files:
                depth = read_depth_file(depth_files[name], depth_scale)
                if depth.shape != rgb.shape[:2]:
                    raise ValueError(f"{depth_files[name]}: depth is {depth.shape[1]} x {depth.shape[0]} but "
                                     f"image {name} is {rgb.shape[1]} x {rgb.shape[0]}")
                check_depth_unit(depth, str(depth_files[name]), "--depth-scale")
            elif name in scan_files:
                depth = depth_from_scan(scan_files[name], cam.for_size((rgb.shape[1], rgb.shape[0])),
                                        rgb.shape[:2])
            else:
                rgb_only.append(name)
            yield name, rgb, depth

    total = None if inputs.video is not None else len(inputs.images)
    writer = _FrameWriter(predictor, out, overlays, video)
    try:
        with OrderedSink(prefetch) as sink:  # the frames after the network, in order, on a thread of their own
            for name, prepared in progress_bar(predictor.prepare_stream(frames(), prefetch=prefetch, workers=workers),
                                               desc="predict", enabled=progress, total=total):
                sink.submit(writer, name, prepared, predictor.forward(prepared), name=name)
    finally:
        writer.close()
    written, planes = writer.written, writer.planes
    if info is not None:
        w, h = predictor.size or (0, 0)
        info.append(f"network input {w} x {h}; the maps are at each undistorted frame's own size"
                    + ("" if cam.is_pinhole else f" (lens distortion removed with {camera})"))
        if rgb_only:
            info.append(rgb_only_note(rgb_only, getattr(predictor.model.model, "missing_normals", "zeros")))
        how = ", ".join(f"{v} {k}" for k, v in planes.items() if v)
        info.append(f"road planes: {how}; grids in {out / 'grid'}, planes in {out / 'plane'}")
    return written


def _depth_sources(inputs: Inputs, images: PathLike, cam: Camera, camera: PathLike, depth_dir: PathLike | None,
                   depth_scale: float, velodyne_dir: PathLike | None, info: list | None
                   ) -> tuple[dict[str, Path], dict[str, Path]]:
    """``(name -> depth file, name -> Velodyne scan)`` of predict_images, checked before any work."""
    depth_files: dict[str, Path] = {}
    if depth_dir is not None:
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"depth scale must be a positive number of metres per unit, got {depth_scale!r}")
        depth_files, unpaired = pair_depth(depth_dir, inputs.names)
        if not depth_files:
            raise ValueError(f"{depth_dir}: none of its depth files pairs with an image of {images} by name "
                             f"(e.g. {unpaired[0]} has no image)")
        if unpaired and info is not None:
            more = f" ... (+{len(unpaired) - 3} more)" if len(unpaired) > 3 else ""
            info.append(f"warning: {len(unpaired)} depth file(s) in {depth_dir} pair with no image: "
                        f"{', '.join(unpaired[:3])}{more}")
        first = depth_files[sorted(depth_files)[0]]
        check_depth_unit(read_depth_file(first, depth_scale), str(first), "--depth-scale")
    scan_files: dict[str, Path] = {}
    if velodyne_dir is not None:
        if depth_dir is not None:
            raise ValueError("depth maps and Velodyne scans are two sources of depth: give one")
        check_lidar_camera(cam, camera)
        scan_files, unpaired = pair_scans(velodyne_dir, inputs.names)
        if not scan_files:
            raise ValueError(f"{velodyne_dir}: none of its scans pairs with an image of {images} by name "
                             f"(e.g. {unpaired[0]} has no image)")
        if unpaired and info is not None:
            info.append(f"warning: {len(unpaired)} scan(s) in {velodyne_dir} pair with no image")
    return depth_files, scan_files


#: Containers ``--video-out`` writes (OpenCV's VideoWriter, the MPEG-4 part 2 codec ``mp4v``).
VIDEO_OUT_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv")
#: Frames per second of the overlay video of an image folder (a video keeps its own rate).
IMAGES_FPS = 10.0


def video_fps(inputs: Inputs) -> float:
    """The input video's frame rate (``IMAGES_FPS`` for images, or where the video gives none)."""
    if inputs.video is None:
        return IMAGES_FPS
    import cv2

    cap = cv2.VideoCapture(str(inputs.video))
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
    finally:
        cap.release()
    return fps if np.isfinite(fps) and 0 < fps <= 1000 else IMAGES_FPS


class VideoOut:
    """The overlays as one video (``cv2.VideoWriter``, fourcc ``mp4v``), opened at the first frame's size.

    Made before any work: the suffix must be one of
    :data:`VIDEO_OUT_SUFFIXES`, and a probe writer must open at the path
    (the folder, made if need be, is writable, OpenCV has the codec), else a
    ``ValueError`` naming the file. Frames of odd width or height are padded
    with one black column or row (the codec takes even sizes); every frame
    is put at the first one's size.
    """

    def __init__(self, path: PathLike, fps: float) -> None:
        import cv2

        self.path, self.fps = Path(path), float(fps)
        if self.path.suffix.lower() not in VIDEO_OUT_SUFFIXES:
            raise ValueError(f"{self.path}: the overlay video must be one of {', '.join(VIDEO_OUT_SUFFIXES)}")
        if self.path.is_dir():
            raise ValueError(f"{self.path}: is a folder; give the overlay video's file name")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot make its folder ({exc.strerror or exc})") from None
        existed = self.path.exists()
        probe = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (16, 16))
        ok = probe.isOpened()
        probe.release()
        if not existed:
            self.path.unlink(missing_ok=True)
        if not ok:
            raise ValueError(f"{self.path}: OpenCV cannot write this video (codec mp4v in a "
                             f"{self.path.suffix} file; check the folder is writable)")
        self.writer: cv2.VideoWriter | None = None
        self.size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        import cv2

        h, w = rgb.shape[:2]
        if self.size is None:
            self.size = (w + w % 2, h + h % 2)
            self.writer = writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), self.fps,
                                                   self.size)
            if not writer.isOpened():
                raise ValueError(f"{self.path}: OpenCV cannot write a {self.size[0]} x {self.size[1]} video here")
        bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
        if (w, h) != self.size:
            bgr = cv2.resize(bgr, (min(w, self.size[0]), min(h, self.size[1])))
            bgr = cv2.copyMakeBorder(bgr, 0, self.size[1] - bgr.shape[0], 0, self.size[0] - bgr.shape[1],
                                     cv2.BORDER_CONSTANT, value=(0, 0, 0))
        assert self.writer is not None
        self.writer.write(bgr)
        self.frames += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None


class _FrameWriter:
    """What ``predict --images`` does with a frame after the network, called in frame order (one
    thread): the plane, grid and mask (:meth:`CameraPredictor.finish`), then the files."""

    def __init__(self, predictor: CameraPredictor, out: Path, overlays: bool, video: VideoOut | None) -> None:
        self.predictor, self.out, self.overlays, self.video = predictor, out, overlays, video
        self.written: list[Path] = []
        self.planes = {"given": 0, "calibration": 0, "fitted": 0, "none": 0}

    def __call__(self, name: str, prepared: PreparedFrame, prob) -> None:
        from ..kitti import write_confidence
        from .predict import overlay_prediction

        res = self.predictor.finish(prepared, prob)
        out = self.out
        path = out / f"{name}.png"
        write_confidence(path, res.confidence)
        self.written.append(path)
        if self.overlays or self.video is not None:
            drawn = overlay_prediction(res.rgb, res.mask)
            if self.overlays:
                sio.write_png(out / "overlay" / f"{name}.png", drawn, compression=sio.FAST_PNG_COMPRESSION)
            if self.video is not None:
                self.video.write(drawn)
        if res.grid is not None:
            write_grid(out / "grid" / name, res.grid)
        record = {"frame": name, "source": res.plane_source,
                  "plane": None if res.plane is None else res.plane.to_dict()}
        sio.write_text(out / "plane" / f"{name}.json", json.dumps(record, indent=1) + "\n")
        self.planes[(res.plane_source or "none").split(" ")[0]] += 1

    def close(self) -> None:
        if self.video is not None:
            self.video.close()
