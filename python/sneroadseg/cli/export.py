"""``sneroadseg export``: a (pruned) RoadSeg+ checkpoint to ONNX and/or TorchScript.

    sneroadseg export --checkpoint runs/best.pt --levels 3 --onnx roadseg3.onnx
    sneroadseg export --checkpoint runs/best.pt --levels 3 --torchscript roadseg3.pt --size 1248x384

The graph takes (rgb, normals) and returns the L-level road probability; the
example input size defaults to the checkpoint's training size (``extra.input_size``).
"""
from __future__ import annotations

import argparse
import contextlib

from . import CLIError
from ._args import add_size_option

DEFAULT_SIZE = (1248, 384)  # W x H, KITTI


def add_parser(subparsers, name: str, help_: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_, description=help_)
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by `sneroadseg train`")
    p.add_argument("--levels", type=int, default=None,
                   help="network level 1..5 to export (default: all levels of the checkpoint)")
    p.add_argument("--onnx", metavar="FILE", help="write an ONNX model here")
    p.add_argument("--torchscript", metavar="FILE", help="write a traced TorchScript module here")
    add_size_option(p, "example input size, multiples of 32 (default: the checkpoint's training size, else "
                    "1248x384)")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset, 11..20 (default 17)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime / reload comparison with PyTorch")
    return p


def run(args: argparse.Namespace) -> int:
    if not args.onnx and not args.torchscript:
        raise CLIError("nothing to do: give --onnx FILE and/or --torchscript FILE")
    from ._paths import check_distinct, check_output

    for flag, out in (("--onnx", args.onnx), ("--torchscript", args.torchscript)):
        if out:
            check_output(out, flag, inputs=[("--checkpoint", args.checkpoint)])
    check_distinct([("--onnx", args.onnx), ("--torchscript", args.torchscript)])
    from ..model.export import check_opset

    if args.onnx:
        try:
            check_opset(args.opset)
        except ValueError as exc:
            raise CLIError(f"--opset: {exc}") from None
        try:  # before any work: the exporter needs it
            import onnx  # noqa: F401
        except ImportError:
            raise CLIError(f"--onnx {args.onnx}: the ONNX exporter needs the 'onnx' package "
                           "(pip install 'sneroadseg[export]'); nothing was written") from None
    from ..model.checkpoint import load_checkpoint, model_from_checkpoint
    from ..model.export import export_onnx, export_torchscript
    from ..model.roadseg import check_input_shape

    ckpt = load_checkpoint(args.checkpoint)
    available = ckpt["config"]["levels"]
    levels = available if args.levels is None else args.levels
    if not 1 <= levels <= available:
        raise CLIError(f"{args.checkpoint}: --levels must be in 1..{available} for this checkpoint, got {levels}")
    from ..model.roadseg import check_size

    raw = args.size or ckpt["extra"].get("input_size", DEFAULT_SIZE)
    where = "--size" if args.size else f"{args.checkpoint}: input_size"
    if not (isinstance(raw, (list, tuple)) and len(raw) == 2 and all(type(v) is int for v in raw)):
        raise CLIError(f"{where} must be two whole numbers (W, H), got {raw!r}")
    w, h = raw
    check_input_shape(size=(w, h))
    check_size((w, h), where)  # the pixel limit, before the example input is allocated
    model = model_from_checkpoint(ckpt, levels=levels, where=args.checkpoint)
    check = not args.no_check
    if args.onnx:
        with _memory("--onnx", args.onnx):
            err = export_onnx(model, args.onnx, levels, size=(w, h), opset=args.opset, check=check)
        note = "not checked" if err is None else f"max |onnxruntime - PyTorch| = {err:.2g}"
        print(f"wrote {args.onnx}: {model.backbone} RoadSeg+ level {levels}, {w}x{h} example, {note}")
    if args.torchscript:
        with _memory("--torchscript", args.torchscript):
            err = export_torchscript(model, args.torchscript, levels, size=(w, h), check=check)
        note = "not checked" if err is None else f"max |reloaded - PyTorch| = {err:.2g}"
        print(f"wrote {args.torchscript}: {model.backbone} RoadSeg+ level {levels}, {w}x{h} example, {note}")
    return 0


@contextlib.contextmanager
def _memory(flag: str, path: str):
    """Out of memory while exporting ``path``: a CLIError naming the file, the cause and the fix."""
    try:
        yield
    except MemoryError as exc:
        why = str(exc) or "the export ran out of memory"
        raise CLIError(f"{flag} {path}: {why}; nothing was written (try a smaller --size)") from None
