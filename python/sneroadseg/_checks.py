"""Checks of options that raise a ``ValueError`` naming the option.

Integer options are checked before they reach the C++ bindings: pybind11
turns an integer that does not fit the C++ type into a TypeError that
prints every argument (whole arrays). Chances and other numbers in [0, 1]
are checked where a config is built, before any data is read.
"""
from __future__ import annotations

import numbers

#: Most threads any kernel accepts (far above any machine's core count).
MAX_THREADS = 1024


def check_int(value, name: str, lo: int, hi: int) -> int:
    """``value`` as an int in ``[lo, hi]``, else ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be between {lo} and {hi}, got {value}")
    return int(value)


def check_threads(value, name: str = "num_threads") -> int:
    """A thread count: ``None`` or 0 = the default, else 1..:data:`MAX_THREADS`."""
    if value is None:
        return 0
    return check_int(value, name, 0, MAX_THREADS)


#: Largest seed any command or config accepts: 2**32 - 1. The seeds are
#: combined with epoch and frame numbers before they reach torch and NumPy,
#: whose generators take at most 64 bits.
MAX_SEED = 2**32 - 1


def check_seed(value, name: str = "seed") -> int:
    """A seed: an integer in ``[0, MAX_SEED]``, else ``ValueError`` naming ``name``."""
    return check_int(value, name, 0, MAX_SEED)


def check_unit_interval(value, name: str, what: str = "a number", note: str = "") -> float:
    """``value`` (an int or float, not a bool) in ``[0, 1]``, else ``ValueError``:
    "``name`` must be ``what`` in [0, 1]``note``, got ...". NaN is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise ValueError(f"{name} must be {what} in [0, 1]{note}, got {value!r}")
    return float(value)
