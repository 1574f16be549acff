"""C++ estimators against the NumPy reference: identical validity masks and
directed agreement within 1e-3 degrees, for every method, kernel and radius."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.normals_cases import K_SMALL, assert_parity, plane_depth, punch_holes, smooth_depth, sphere_depth
from sneroadseg.normals import KERNELS, METHODS, estimate_normals, reference

COMBOS = list(itertools.product(METHODS, KERNELS, (1, 2)))
ARC = [m for m in METHODS if m != "plane_pca"]


def both(z, method, kernel, radius, K=K_SMALL):
    return (estimate_normals(z, K, method, kernel, radius),
            reference.estimate_normals(z, K, method, kernel, radius))


def check(z, method, kernel, radius, K=K_SMALL, what=""):
    cpp, ref = both(z, method, kernel, radius, K)
    assert_parity(cpp, ref, what=f"{what} {method}/{kernel}/r{radius}")
    return cpp


# --- hand-made cases -------------------------------------------------------

PLANES = [(0, 0, -1), (0.3, -0.2, -1), (0, -1, -0.2), (0.9, 0.1, -0.3), (-0.5, -0.5, -0.6),
          (0.05, -0.99, 0.1), (1, 0, 0.02), (0.2, 0.7, -0.5)]


@pytest.mark.parametrize("method,kernel,radius", COMBOS)
def test_parity_planes_spheres_smooth_holes(method, kernel, radius):
    shape = (24, 31)
    for i, n in enumerate(PLANES):
        z = plane_depth(n, 2.0, shape)
        check(z, method, kernel, radius, what=f"plane {n} f64")
        check(z.astype(np.float32), method, kernel, radius, what=f"plane {n} f32")
    check(sphere_depth((0.4, -0.2, 5.0), 2.0, shape), method, kernel, radius, what="sphere")
    check(sphere_depth((0.0, 0.0, 3.0), 2.9, shape).astype(np.float32), method, kernel, radius,
          what="big sphere")
    for seed in range(3):
        z = smooth_depth(seed, shape)
        check(z, method, kernel, radius, what=f"smooth {seed}")
        check(punch_holes(z, seed).astype(np.float32), method, kernel, radius, what=f"holes {seed}")


@pytest.mark.parametrize("method,kernel,radius", COMBOS)
def test_parity_tiny_images(method, kernel, radius):
    for shape in [(1, 1), (1, 7), (7, 1), (2, 2), (3, 3), (2, 5)]:
        z = smooth_depth(7, shape)
        K = (50.0, 50.0, shape[1] / 2, shape[0] / 2)
        check(z, method, kernel, radius, K, what=f"tiny {shape}")
        check(punch_holes(z, 3, 0.3), method, kernel, radius, K, what=f"tiny holes {shape}")


def test_tiny_images_validity():
    # One row or one column has no gradient across it: nothing is valid.
    for shape in [(1, 1), (1, 9), (9, 1)]:
        for method in METHODS:
            n = estimate_normals(np.full(shape, 2.0), K_SMALL, method)
            assert not n.any(), (shape, method)
    # 2x2: every pixel has one-sided gradients and three neighbours.
    n = estimate_normals(np.full((2, 2), 2.0), K_SMALL, "sne_plus")
    assert np.all(n[..., 2] == -1)


@pytest.mark.parametrize("method", METHODS)
def test_parity_layouts_and_dtypes(method):
    z = punch_holes(smooth_depth(11, (30, 40)), 5, 0.1)
    base = estimate_normals(z, K_SMALL, method)
    ref64 = reference.estimate_normals(z, K_SMALL, method)
    assert_parity(base, ref64, what="float64")
    # Non-contiguous and Fortran-ordered views give the same bytes.
    big = np.zeros((60, 80))
    big[::2, ::2] = z
    view = big[::2, ::2]
    assert not view.flags.c_contiguous
    assert np.array_equal(estimate_normals(view, K_SMALL, method), base)
    assert np.array_equal(estimate_normals(np.asfortranarray(z), K_SMALL, method), base)
    # float32 and float16 input go through the float32 path; 3x3 K == 4-tuple.
    z32 = z.astype(np.float32)
    assert_parity(estimate_normals(z32, K_SMALL, method),
                  reference.estimate_normals(z32, K_SMALL, method), what="float32")
    assert np.array_equal(estimate_normals(z.astype(np.float16), K_SMALL, method),
                          estimate_normals(z.astype(np.float16).astype(np.float32), K_SMALL, method))
    fx, fy, u0, v0 = K_SMALL
    K3 = np.array([[fx, 0, u0], [0, fy, v0], [0, 0, 1]])
    assert np.array_equal(estimate_normals(z, K3, method), base)


@pytest.mark.parametrize("method", METHODS)
def test_parity_uint16_millimetres(method):
    z = smooth_depth(4, (20, 25), base=6.0)
    mm = np.rint(z * 1000).astype(np.uint16)
    mm[3:6, 4:9] = 0
    cpp = estimate_normals(mm, K_SMALL, method, depth_scale=1000)
    ref = reference.estimate_normals(mm, K_SMALL, method, depth_scale=1000)
    assert_parity(cpp, ref, what="uint16")
    assert not cpp[4, 6].any()


def test_invalid_values_are_invalid():
    z = smooth_depth(1, (12, 12))
    for bad in (0.0, -2.0, np.nan, np.inf, -np.inf):
        zz = z.copy()
        zz[5, 5] = bad
        for method in METHODS:
            n = estimate_normals(zz, K_SMALL, method)
            assert not n[5, 5].any(), (bad, method)
            assert n[5, 6].any()  # its neighbours are still valid
            assert_parity(n, reference.estimate_normals(zz, K_SMALL, method), what=f"{bad}")


# --- property-based --------------------------------------------------------

surfaces = st.one_of(
    st.builds(lambda n, d: ("plane", n, d),
              st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, -0.05)),
              st.floats(0.5, 20)),
    st.builds(lambda c, r: ("sphere", c, r),
              st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(3, 10)), st.floats(0.5, 2.5)),
    st.builds(lambda s, a: ("smooth", s, a), st.integers(0, 10**6), st.floats(0.0, 0.5)),
    # Not smooth at all: independent depths per pixel (ill-conditioned candidates).
    st.builds(lambda s, a: ("noise", s, a), st.integers(0, 10**6), st.floats(0.01, 2.0)),
)


def render(spec, shape):
    kind, p, q = spec
    if kind == "plane":
        return plane_depth(p, q, shape)
    if kind == "sphere":
        return sphere_depth(p, q, shape)
    if kind == "noise":
        return 3.0 + np.random.default_rng(p).uniform(-q, q, shape)
    return smooth_depth(p, shape, amplitude=q)


@settings(max_examples=400, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(spec=surfaces,
       shape=st.tuples(st.integers(1, 20), st.integers(1, 20)),
       holes=st.floats(0, 0.4), hole_seed=st.integers(0, 1000),
       as_float32=st.booleans(),
       method=st.sampled_from(METHODS), kernel=st.sampled_from(KERNELS),
       radius=st.integers(1, 2))
def test_parity_property(spec, shape, holes, hole_seed, as_float32, method, kernel, radius):
    z = punch_holes(render(spec, shape), hole_seed, holes)
    if as_float32:
        z = z.astype(np.float32)
    check(z, method, kernel, radius, what=str(spec))
