"""RoadSeg+ checkpoints: plain dicts of tensors and numbers, written atomically.

A checkpoint is ``{"format", "version", "config", "state_dict", "extra",
["optimizer", "scheduler", "epoch"]}``. It holds no pickled classes, so it
loads with ``torch.load(weights_only=True)``: opening a checkpoint never runs
code from it.

Example:
    >>> import os, tempfile
    >>> from sneroadseg.model import RoadSegPlus
    >>> path = os.path.join(tempfile.mkdtemp(), "ck.pt")
    >>> save_checkpoint(path, RoadSegPlus("resnet18", levels=2), extra={"size": [64, 64]})
    >>> model_from_checkpoint(path).config["levels"]
    2
"""
from __future__ import annotations

import os
from collections.abc import Mapping

import torch
from torch import nn

from ..io import atomic_path
from .roadseg import RoadSegPlus, check_levels
from .weights import describe_mismatch, safe_load

FORMAT = "sneroadseg.roadseg_plus"
VERSION = 1
_CONFIG_KEYS = ("backbone", "levels", "normal_channels", "normalize")
# Keys added later, with the value a checkpoint without them means.
_OPTIONAL_CONFIG = {"missing_normals": "zeros"}


def _config_of(ckpt: dict) -> dict:
    """The RoadSegPlus arguments a (layout-checked) checkpoint describes."""
    config = {k: ckpt["config"][k] for k in _CONFIG_KEYS}
    config.update({k: ckpt["config"].get(k, default) for k, default in _OPTIONAL_CONFIG.items()})
    return config


def _unwrap(model: nn.Module) -> nn.Module:
    # DistributedDataParallel / DataParallel keep the real model in `.module`.
    return getattr(model, "module", model)


def _check_plain(value, where: str) -> None:
    """Only what ``weights_only=True`` can load back: tensors, numbers, strings, containers.

    Exact types: a NumPy scalar (``np.float64`` is a float subclass) would be
    pickled as a NumPy object that the safe loader refuses.
    """
    if value is None or type(value) in (bool, int, float, str) or isinstance(value, torch.Tensor):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if type(k) not in (str, int):
                raise ValueError(f"{where} has a key of type {type(k).__name__}; use str or int keys")
            _check_plain(v, f"{where}[{k!r}]")
        return
    raise ValueError(f"{where} is a {type(value).__name__}; checkpoints hold only tensors, "
                     "numbers, strings, lists and dicts (so they load with weights_only=True)")


def save_checkpoint(path: str | os.PathLike, model: nn.Module, *, extra: dict | None = None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    epoch: int | None = None) -> None:
    """Write ``model`` (and optional training state) to ``path`` atomically.

    The file appears complete or not at all: it is written to a temporary
    file in the same folder and moved over ``path`` with ``os.replace``, so a
    run killed mid-write keeps the previous checkpoint. ``extra`` is free
    training-side metadata (input size, best MaxF, seed, ...) made of
    tensors, numbers, strings, lists and dicts only.
    """
    model = _unwrap(model)
    if not isinstance(model, RoadSegPlus):
        raise ValueError(f"model must be a RoadSegPlus, got {type(model).__name__}")
    if model.folded:
        raise ValueError("model has BatchNorm folded in (inference only); save the unfolded model")
    extra = {} if extra is None else extra
    if not isinstance(extra, Mapping):
        raise ValueError(f"extra must be a dict, got {type(extra).__name__}")
    _check_plain(extra, "extra")
    ckpt = {"format": FORMAT, "version": VERSION, "config": model.config,
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "extra": dict(extra)}
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        ckpt["scheduler"] = scheduler.state_dict()
        _check_plain(ckpt["scheduler"], "scheduler.state_dict()")
    if epoch is not None:
        ckpt["epoch"] = int(epoch)
    ckpt[HASH_KEY] = content_hash(ckpt)
    with atomic_path(path, suffix=".pt") as tmp, open(tmp, "wb") as raw:
        f = _WriteErrors(raw)
        try:
            torch.save(ckpt, f)  # type: ignore[arg-type]  # a file-like object, as torch.save accepts
        except RuntimeError:
            if f.error is not None:  # torch wraps the file's OSError (e.g. a full disk) in a RuntimeError
                raise f.error from None
            raise
        raw.flush()
        os.fsync(raw.fileno())  # on disk before the rename makes it the checkpoint


