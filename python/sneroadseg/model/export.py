"""Export a (pruned) RoadSeg+ to ONNX or TorchScript, and check it against PyTorch.

The exported graph takes ``(rgb, normals)`` -- B x 3 x H x W in [0, 1] and
B x C x H x W in [-1, 1] -- and returns ``prob``, the B x H x W road
probability of the L-level network: the pruned model is exported, so the
file holds nothing beyond level L. Input normalisation is inside the graph.

ONNX uses the TorchScript-based exporter (``dynamo=False``): in torch 2.13 it
is still shipped, needs no onnxscript, handles bilinear x2 upsampling with a
dynamic batch/height/width, and takes about a second for ResNet-18. The
dynamo exporter also works but is an order of magnitude slower and more
fragile across torch versions; see docs/decisions.md.
"""
from __future__ import annotations

import io
import os
import warnings

import numpy as np
import torch
from torch import nn

from ..io import atomic_path, stale_temps_of
from .roadseg import RoadSegPlus, check_input_shape, check_levels
from .subpixel import subpixel_heads, subpixel_probability

ONNX_OPSET = 17
#: The opsets :func:`export_onnx` accepts (those the TorchScript exporter writes this network in).
ONNX_OPSETS = range(11, 21)
#: Largest max |reloaded TorchScript - PyTorch| the export accepts (BatchNorm folding changes the rounding).
TORCHSCRIPT_TOL = 1e-4


