"""Reading weight files safely and comparing state dicts.

Both the encoders (pretrained weights) and the checkpoints need these; they
live here, below both, so that neither imports the other.
"""
from __future__ import annotations

import os
from collections.abc import Mapping

import torch


def safe_load(path: str | os.PathLike, what: str = "checkpoint", map_location="cpu"):
    """``torch.load(path, weights_only=True)``; a file it cannot read is a one-line ``ValueError``.

    The message says what is wrong with the file (empty, truncated, not a
    PyTorch file, pickled objects) and never advises the unsafe full load.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such {what} file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{path}: empty file, not a {what}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt file, truncated file, pickled code, ...
        raise ValueError(f"{path}: not a loadable {what}: {_load_failure(exc)}") from None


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


def describe_mismatch(expected: Mapping[str, torch.Tensor], got: Mapping[str, torch.Tensor],
                      limit: int = 5) -> str:
    """'' when ``got`` fits ``expected`` key for key and shape for shape, else what differs."""
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    shapes = [f"{k}: expected {tuple(expected[k].shape)}, got {tuple(got[k].shape)}"
              for k in expected if k in got and tuple(expected[k].shape) != tuple(got[k].shape)]
    parts = []
    for label, items in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches", shapes)):
        if items:
            more = f" (+{len(items) - limit} more)" if len(items) > limit else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:limit])}{more}")
    return "; ".join(parts)
