"""Which torch device training and prediction run on."""
from __future__ import annotations

import torch


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (a GPU when there is one) as a torch device.

    Plain ``cuda`` means this process's GPU under torchrun (``local_rank``).
    ``ValueError`` for any other name and for a GPU that is not there.

    >>> resolve_device("cpu")
    device(type='cpu')
    """
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be cpu, cuda, cuda:N or auto, got {name!r}")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("device cuda requested but no CUDA GPU is available")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {name}: there are only {torch.cuda.device_count()} CUDA GPUs")
        if dev.index is None:
            dev = torch.device("cuda", local_rank)
    return dev


__all__ = ["resolve_device"]