class _WriteErrors:
    """A binary file that remembers the OSError its write raised (torch.save hides it)."""

    def __init__(self, fh) -> None:
        self._fh = fh
        self.error: OSError | None = None

    def write(self, data) -> int:
        try:
            return self._fh.write(data)
        except OSError as exc:
            self.error = exc
            raise

    def flush(self) -> None:
        self._fh.flush()


#: Key of the content hash (hex SHA-256 over every value but itself, see :func:`content_hash`).
HASH_KEY = "content_sha256"


def _feed(h, value) -> None:
    """Hash ``value`` with its type and structure, tensors by dtype, shape and bytes."""
    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(value, Mapping):
        h.update(f"D{len(value)}".encode())
        for k in sorted(value, key=lambda k: (type(k).__name__, str(k))):
            _feed(h, k)
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        h.update(f"L{len(value)}".encode())
        for v in value:
            _feed(h, v)
    else:
        h.update(f"{type(value).__name__}:{value!r};".encode())


def content_hash(ckpt: Mapping) -> str:
    """Hex SHA-256 of a checkpoint dict (all entries except :data:`HASH_KEY`).

    :func:`load_checkpoint` recomputes it, so a flipped byte in the tensor
    data (which still unpickles) is an error rather than a silently different model.
    """
    import hashlib

    h = hashlib.sha256()
    _feed(h, {k: v for k, v in ckpt.items() if k != HASH_KEY})
    return h.hexdigest()


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint with ``torch.load(weights_only=True)``, verify its hash and check its layout.

    Returns the dict with ``config``, ``state_dict``, ``extra`` and, when
    saved, ``optimizer``, ``scheduler``, ``epoch``. Every reader of a
    checkpoint file comes here (or to :func:`load_checkpoint_bytes`): the
    structure is bounded (:func:`~sneroadseg.model.weights.check_structure`),
    the stored :data:`HASH_KEY` must match and the layout must be RoadSeg+'s,
    else a one-line ``ValueError`` naming the file.
    """
    path = _existing(path)
    return _verified(path, safe_load(path, "checkpoint", map_location))


def load_checkpoint_bytes(path: str | os.PathLike) -> tuple[bytes, dict]:
    """``(the file's bytes, the verified checkpoint they hold)``, read once (as :func:`load_checkpoint`).

    For a cache keyed by the file's contents: the key is of the very bytes
    that were loaded and verified.
    """
    path = _existing(path)
    with open(path, "rb") as f:
        data = f.read()
    return data, _verified(path, safe_load(path, "checkpoint", "cpu", data=data))


def _existing(path: str | os.PathLike) -> str:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    return path


def _verified(path: str, ckpt) -> dict:
    """``ckpt`` once its stored hash (when it has one) matches and its layout is a checkpoint's."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{path}: not a sneroadseg RoadSeg+ checkpoint")
    stored = ckpt.get(HASH_KEY)
    if stored is not None and stored != content_hash(ckpt):  # files of older versions have no hash
        raise ValueError(f"{path}: the checkpoint's contents do not match its stored hash (the file "
                         "is corrupt: a changed byte); use another copy")
    _check_layout(ckpt, path)
    return ckpt


#: The type each config entry must have (exact: a bool is not a level count).
_CONFIG_TYPES = {"backbone": str, "levels": int, "normal_channels": int, "normalize": str, "missing_normals": str}


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_layout(ckpt, where: str) -> None:
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{where}: not a sneroadseg RoadSeg+ checkpoint")
    if ckpt.get("version") != VERSION:
        raise ValueError(f"{where}: checkpoint version {ckpt.get('version')!r}, this library reads {VERSION}")
    config = ckpt.get("config")
    if not isinstance(config, dict) or any(k not in config for k in _CONFIG_KEYS):
        raise ValueError(f"{where}: checkpoint config must have keys {_CONFIG_KEYS}, got {_short(config)}")
    for key, kind in _CONFIG_TYPES.items():
        if key in config and type(config[key]) is not kind:
            raise ValueError(f"{where}: checkpoint config {key!r} must be a {kind.__name__}, "
                             f"got {type(config[key]).__name__} {_short(config[key])}")
    state = ckpt.get("state_dict")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{where}: checkpoint has no state_dict of tensors")
    other = sorted({str(v.dtype) for v in state.values() if v.dtype not in (torch.float32, torch.int64)})
    if other:
        raise ValueError(f"{where}: weights are {', '.join(other)}; RoadSeg+ checkpoints hold float32 weights "
                         "(and int64 counters)")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise ValueError(f"{where}: {len(bad)} weight tensors hold NaN or infinite values (e.g. {bad[0]}); "
                         "the training that wrote it diverged")
    if not isinstance(ckpt.setdefault("extra", {}), dict):
        raise ValueError(f"{where}: checkpoint extra must be a dict")


def model_from_checkpoint(path_or_ckpt: str | os.PathLike | dict, levels: int | None = None, *,
                          backbone: str | None = None, map_location: str | torch.device = "cpu",
                          where: str | os.PathLike | None = None) -> RoadSegPlus:
    """Build the RoadSegPlus a checkpoint describes, load its weights (strict), optionally prune.

    Args:
        path_or_ckpt: a checkpoint file or the dict :func:`load_checkpoint` returned.
        levels: prune to this many levels (<= the checkpoint's), default: all.
        backbone: when given, the checkpoint must be of this backbone.
        where: the file a dict came from, for messages.

    Raises ValueError saying what differs when the weights do not fit the
    configuration (or ``backbone``): backbone, missing/unexpected keys, shapes.
    The model is returned in eval mode.
    """
    if isinstance(path_or_ckpt, dict):
        ckpt, where = path_or_ckpt, ("checkpoint" if where is None else os.fspath(where))
        _check_layout(ckpt, where)
    else:
        ckpt, where = load_checkpoint(path_or_ckpt, map_location), os.fspath(path_or_ckpt)
    config = _config_of(ckpt)
    if backbone is not None and config["backbone"] != backbone:
        raise ValueError(f"{where}: checkpoint backbone is {config['backbone']!r}, expected {backbone!r}")
    try:
        with torch.device("meta"):  # shapes only: what the weights must look like
            expected = RoadSegPlus(**config).state_dict()
    except ValueError as exc:
        raise ValueError(f"{where}: bad checkpoint config: {exc}") from None
    problem = describe_mismatch(expected, ckpt["state_dict"], dtypes=True)
    if problem:
        raise ValueError(f"{where}: weights do not fit a {config['backbone']} RoadSeg+ with "
                         f"{config['levels']} levels and {config['normal_channels']} normal channels: {problem}")
    state = ckpt["state_dict"]
    if isinstance(path_or_ckpt, dict):
        # The model takes ownership of the tensors it is given; copy the caller's
        # so two models built from one dict never share (and co-train) weights.
        state = {k: v.clone() for k, v in state.items()}
    model = RoadSegPlus.from_state_dict(config, state)
    if levels is not None:
        check_levels(levels, config["levels"])
        if levels != config["levels"]:
            model = model.prune(levels)
    return model.eval()


def load_weights(model: nn.Module, path_or_ckpt: str | os.PathLike | dict) -> dict:
    """Load a checkpoint's weights into an existing model (e.g. for ``--resume``); returns the checkpoint.

    Raises ValueError saying what differs if the architectures do not match.
    """
    ckpt = path_or_ckpt if isinstance(path_or_ckpt, dict) else load_checkpoint(path_or_ckpt)
    _check_layout(ckpt, "checkpoint")
    target = _unwrap(model)
    if isinstance(target, RoadSegPlus) and target.config != _config_of(ckpt):
        theirs = _config_of(ckpt)
        diff = {k: (theirs[k], target.config[k]) for k in theirs if theirs[k] != target.config[k]}
        raise ValueError("checkpoint config differs from the model: " +
                         ", ".join(f"{k}: checkpoint {a!r} vs model {b!r}" for k, (a, b) in diff.items()))
    problem = describe_mismatch(target.state_dict(), ckpt["state_dict"], dtypes=True)
    if problem:
        raise ValueError(f"checkpoint weights do not fit the model: {problem}")
    target.load_state_dict(ckpt["state_dict"], strict=True)
    return ckpt
