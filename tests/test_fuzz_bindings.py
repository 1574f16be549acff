"""Random arguments through every compiled binding, in-process: each call
either returns a well-formed result or raises ValueError / TypeError. A crash
would take the test run down with it."""
from __future__ import annotations

import numpy as np
import pytest

from sneroadseg import _core

DTYPES = [np.float32, np.float64, np.float16, np.int32, np.uint16, np.int8, np.bool_,
          np.complex64, object]
SPECIALS = np.array([0.0, -0.0, -1.0, np.nan, np.inf, -np.inf, 1e-45, 1e-38, 1e-300, 1e38,
                     3e38, 1e300, 5e-324, 1.0, 2.0], dtype=np.float64)
NAMES = ["sne_plus", "sne", "three_f2n_mean", "three_f2n_median", "plane_pca", "", "SNE_PLUS",
         "central", "sobel", "scharr", "x" * 300, "sne_plus\0"]


def random_depth(rng):
    ndim = 2 if rng.random() < 0.85 else rng.choice([0, 1, 3])
    shape = tuple(int(s) for s in rng.choice([0, 1, 2, 3, 5, 17], size=ndim))
    n = int(np.prod(shape)) if shape else 1
    kind = rng.integers(4)
    if kind == 0:
        vals = rng.normal(3, 2, n)
    elif kind == 1:
        vals = rng.choice(SPECIALS, n)
    elif kind == 2:
        vals = np.exp(rng.uniform(-100, 100, n))
    else:
        vals = np.where(rng.random(n) < 0.5, rng.choice(SPECIALS, n), rng.uniform(0.1, 50, n))
    dtype = DTYPES[rng.integers(len(DTYPES))] if rng.random() < 0.2 else DTYPES[rng.integers(2)]
    with np.errstate(all="ignore"):
        arr = np.asarray(vals).astype(dtype).reshape(shape)
    layout = rng.integers(3)
    if layout == 1 and arr.ndim == 2:
        arr = np.asfortranarray(arr)
    elif layout == 2 and arr.ndim == 2 and arr.shape[1] > 1:
        arr = arr[:, ::2]
    return arr


def random_K(rng):
    choice = rng.integers(5) if rng.random() < 0.2 else 5
    if choice == 0:
        return tuple(rng.choice(SPECIALS, 4))
    if choice == 1:
        return rng.normal(0, 100, size=tuple(rng.choice([1, 3, 4, 9], size=rng.integers(1, 3))))
    if choice == 2:
        return "K"
    if choice == 3:
        return None
    if choice == 4:
        fx, fy = rng.uniform(1e-3, 1e4, 2)
        return np.array([[fx, 0, rng.normal()], [0, fy, rng.normal()], [0, 0, 1]])
    return (float(rng.uniform(0.5, 2000)), float(rng.uniform(0.5, 2000)),
            float(rng.normal(0, 50)), float(rng.normal(0, 50)))


def check_result(n, depth):
    assert n.dtype == np.float32 and n.shape == depth.shape + (3,)
    assert np.all(np.isfinite(n))
    length = np.linalg.norm(n.astype(np.float64), axis=-1)
    assert np.all((length == 0) | (np.abs(length - 1) < 1e-5))


def test_fuzz_estimate_normals():
    rng = np.random.default_rng(20240601)
    outcomes = {"ok": 0, "ValueError": 0, "TypeError": 0}
    for _ in range(800):
        depth = random_depth(rng)
        K = random_K(rng)
        method = NAMES[rng.integers(len(NAMES))] if rng.random() < 0.2 else str(
            rng.choice(["sne_plus", "sne", "three_f2n_mean", "three_f2n_median", "plane_pca"]))
        kernel = NAMES[rng.integers(len(NAMES))] if rng.random() < 0.2 else str(
            rng.choice(["central", "sobel", "scharr"]))
        radius = int(rng.choice([-5, 0, 11, 2**31 - 1])) if rng.random() < 0.1 else int(
            rng.choice([1, 2, 3, 10]))
        threads = int(rng.choice([-1, 1025])) if rng.random() < 0.1 else int(rng.integers(0, 4))
        try:
            n = _core.estimate_normals(depth, K, method, kernel, radius, threads)
        except ValueError:
            outcomes["ValueError"] += 1
            continue
        except TypeError:
            outcomes["TypeError"] += 1
            continue
        check_result(n, depth)
        outcomes["ok"] += 1
    print(outcomes)
    # The generator must exercise both the success and the rejection paths.
    assert outcomes["ok"] > 150 and outcomes["ValueError"] > 150, outcomes


def test_fuzz_wrong_argument_types():
    """Each wrong value fails with the exception its kind calls for, and the message names the argument.

    Integers are taken as objects and checked by the binding (ValueError naming them);
    a string of the wrong value is a ValueError listing the names; a non-string where a
    name goes is pybind11's TypeError, whose signature names the argument and its type."""
    z = np.ones((4, 4), np.float32)
    names = ["depth", "K", "method", "kernel", "radius", "num_threads"]
    for bad in [None, 1.5, "2", [1], object(), 2**70]:
        for pos in range(2, 6):
            args = [z, (5.0, 5.0, 2.0, 2.0), "sne_plus", "central", 1, 0]
            args[pos] = bad
            name = names[pos]
            if pos >= 4 or isinstance(bad, str):
                expected, words = ValueError, rf"^{name} must be "
            else:
                expected, words = TypeError, rf"incompatible function arguments(.|\n)*\b{name}: str\b"
            with pytest.raises(expected, match=words):
                _core.estimate_normals(*args)


def test_the_binding_lists_the_python_method_names():
    """The C++ error lists the estimators from its own table; Python's METHODS and KERNELS match it."""
    from sneroadseg.normals import KERNELS, METHODS

    z = np.ones((4, 4), np.float32)
    with pytest.raises(ValueError) as exc:
        _core.estimate_normals(z, (5.0, 5.0, 2.0, 2.0), "bogus", "central", 1, 0)
    assert str(exc.value) == f"method must be one of {', '.join(METHODS)}; got 'bogus'"
    with pytest.raises(ValueError) as exc:
        _core.estimate_normals(z, (5.0, 5.0, 2.0, 2.0), "sne_plus", "bogus", 1, 0)
    assert str(exc.value) == f"kernel must be one of {', '.join(KERNELS)}; got 'bogus'"
