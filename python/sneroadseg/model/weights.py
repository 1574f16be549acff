"""Reading weight files safely and comparing state dicts.

Both the encoders (pretrained weights) and the checkpoints need these; they
live here, below both, so that neither imports the other.

Every file is read by :func:`safe_load`: ``torch.load(weights_only=True)``
(no code runs), then :func:`check_structure` bounds what later walks of the
loaded object cost, whatever the file holds.
"""
from __future__ import annotations

import io
import os
from collections.abc import Mapping

import torch

#: Most containers and leaves a walk of a loaded file may visit (counting shared
#: ones once per reference, as a recursive walk would): a RoadSeg+ checkpoint with
#: its optimizer state has a few thousand.
MAX_NODES = 1_000_000
#: Deepest nesting of containers a loaded file may have (a checkpoint has 5).
MAX_DEPTH = 64
#: Bytes a walk may read (tensor data and strings, once per reference) beyond
#: twice the file's size.
SLACK_BYTES = 64 << 20


def safe_load(path: str | os.PathLike, what: str = "checkpoint", map_location="cpu", *,
              data: bytes | None = None):
    """``torch.load(weights_only=True)`` of ``path`` (or of ``data``, its bytes); errors are one-line ``ValueError``.

    The message says what is wrong with the file (empty, truncated, not a
    PyTorch file, pickled objects, a structure no walk can afford, a tensor
    bigger than its storage) and never advises the unsafe full load. The
    loaded object passed :func:`check_structure`.
    """
    path = os.fspath(path)
    if data is None:
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such {what} file")
        size = os.path.getsize(path)
    else:
        size = len(data)
    if size == 0:
        raise ValueError(f"{path}: empty file, not a {what}")
    try:
        source = path if data is None else io.BytesIO(data)
        obj = torch.load(source, map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt file, truncated file, pickled code, ...
        raise ValueError(f"{path}: not a loadable {what}: {_load_failure(exc)}") from None
    check_structure(obj, f"{path}: {what}", size)
    return obj


def _load_failure(exc: Exception) -> str:
    """Why torch.load failed, in words; never torch's advice to load with ``weights_only=False``."""
    import pickle
    import zipfile

    text = str(exc)
    if "weights_only" in text or "Unsupported global" in text or "GLOBAL" in text:
        return ("it holds Python objects other than tensors, numbers, strings, lists and dicts "
                "(a pickled model, not a sneroadseg checkpoint); it is not loaded, as that could run code")
    if isinstance(exc, (EOFError, zipfile.BadZipFile)) or "central directory" in text or "truncat" in text:
        return "the file is truncated or corrupt"
    if isinstance(exc, pickle.UnpicklingError) or "invalid load key" in text:
        return "not a PyTorch file (unreadable data)"
    first = text.splitlines()[0][:160] if text else ""
    return f"the file is corrupt ({type(exc).__name__}{': ' + first if first else ''})"


def _check_tensor(t: torch.Tensor, where: str) -> int:
    """The bytes of ``t``'s elements; ValueError unless they lie within its own storage.

    A tensor whose shape and strides address more elements than its storage
    holds (stride 0, overlapping strides, a huge shape on a small storage)
    would turn into that many bytes the first time it is copied; a loaded
    file is refused before that happens.
    """
    if t.layout != torch.strided or t.is_quantized or t.device.type == "meta":
        raise ValueError(f"{where}: holds a {t.layout} {t.dtype} tensor on {t.device}; only dense tensors are read")
    shape, strides = tuple(t.shape), t.stride()
    itemsize = t.element_size()
    storage = t.untyped_storage().nbytes()
    if any(s < 0 for s in shape) or any(s < 0 for s in strides) or t.storage_offset() < 0:
        raise ValueError(f"{where}: a tensor has a negative size or stride ({shape}, strides {strides})")
    numel = 1
    for s in shape:
        numel *= s
    if numel == 0:
        return 0
    last = t.storage_offset() + sum((n - 1) * s for n, s in zip(shape, strides))
    if numel * itemsize > storage or (last + 1) * itemsize > storage:
        raise ValueError(f"{where}: a tensor of shape {shape} and strides {strides} addresses "
                         f"{numel * itemsize} bytes but its storage in the file holds {storage} "
                         "(a crafted or corrupt file)")
    return numel * itemsize


def check_structure(obj, where: str, file_size: int) -> None:
    """``ValueError`` unless walking ``obj`` (as :func:`_feed`-like recursive walks do) is cheap.

    Containers shared by reference (which the unpickler allows: 40 levels
    of ``[x, x]`` make 2**40 visits in a few hundred bytes) are counted once
    per reference, but each is examined once (memoised by ``id``), so this
    check costs time linear in the file. Refused: cycles, nesting deeper
    than :data:`MAX_DEPTH`, more than :data:`MAX_NODES` visits, more than
    ``2 * file_size + SLACK_BYTES`` bytes of tensor data and strings read,
    and tensors that address more bytes than their storage holds.
    """
    memo: dict[int, tuple[int, int, int]] = {}  # id -> (visits, bytes, depth) of a walk below it
    on_path: set[int] = set()
    budget = 2 * file_size + SLACK_BYTES
    keep = []  # objects whose ids are in memo stay alive for the walk (ids are not reused)

    def children(v):
        if isinstance(v, Mapping):
            return [c for kv in v.items() for c in kv]
        if isinstance(v, (list, tuple, set, frozenset)):
            return list(v)
        return None

    def leaf(v) -> tuple[int, int, int]:
        if isinstance(v, torch.Tensor):
            return 1, _check_tensor(v, where), 0
        if isinstance(v, (str, bytes, bytearray)):
            return 1, len(v), 0
        if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 4096:
            raise ValueError(f"{where}: holds an integer of {v.bit_length()} bits (a crafted file)")
        return 1, 0, 0

    stack: list[tuple[object, list | None, int]] = [(obj, None, 0)]
    while stack:
        v, kids, i = stack.pop()
        vid = id(v)
        if kids is None:
            if vid in memo:
                continue
            kids = children(v)
            if kids is None:
                memo[vid] = leaf(v)
                keep.append(v)
                continue
            if vid in on_path:
                raise ValueError(f"{where}: holds a container that contains itself (a crafted file)")
            on_path.add(vid)
            if len(on_path) > MAX_DEPTH:
                raise ValueError(f"{where}: nested more than {MAX_DEPTH} levels deep (a crafted file)")
        if i < len(kids):
            stack.append((v, kids, i + 1))
            c = kids[i]
            if id(c) in on_path:
                raise ValueError(f"{where}: holds a container that contains itself (a crafted file)")
            if id(c) not in memo:
                stack.append((c, None, 0))
            continue
        visits, nbytes, depth = 1, 0, 0
        for c in kids:
            cv, cb, cd = memo[id(c)]
            visits, nbytes, depth = visits + cv, nbytes + cb, max(depth, cd + 1)
        on_path.discard(vid)
        memo[vid] = (visits, nbytes, depth)
        keep.append(v)
        if visits > MAX_NODES:
            raise ValueError(f"{where}: a walk of its contents would visit {visits} entries (more than "
                             f"{MAX_NODES}: containers shared many times over, a crafted file)")
        if nbytes > budget:
            raise ValueError(f"{where}: a walk of its contents would read {nbytes} bytes from a file of "
                             f"{file_size} (data shared many times over, a crafted file)")


def describe_mismatch(expected: Mapping[str, torch.Tensor], got: Mapping[str, torch.Tensor],
                      limit: int = 5, *, dtypes: bool = False) -> str:
    """'' when ``got`` fits ``expected`` key for key and shape for shape (and dtype, with ``dtypes``), else what differs."""
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    shapes = [f"{k}: expected {tuple(expected[k].shape)}, got {tuple(got[k].shape)}"
              for k in expected if k in got and tuple(expected[k].shape) != tuple(got[k].shape)]
    types = [f"{k}: expected {expected[k].dtype}, got {got[k].dtype}"
             for k in expected if dtypes and k in got and expected[k].dtype != got[k].dtype]
    parts = []
    for label, items in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches", shapes),
                         ("dtype mismatches", types)):
        if items:
            more = f" (+{len(items) - limit} more)" if len(items) > limit else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:limit])}{more}")
    return "; ".join(parts)
