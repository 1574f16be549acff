"""The one rule for progress bars: shown when asked for (no ``--quiet``) and stderr is a terminal.

>>> list(progress_bar(range(3), desc="demo", enabled=False))
[0, 1, 2]
"""
from __future__ import annotations

from tqdm import tqdm


def progress_bar(iterable=None, *, desc: str, enabled: bool = True, **kwargs) -> tqdm:
    """A ``tqdm`` bar over ``iterable``: off when ``enabled`` is false, and off where stderr is not a
    terminal (logs, CI), which tqdm's ``disable=None`` decides."""
    return tqdm(iterable, desc=desc, disable=None if enabled else True, **kwargs)


__all__ = ["progress_bar"]
