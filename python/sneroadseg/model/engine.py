"""Inference engines for a trained RoadSeg+: PyTorch, ONNX Runtime or NNPACK's Winograd kernels on the CPU.

``predict`` runs the pruned network through one of

- ``"torch"``: PyTorch eager; on the CPU the model and inputs are in the
  ``channels_last`` memory format (faster oneDNN convolutions, same values);
- ``"onnxruntime"``: the pruned network exported to ONNX (the exporter of
  :mod:`sneroadseg.model.export`) and run by ONNX Runtime's CPU provider with
  all graph optimisations, about half of PyTorch eager's time on the CPU;
- ``"winograd"``: PyTorch with the 3 x 3 convolutions through NNPACK's
  Winograd kernels (:mod:`sneroadseg.model.winograd`), CPU only: the fastest
  on one thread, slower than onnxruntime on two;
- ``"auto"`` (the default): on the CPU, winograd for one thread (where NNPACK
  runs), else onnxruntime when it is installed, else torch; torch on CUDA.

All three run the network's inference form (:class:`~sneroadseg.model.export.ProbabilityModel`):
BatchNorm folded into the convolutions and the heads in the sub-pixel form of
:mod:`sneroadseg.model.subpixel`, which gives the same probabilities (to
float rounding) without upsampling 64-channel maps to the input size.

The ONNX model is cached beside the checkpoint, in
``<checkpoint>.L<levels>-<W>x<H>-<key>-<tag>.onnx``, where ``key`` is a
SHA-256 of the checkpoint's bytes (whose stored hash is verified first) and
the export settings (levels, size, opset, torch version, cache format), and
``tag`` a SHA-256 of the key and the file's bytes. A changed checkpoint has
another key, so it is never served a stale model; the files of its earlier
contents (exactly the names this module writes) are removed when the new
one is written. A file whose bytes do not give its tag (a flipped bit,
another model copied over it) is reported in one line on stderr, removed
and exported again; onnxruntime opens the bytes that were checked. The
export runs in memory (no ``$TMPDIR``) and files are written atomically, so
two processes exporting at once both end with a complete file.

Example:
    >>> import os, tempfile, torch
    >>> from sneroadseg.model import RoadSegPlus
    >>> from sneroadseg.model.checkpoint import save_checkpoint
    >>> ck = os.path.join(tempfile.mkdtemp(), "ck.pt")
    >>> save_checkpoint(ck, RoadSegPlus("resnet18", levels=2), extra={"input_size": [64, 32]})
    >>> p = load_predictor(ck, levels=2, engine="torch")
    >>> p.engine, p.size, tuple(p(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)).shape)
    ('torch', (64, 32), (1, 32, 64))
"""
from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import json
import os
import re
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from ..normals.choice import NormalChoice

from .roadseg import RoadSegPlus

ENGINES = ("auto", "torch", "onnxruntime", "winograd")
#: Part of the cache key: bump when the exported graph changes for the same settings
#: (2: heads in sub-pixel form; 3: the graph refuses sizes that are not multiples of 32).
CACHE_FORMAT = 3
#: Largest max |onnxruntime - PyTorch| accepted when a cached model is written.
PARITY_TOL = 1e-4