class ProbabilityModel(nn.Module):
    """Wraps a RoadSegPlus as ``(rgb, normals) -> probability`` for export (no input checks).

    With ``fold`` (the default) BatchNorm is folded into the convolutions
    (:mod:`sneroadseg.model.fuse`), which the exported TorchScript then runs
    faster; the ONNX exporter would fold it anyway. With ``subpixel`` (the
    default) the heads run in the sub-pixel form of
    :mod:`sneroadseg.model.subpixel`: the same probabilities without
    upsampling 64-channel maps to the full input size.
    """

    def __init__(self, model: RoadSegPlus, levels: int | None = None, fold: bool = True,
                 subpixel: bool = True) -> None:
        super().__init__()
        levels = model.levels if levels is None else check_levels(levels, model.levels)
        # Always a copy (prune also copies at full depth): exporting must not
        # flip the caller's model between train and eval mode.
        net = model.prune(levels).eval()
        self.net = net.fold_batchnorm() if fold else net
        self.levels = levels
        self.heads = subpixel_heads(list(net.heads)[:levels]) if subpixel else None
        self.eval()

    def forward(self, rgb: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        if torch.jit.is_tracing():  # the exported graph: sizes are dynamic, so it checks them itself
            rgb, normals = _size_guard(rgb, normals)
        if self.heads is None:
            return self.net._probability(rgb, normals, self.levels)
        top = self.net.decoder(self.net._encode(rgb, normals, self.levels), self.levels)
        return subpixel_probability(self.heads, top)


def _size_guard(rgb: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rgb, normals)`` unchanged, through reshapes that fail unless H and W are multiples of 32.

    Traced into exported graphs (ONNX, TorchScript), whose height and width
    are dynamic: fed 64 x 127 the network would return a 64 x 128 map; with
    this, onnxruntime or TorchScript raise an error instead. Two reshapes
    (views: no copy) per input.
    """
    b, c, h, w = rgb.shape
    rgb = rgb.reshape(b, c, h // 32, 32, w // 32, 32).reshape(b, c, h, w)
    cn = normals.shape[1]
    normals = normals.reshape(b, cn, h // 32, 32, w // 32, 32).reshape(b, cn, h, w)
    return rgb, normals


def _example_inputs(model: RoadSegPlus, size: tuple[int, int], seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Random but reproducible (rgb, normals) at ``size = (W, H)``."""
    w, h = check_input_shape(size=size)
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(1, 3, h, w, generator=g)
    normals = torch.rand(1, model.normal_channels, h, w, generator=g) * 2 - 1
    return rgb, normals


def _suffix(path: str | os.PathLike) -> str:
    return os.path.splitext(os.fspath(path))[1]


def _remove_stale_temps(path: str | os.PathLike) -> None:
    """Remove the temporary files a killed export of ``path`` left (their exact names only)."""
    for old in stale_temps_of(path, _suffix(path)):
        old.unlink(missing_ok=True)


def check_opset(opset) -> int:
    """``opset`` as an int in :data:`ONNX_OPSETS`, else a one-line ValueError."""
    if isinstance(opset, bool) or not isinstance(opset, int) or opset not in ONNX_OPSETS:
        raise ValueError(f"opset must be a whole number in {ONNX_OPSETS.start}..{ONNX_OPSETS.stop - 1} "
                         f"(the ONNX opsets this exporter writes for RoadSeg+), got {opset!r}")
    return opset


def is_out_of_memory(exc: BaseException) -> bool:
    """True for MemoryError and for the allocation failures torch and onnxruntime raise as other types."""
    if isinstance(exc, MemoryError):
        return True
    text = str(exc)
    return any(s in text for s in ("not enough memory", "can't allocate memory", "Failed to allocate memory",
                                   "bad_alloc", "out of memory", "Cannot allocate memory"))


def out_of_memory(exc: BaseException, what: str) -> MemoryError:
    """A MemoryError saying that ``what`` ran out of memory, with the allocator's first line."""
    first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
    return MemoryError(f"{what} ran out of memory ({first})")


def onnx_model_bytes(model: RoadSegPlus, levels: int | None = None, *, size: tuple[int, int] = (1248, 384),
                     opset: int = ONNX_OPSET, check: bool = True,
                     where: str | None = None) -> tuple[bytes, float | None]:
    """``(the ONNX model, max |onnxruntime - PyTorch| or None)``: :func:`export_onnx` in memory.

    Nothing is written to disk (no temporary folder, no ``$TMPDIR``). Running
    out of memory is a ``MemoryError`` naming the export and the size;
    ``where`` names the model in the check's messages.
    """
    opset = check_opset(opset)
    w, h = check_input_shape(size=size)
    wrapper = ProbabilityModel(model, levels)
    what = f"the ONNX export at {w}x{h}"
    try:
        rgb, normals = _example_inputs(model, (w, h))
        buf = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
            torch.onnx.export(
                # A BytesIO: the TorchScript exporter writes file objects (torch's own verification
                # exports to one), although the signature only names paths.
                wrapper, (rgb, normals), buf, dynamo=False, opset_version=opset,  # type: ignore[arg-type]
                input_names=["rgb", "normals"], output_names=["prob"],
                dynamic_axes={"rgb": {0: "batch", 2: "height", 3: "width"},
                              "normals": {0: "batch", 2: "height", 3: "width"},
                              "prob": {0: "batch", 1: "height", 2: "width"}})
        data = buf.getvalue()
        del buf
        if not check:
            return data, None
        reference = ProbabilityModel(model, levels, fold=False, subpixel=False)
        return data, check_onnx(reference, data, rgb, normals, where=where)
    except Exception as exc:
        if is_out_of_memory(exc):
            raise out_of_memory(exc, what) from None
        raise


def export_onnx(model: RoadSegPlus, path: str | os.PathLike, levels: int | None = None,
                *, size: tuple[int, int] = (1248, 384), opset: int = ONNX_OPSET, check: bool = True) -> float | None:
    """Write the ``levels``-level network to ONNX at ``path`` (atomically).

    ``size = (W, H)`` is the example input; batch, height and width stay
    dynamic in the graph (any multiple of 32). With ``check`` and
    onnxruntime installed, the model is run on the example input and the
    maximum absolute difference to PyTorch is returned (None otherwise);
    above 1e-4 raises RuntimeError (and nothing is written). ``opset``
    outside :data:`ONNX_OPSETS` is a ValueError, running out of memory a
    MemoryError saying so.

    Example:
        >>> import tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "m.onnx")
        >>> err = export_onnx(RoadSegPlus("resnet18", levels=1), f, size=(64, 64))
        >>> err is None or err <= 1e-4
        True
    """
    data, err = onnx_model_bytes(model, levels, size=size, opset=opset, check=check, where=os.fspath(path))
    _remove_stale_temps(path)
    with atomic_path(path, suffix=_suffix(path)) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return err


def check_onnx(reference: nn.Module, model: str | bytes, rgb: torch.Tensor, normals: torch.Tensor,
               tol: float = 1e-4, where: str | None = None) -> float | None:
    """Max |onnxruntime - PyTorch reference| on one input, or None without onnxruntime.

    ``model`` is an ONNX file or its bytes; ``where`` names it in messages.
    """
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    where = where or (model if isinstance(model, str) else "the ONNX model")
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    (got,) = sess.run(["prob"], {"rgb": rgb.numpy(), "normals": normals.numpy()})
    with torch.no_grad():
        want = reference.eval()(rgb, normals).numpy()
    if got.shape != want.shape:
        raise RuntimeError(f"{where}: ONNX output shape {got.shape} differs from PyTorch {want.shape}")
    err = float(np.max(np.abs(got - want)))
    if not err <= tol:  # NaN-safe: a NaN difference fails the check
        raise RuntimeError(f"{where}: ONNX output differs from PyTorch by {err:.3g} > {tol}")
    return err


def export_torchscript(model: RoadSegPlus, path: str | os.PathLike, levels: int | None = None,
                       *, size: tuple[int, int] = (1248, 384), check: bool = True) -> float | None:
    """Write the ``levels``-level network as a traced TorchScript module (atomically).

    Tracing records the fixed level structure (the loops over levels unroll);
    the sizes stay symbolic, so other multiples of 32 work. BatchNorm is
    folded into the convolutions first. With ``check``, returns the maximum
    absolute difference to the eager, unfolded PyTorch model on the example.

    Example:
        >>> import tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "m.pt")
        >>> export_torchscript(RoadSegPlus("resnet18", levels=1), f, size=(64, 64)) <= 1e-4
        True
    """
    wrapper = ProbabilityModel(model, levels)
    rgb, normals = _example_inputs(model, size)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # torch.jit deprecation notices
            traced = torch.jit.trace(wrapper, (rgb, normals), check_trace=False)
            # Serialised in memory, written by Python: torch's own file writer
            # aborts the interpreter when the disk fills up (an error in a destructor).
            buf = io.BytesIO()
            torch.jit.save(traced, buf)
    except Exception as exc:
        if is_out_of_memory(exc):
            raise out_of_memory(exc, f"the TorchScript export at {size[0]}x{size[1]}") from None
        raise
    _remove_stale_temps(path)
    with atomic_path(path, suffix=_suffix(path)) as tmp, open(tmp, "wb") as fh:
        fh.write(buf.getbuffer())
    del buf
    if not check:
        return None
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loaded = torch.jit.load(os.fspath(path))
        reference = ProbabilityModel(model, levels, fold=False, subpixel=False)
        err = float((loaded(rgb, normals) - reference(rgb, normals)).abs().max())
    if not err <= TORCHSCRIPT_TOL:  # NaN-safe
        raise RuntimeError(f"{path}: the reloaded TorchScript differs from PyTorch by {err:.3g} > {TORCHSCRIPT_TOL}")
    return err