def onnxruntime_available() -> bool:
    """True when ``import onnxruntime`` works."""
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def import_onnxruntime():
    """The onnxruntime module, or a one-line ValueError saying how to get it."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise ValueError("engine 'onnxruntime' needs the onnxruntime package, which is not installed "
                         "(pip install onnxruntime, or sneroadseg[export]); use --engine torch or auto") from None
    return ort


def resolve_engine(engine: str, device: str | torch.device = "cpu", num_threads: int | None = None) -> str:
    """``"torch"``, ``"onnxruntime"`` or ``"winograd"``: what ``engine`` means on ``device``.

    ``auto`` on the CPU is winograd when the engine runs on one thread
    (``num_threads``, default ``torch.get_num_threads()``) and NNPACK runs
    here, else onnxruntime when it is installed, else torch: the fastest
    measured on this project's 2-core CPU (``bench/RESULTS.md``). An engine
    that cannot run (onnxruntime not installed, either of them off the CPU,
    NNPACK not running here) is a ValueError saying what to use instead.

    >>> resolve_engine("torch", "cpu")
    'torch'
    """
    from .winograd import require_winograd, winograd_available

    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    dev = torch.device(device)
    if engine == "auto":
        if dev.type != "cpu":
            return "torch"
        if int(num_threads or torch.get_num_threads()) == 1 and winograd_available():
            return "winograd"
        return "onnxruntime" if onnxruntime_available() else "torch"
    if engine in ("onnxruntime", "winograd") and dev.type != "cpu":
        raise ValueError(f"engine {engine!r} runs on the CPU; use --device cpu, or --engine torch on {dev}")
    if engine == "onnxruntime":
        import_onnxruntime()
    if engine == "winograd":
        require_winograd()
    return engine


# --------------------------------------------------------------------------- runners


class TorchRunner:
    """``(rgb, normals) -> prob`` through PyTorch: the inference form, channels_last on the CPU.

    ``model`` is not changed (the runner holds a folded copy); inputs are not
    checked here (:class:`Predictor` checks them).
    """

    engine = "torch"

    def __init__(self, model: RoadSegPlus, device: torch.device, channels_last: bool | None = None) -> None:
        from .export import ProbabilityModel

        self.device = torch.device(device)
        self.channels_last = self.device.type == "cpu" if channels_last is None else bool(channels_last)
        net = ProbabilityModel(model).to(self.device)
        if self.channels_last:  # Module.to takes memory_format, which torch's typed overloads leave out
            net = net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.model = net

    @torch.no_grad()
    def __call__(self, rgb: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        rgb, normals = rgb.to(self.device, torch.float32), normals.to(self.device, torch.float32)
        if self.channels_last:
            rgb = rgb.contiguous(memory_format=torch.channels_last)
            normals = normals.contiguous(memory_format=torch.channels_last)
        return self.model(rgb, normals).float().cpu().contiguous()


class WinogradRunner:
    """``(rgb, normals) -> prob`` through the inference form with NNPACK's Winograd convolutions (CPU)."""

    engine = "winograd"

    def __init__(self, model: RoadSegPlus) -> None:
        from .export import ProbabilityModel
        from .winograd import to_winograd

        self.model = to_winograd(ProbabilityModel(model).cpu())  # a copy: ``model`` stays where it is

    @torch.no_grad()
    def __call__(self, rgb: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        rgb, normals = (t.to("cpu", torch.float32).contiguous() for t in (rgb, normals))  # NNPACK: float32 NCHW
        return self.model(rgb, normals).contiguous()


def ort_session(path: str | os.PathLike | bytes, num_threads: int | None = None, optimization: str = "all"):
    """An onnxruntime CPU session: ``optimization`` none|basic|extended|all, ``num_threads`` intra-op (default: torch's)."""
    ort = import_onnxruntime()
    levels = {"none": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
              "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
              "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
              "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}
    if optimization not in levels:
        raise ValueError(f"optimization must be one of {', '.join(levels)}, got {optimization!r}")
    so = ort.SessionOptions()
    so.graph_optimization_level = levels[optimization]
    so.intra_op_num_threads = int(num_threads or torch.get_num_threads())
    so.inter_op_num_threads = 1
    # Idle intra-op threads sleep instead of spinning: in predict the frame
    # preparation and writing threads need the cores between two runs.
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3  # errors only: no per-node layout notices on stderr
    model = path if isinstance(path, bytes) else os.fspath(path)
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


class OnnxRuntimeRunner:
    """``(rgb, normals) -> prob`` through an onnxruntime session of an exported model."""

    engine = "onnxruntime"

    def __init__(self, model: str | os.PathLike | bytes, num_threads: int | None = None) -> None:
        self.session = ort_session(model, num_threads)
        shapes = {i.name: i.shape for i in self.session.get_inputs()}
        self.channels = {name: (shape[1] if len(shape) == 4 and isinstance(shape[1], int) else None)
                         for name, shape in shapes.items()}

    def check_inputs(self, rgb: torch.Tensor, normals: torch.Tensor) -> None:
        """ValueError unless rgb/normals are B x C x H x W of the model's channels, H and W multiples of 32.

        The exported graph keeps height and width dynamic: fed another size
        it would return a map of a size other than the input's.
        """
        from .roadseg import check_input_shape

        for name, t in (("rgb", rgb), ("normals", normals)):
            c = self.channels.get(name)
            if not isinstance(t, torch.Tensor) or t.ndim != 4 or (c is not None and t.shape[1] != c):
                got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise ValueError(f"{name} must be a B x {c if c is not None else 'C'} x H x W tensor, got {got}")
        if rgb.shape[0] != normals.shape[0] or rgb.shape[2:] != normals.shape[2:]:
            raise ValueError(f"rgb and normals differ in batch or size: {tuple(rgb.shape)} vs {tuple(normals.shape)}")
        if rgb.shape[0] == 0:
            raise ValueError(f"rgb and normals are empty (shape {tuple(rgb.shape)}); nothing to predict")
        check_input_shape(size=(int(rgb.shape[3]), int(rgb.shape[2])))

    def __call__(self, rgb: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        self.check_inputs(rgb, normals)
        feeds = {"rgb": np.ascontiguousarray(rgb.detach().cpu().numpy(), np.float32),
                 "normals": np.ascontiguousarray(normals.detach().cpu().numpy(), np.float32)}
        (prob,) = self.session.run(["prob"], feeds)
        return torch.from_numpy(prob)


def onnx_bytes(model: RoadSegPlus, levels: int, size: tuple[int, int]) -> bytes:
    """The ``levels``-level network as an ONNX model in memory, exported at ``size = (W, H)``.

    :func:`sneroadseg.model.export.onnx_model_bytes`: nothing is written to
    disk (no ``$TMPDIR``); the export checks onnxruntime against PyTorch to
    :data:`PARITY_TOL`.
    """
    from .export import onnx_model_bytes

    return onnx_model_bytes(model, levels, size=size, check=True)[0]


# --------------------------------------------------------------------------- cache


def cache_key(checkpoint_bytes: bytes, levels: int, size: tuple[int, int]) -> str:
    """SHA-256 (hex) of the checkpoint's bytes and the export settings."""
    from .export import ONNX_OPSET

    w, h = size
    settings = {"format": CACHE_FORMAT, "levels": int(levels), "size": [int(w), int(h)],
                "opset": ONNX_OPSET, "exporter": "torchscript", "torch": torch.__version__}
    digest = hashlib.sha256(checkpoint_bytes)
    digest.update(json.dumps(settings, sort_keys=True).encode())
    return digest.hexdigest()


def content_tag(key: str, data: bytes) -> str:
    """The 16 hex digits a cached model's name carries: SHA-256 of its key and its bytes.

    The file is served only when its bytes and the key of what it was made
    from give the tag in its name: a flipped bit, a truncated file or
    another model copied over it do not.
    """
    return hashlib.sha256(key.encode() + data).hexdigest()[:16]


def cache_path(checkpoint: str | os.PathLike, key: str, levels: int, size: tuple[int, int],
               tag: str) -> Path:
    """Where the ONNX model (content tag ``tag``) of ``checkpoint`` at these settings is cached (beside it)."""
    ck = Path(checkpoint)
    w, h = size
    return ck.with_name(f"{ck.name}.L{levels}-{w}x{h}-{key[:20]}-{tag}.onnx")


def _cache_re(checkpoint: Path, levels: int | None = None, size: tuple[int, int] | None = None,
              key: str | None = None) -> re.Pattern:
    """The exact names of cached models of ``checkpoint`` (this version's and the untagged older ones)."""
    lv = r"\d+" if levels is None else str(int(levels))
    wh = r"\d+x\d+" if size is None else f"{int(size[0])}x{int(size[1])}"
    k = "[0-9a-f]{20}" if key is None else re.escape(key[:20])
    return re.compile(re.escape(checkpoint.name) + rf"\.L{lv}-{wh}-{k}(-[0-9a-f]{{16}})?\.onnx")


def _cached(checkpoint: Path, key: str, levels: int, size: tuple[int, int]) -> list[Path]:
    """This version's cache files of exactly this checkpoint name, key, levels and size."""
    w, h = size
    pattern = f"{glob.escape(checkpoint.name)}.L{levels}-{w}x{h}-{key[:20]}-*.onnx"
    exact = _cache_re(checkpoint, levels, size, key)
    return sorted(p for p in checkpoint.parent.glob(pattern)
                  if (m := exact.fullmatch(p.name)) is not None and m.group(1) is not None)


def read_cached_onnx(checkpoint: str | os.PathLike, key: str, levels: int,
                     size: tuple[int, int]) -> tuple[Path, bytes] | None:
    """The cached model of ``checkpoint`` at these settings whose content matches its name, or None.

    A file under a cache name whose bytes do not give its tag (a changed
    byte, a truncated file, another model copied over it) is reported in one
    line on stderr and removed: it was written by this module (the name is
    exactly one it makes), and the caller exports the model again.
    """
    ck = Path(checkpoint)
    for path in _cached(ck, key, levels, size):
        try:
            data = path.read_bytes()
        except OSError:
            continue
        if path.name.endswith(f"-{content_tag(key, data)}.onnx"):
            return path, data
        print(f"warning: {path}: the cached ONNX model does not match its hash (a changed or replaced "
              "file); exporting it again", file=sys.stderr)
        with contextlib.suppress(OSError):
            path.unlink()
    return None


def _stale(checkpoint: Path, levels: int, size: tuple[int, int], keep: Path) -> list[Path]:
    """Cached models of earlier contents of ``checkpoint`` at the same levels and size.

    Only the exact names :func:`cache_path` makes (and older versions made)
    are matched: a user's ``best.pt.L3-128x64-my_export.onnx`` is not one.
    """
    exact = _cache_re(checkpoint, levels, size)
    return [p for p in checkpoint.parent.glob(f"{glob.escape(checkpoint.name)}.L*.onnx")
            if p != keep and exact.fullmatch(p.name)]


def _stale_temps(checkpoint: Path) -> list[Path]:
    """Temporary files of cached models of ``checkpoint`` that a killed run left (exact names only)."""
    from ..io import TEMP_MARK

    exact = re.compile(r"\." + _cache_re(checkpoint).pattern + re.escape(TEMP_MARK) + r"\.[a-z0-9_]{8}\.onnx")
    return [p for p in checkpoint.parent.glob(f".{glob.escape(checkpoint.name)}.L*.onnx{TEMP_MARK}.*")
            if exact.fullmatch(p.name) and p.is_file() and not p.is_symlink()]


def _cache_failure(exc: OSError, path: Path) -> str:
    """Why the ONNX cache ``path`` could not be written, naming the file or folder and the cause."""
    from ..io import is_disk_full

    if is_disk_full(exc):
        return f"{path}: cannot write: disk full (no space left on device)"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"the checkpoint's folder {path.parent} is not writable ({exc.strerror})"
    return f"{path}: {exc.strerror or exc}"


def write_cached_onnx(checkpoint: str | os.PathLike, key: str, model: RoadSegPlus, levels: int,
                      size: tuple[int, int], problems: list[str] | None = None) -> tuple[Path | None, bytes]:
    """Export and cache the model: (cache file, model bytes); the file is None where it cannot be written.

    A folder that cannot be written (read-only, full) gives a warning and an
    uncached model for this run; why (the file or folder and the cause) is
    also appended to ``problems``. Cached models of earlier contents of the
    checkpoint at the same levels and size are removed, and so are the
    temporary files of its cached models that a killed run left.
    """
    from ..io import atomic_path

    ck = Path(checkpoint)
    data = onnx_bytes(model, levels, size)
    path = cache_path(ck, key, levels, size, content_tag(key, data))
    for old in _stale_temps(ck):
        with contextlib.suppress(OSError):
            old.unlink()
    try:
        with atomic_path(path, suffix=".onnx") as tmp, open(tmp, "wb") as f:
            f.write(data)
    except OSError as exc:
        why = _cache_failure(exc, path)
        if problems is not None:
            problems.append(why)
        warnings.warn(f"cannot cache the ONNX model ({why}); exported for this run only", stacklevel=2)
        return None, data
    for old in _stale(ck, levels, size, path):
        try:
            old.unlink()
        except OSError:  # gone already (another process), or not ours to remove
            pass
    return path, data


# --------------------------------------------------------------------------- predictor


class Predictor:
    """A checkpoint's pruned network behind one engine: ``predictor(rgb, normals) -> prob`` (B x H x W).

    Attributes: ``engine`` ("torch", "onnxruntime" or "winograd"), ``levels``, ``size``
    ((W, H) the engine is prepared for, or None), ``model`` (the pruned
    PyTorch model, also used to check inputs), ``onnx_path`` (onnxruntime:
    the cache file, None when it could not be written; ``cache_problem`` then
    says why, naming the file and the cause), ``exported`` (True when this
    predictor exported the ONNX model rather than finding it).
    The onnxruntime session is made by :meth:`prepare`, which the first call
    runs when ``load_predictor(prepare=False)`` left it for later.
    """

    def __init__(self, model: RoadSegPlus, engine: str, size: tuple[int, int] | None, device: torch.device,
                 checkpoint: str | os.PathLike | None = None, checkpoint_bytes: bytes | None = None,
                 num_threads: int | None = None) -> None:
        self.model, self.engine, self.size, self.levels = model, engine, size, model.levels
        self.normals: NormalChoice | None = None  # the estimator the checkpoint was trained on
        self.onnx_path: Path | None = None
        self.cache_problem: str | None = None  # why onnx_path is None after an export
        self.exported = False
        # onnxruntime: what prepare() needs to find or export the ONNX model, None once it ran.
        self._source: tuple[str | os.PathLike, bytes, int | None] | None = None
        if engine == "onnxruntime":
            if checkpoint is None or checkpoint_bytes is None:
                raise ValueError("engine 'onnxruntime' needs the checkpoint's path and bytes")
            self._source = (checkpoint, checkpoint_bytes, num_threads)
        self.runner: TorchRunner | WinogradRunner | OnnxRuntimeRunner | None = None
        if engine == "torch":
            self.runner = TorchRunner(model, device)
        elif engine == "winograd":
            self.runner = WinogradRunner(model)

    def prepare(self) -> Predictor:
        """Find or export the ONNX model and open its session (onnxruntime; nothing for torch)."""
        if self.runner is not None:
            return self
        assert self._source is not None  # kept until the session exists
        checkpoint, data, num_threads = self._source
        export_size = self.size or (1248, 384)
        key = cache_key(data, self.levels, export_size)
        found = read_cached_onnx(checkpoint, key, self.levels, export_size)
        if found is not None:
            try:  # the verified bytes, not the file again: what was checked is what runs
                self.runner, self.onnx_path = OnnxRuntimeRunner(found[1], num_threads), found[0]
                self._source = None
                return self
            except Exception:  # a model this onnxruntime cannot open: export again
                pass
        problems: list[str] = []
        self.onnx_path, blob = write_cached_onnx(checkpoint, key, self.model, self.levels, export_size, problems)
        self.cache_problem = problems[0] if problems else None
        self.runner, self.exported, self._source = OnnxRuntimeRunner(blob, num_threads), True, None
        return self

    def __call__(self, rgb: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        self.model.check_inputs(rgb, normals)
        runner = self.prepare().runner
        assert runner is not None  # prepare() made it
        return runner(rgb, normals)

    predict = __call__

    def describe(self) -> str:
        """One line: the engine, and for onnxruntime the cached model."""
        if self.engine == "winograd":
            return "engine: winograd (PyTorch, 3 x 3 convolutions by NNPACK's Winograd kernels)"
        if self.engine == "torch":
            on = isinstance(self.runner, TorchRunner) and self.runner.channels_last
            return "engine: torch" + (" (channels_last)" if on else "")
        self.prepare()
        if self.onnx_path is None:
            return ("engine: onnxruntime (ONNX model exported for this run only: "
                    f"{self.cache_problem or 'it could not be cached'})")
        how = "exported to" if self.exported else "cached in"
        return f"engine: onnxruntime (ONNX model {how} {self.onnx_path})"


def load_predictor(checkpoint: str | os.PathLike, levels: int | None = None, device: str | torch.device = "cpu",
                   engine: str = "auto", size: tuple[int, int] | None = None,
                   num_threads: int | None = None, prepare: bool = True) -> Predictor:
    """The ``levels``-level network of ``checkpoint`` behind ``engine`` (see the module docstring).

    ``size = (W, H)`` is the input the ONNX model is exported at (default:
    the checkpoint's ``extra["input_size"]``, else 1248 x 384); the exported
    graph keeps height and width dynamic, so other multiples of 32 also run.
    ``num_threads``: onnxruntime's intra-op threads (default: torch's).
    ``prepare=False`` leaves the ONNX export and session to the first call.
    """
    from .checkpoint import load_checkpoint_bytes, model_from_checkpoint
    from .roadseg import check_size

    device = torch.device(device)
    engine = resolve_engine(engine, device, num_threads)
    data, ckpt = load_checkpoint_bytes(checkpoint)  # verified: hash, structure, layout
    full = int(ckpt["config"]["levels"])
    if levels is not None and (isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= full):
        raise ValueError(f"levels must be in 1..{full} for {checkpoint}, got {levels}")
    model = model_from_checkpoint(ckpt, levels=levels, where=checkpoint).eval()
    if size is not None:
        size = check_size(size, "size")
    else:
        ck_size = (ckpt.get("extra") or {}).get("input_size")
        size = check_size(ck_size, f"{checkpoint}: input_size") if ck_size is not None else None
    predictor = Predictor(model, engine, size, device, checkpoint, data, num_threads)
    from ..normals.choice import NormalChoice

    # The estimator the network was trained on (an older checkpoint: SNE+).
    predictor.normals = NormalChoice.from_record((ckpt.get("extra") or {}).get("normals"), str(checkpoint))
    return predictor.prepare() if prepare else predictor

