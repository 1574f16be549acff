"""Pure-NumPy reference of every normal estimator, written for clarity.

This follows ``../shared/spec/surface_normals.md`` line by line, in float64,
over whole images at once (one array operation per neighbour offset). The
C++ kernels compute the same quantities in a different, faster form; the
parity tests hold the two together.

>>> import numpy as np
>>> z = np.full((5, 6), 2.0, np.float32)          # a wall facing the camera
>>> n = estimate_normals(z, (500.0, 500.0, 3.0, 2.0))
>>> n[2, 3].tolist()
[0.0, 0.0, -1.0]
"""
from __future__ import annotations

import warnings

import numpy as np

from ._inputs import as_depth, as_intrinsics, check_options

#: Weights of the three parallel lines a 3x3 gradient kernel averages.
#: Central difference uses the middle line only; Sobel is [1 2 1] x [-1 0 1].
LINE_WEIGHTS = {"central": (0.0, 1.0, 0.0), "sobel": (1.0, 2.0, 1.0), "scharr": (3.0, 10.0, 3.0)}


class _Image:
    """The float64 depth in a zero frame of ``pad`` pixels (0 = invalid)."""

    def __init__(self, z32: np.ndarray, pad: int):
        self.h, self.w = z32.shape
        self.pad = pad
        z = z32.astype(np.float64)
        z[~(np.isfinite(z) & (z > 0))] = 0.0
        self.z = np.pad(z, pad)

    def shifted(self, a: np.ndarray, dv: int, du: int) -> np.ndarray:
        """``a`` (padded like ``self.z``) at pixel (v + dv, u + du), for every image pixel."""
        p = self.pad
        return a[p + dv: p + dv + self.h, p + du: p + du + self.w]


def _line_derivative(before, mid, after):
    """d(1/z)/ds along a line of three samples: central if both ends are valid,
    else one-sided against the middle sample; ``defined`` says where it exists."""
    vb, vm, va = before > 0, mid > 0, after > 0
    both = vb & va
    defined = both | (vm & (vb | va))
    lo = np.where(vb, before, mid)
    hi = np.where(va, after, mid)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = 1.0 / hi - 1.0 / lo
    d = np.where(both, d / 2.0, d)
    return np.where(defined, d, 0.0), defined


def inverse_depth_gradient(img: _Image, kernel: str):
    """(Gu, Gv, ok): the gradient of 1/z and where it is defined (centre valid too).

    A 3x3 kernel is the weighted mean of the derivatives along its three lines;
    a line whose derivative is undefined drops out of the mean.
    """
    weights = LINE_WEIGHTS[kernel]
    z = img.z
    acc_u = np.zeros((img.h, img.w))
    acc_v = np.zeros((img.h, img.w))
    wsum_u = np.zeros((img.h, img.w))
    wsum_v = np.zeros((img.h, img.w))
    for offset, w in zip((-1, 0, 1), weights):
        if w == 0:
            continue
        d, ok = _line_derivative(img.shifted(z, offset, -1), img.shifted(z, offset, 0),
                                 img.shifted(z, offset, 1))
        acc_u += w * d
        wsum_u += w * ok
        d, ok = _line_derivative(img.shifted(z, -1, offset), img.shifted(z, 0, offset),
                                 img.shifted(z, 1, offset))
        acc_v += w * d
        wsum_v += w * ok
    ok = (img.shifted(z, 0, 0) > 0) & (wsum_u > 0) & (wsum_v > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        gu = np.where(ok, acc_u / wsum_u, 0.0)
        gv = np.where(ok, acc_v / wsum_v, 0.0)
    return gu, gv, ok


def _points(img: _Image, fx, fy, u0, v0):
    """Back-projected points X, Y, Z on the padded grid."""
    rows, cols = np.indices(img.z.shape, dtype=np.float64)
    u, v = cols - img.pad, rows - img.pad
    return (u - u0) * img.z / fx, (v - v0) * img.z / fy, img.z


def _offsets(radius: int):
    return [(dv, du) for dv in range(-radius, radius + 1) for du in range(-radius, radius + 1)
            if (dv, du) != (0, 0)]


def _orient(n: np.ndarray, img: _Image, fx, fy, u0, v0) -> np.ndarray:
    """Flip normals so that n . q <= 0; ties (n . q == 0) take nz <= 0."""
    v, u = np.indices((img.h, img.w), dtype=np.float64)
    s = n[..., 0] * (u - u0) / fx + n[..., 1] * (v - v0) / fy + n[..., 2]  # n . q / z
    flip = (s > 0) | ((s == 0) & (n[..., 2] > 0))
    return np.where(flip[..., None], -n, n)


def _arc_normal(t, phi):
    return np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], axis=-1)


def _candidates(img, gx, gy, radius, fx, fy, u0, v0):
    """For each neighbour offset: (valid, dz, b) with b = -(gx dx + gy dy)."""
    X, Y, Z = _points(img, fx, fy, u0, v0)
    xc, yc, zc = (img.shifted(a, 0, 0) for a in (X, Y, Z))
    for dv, du in _offsets(radius):
        xn, yn, zn = (img.shifted(a, dv, du) for a in (X, Y, Z))
        yield zn > 0, zn - zc, -(gx * (xn - xc) + gy * (yn - yc))


def _sne_plus(cands, g, phi):
    """Maximise sum_i (A_i sin t + B_i cos t)^2 over unit m_i = (g dz, b) / |m_i|."""
    s_aa = np.zeros_like(g); s_ab = np.zeros_like(g); s_bb = np.zeros_like(g)
    for valid, dz, b in cands:
        norm_m = np.sqrt((g * dz) ** 2 + b ** 2)
        use = valid & (norm_m > 0)             # |m_i| = 0 carries no information
        A = np.where(use, g * dz / norm_m, 0.0)
        B = np.where(use, b / norm_m, 0.0)
        s_aa += A * A; s_ab += A * B; s_bb += B * B
    return _arc_normal(0.5 * np.arctan2(2 * s_ab, s_bb - s_aa), phi), None


def _sne(cands, g, phi):
    """Directed mean of the unit candidates c_i = (gx, gy, nz_i) on the arc."""
    sum_a = np.zeros_like(g); sum_b = np.zeros_like(g)
    count = np.zeros(g.shape, dtype=np.int64)
    for valid, dz, b in cands:
        signed = valid & (dz != 0)             # nz_i needs dz != 0
        nz_i = b / np.where(signed, dz, 1.0)
        norm_c = np.sqrt(g ** 2 + nz_i ** 2)
        sum_a += np.where(signed, g / norm_c, 0.0)
        sum_b += np.where(signed, nz_i / norm_c, 0.0)
        count += signed
    return _arc_normal(np.arctan2(sum_a, sum_b), phi), count


def _three_f2n(cands, gx, gy, statistic):
    """n = normalise(gx, gy, mean or median of nz_i)."""
    stack = [np.where(valid & (dz != 0), b / np.where(dz != 0, dz, 1.0), np.nan)
             for valid, dz, b in cands]
    stack = np.stack(stack)
    count = np.sum(~np.isnan(stack), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: masked below
        nz = np.nanmean(stack, 0) if statistic == "mean" else np.nanmedian(stack, 0)
    n = np.stack([gx, gy, nz], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True), count


def _arc_estimator(img, method, kernel, radius, fx, fy, u0, v0):
    gu, gv, ok = inverse_depth_gradient(img, kernel)
    gx, gy = fx * gu, fy * gv
    g = np.hypot(gx, gy)
    phi = np.arctan2(gy, gx)
    cands = _candidates(img, gx, gy, radius, fx, fy, u0, v0)
    with np.errstate(divide="ignore", invalid="ignore"):
        if method == "sne_plus":
            n, count = _sne_plus(cands, g, phi)
        elif method == "sne":
            n, count = _sne(cands, g, phi)
        else:
            n, count = _three_f2n(cands, gx, gy, method.rsplit("_", 1)[1])
    if count is not None:                      # signed estimators need a candidate
        ok = ok & ((count > 0) | (g == 0))
    # g == 0: the inverse depth is flat, phi is undefined: the normal is the z axis.
    n = np.where((g == 0)[..., None], np.array([0.0, 0.0, 1.0]), n)
    return n, ok


def _plane_pca(img, radius, fx, fy, u0, v0):
    X, Y, Z = _points(img, fx, fy, u0, v0)
    offsets = [(0, 0)] + _offsets(radius)
    pts = np.stack([np.stack([img.shifted(a, dv, du) for a in (X, Y, Z)], -1) for dv, du in offsets])
    valid = pts[..., 2] > 0                                   # (N, H, W)
    du = np.array([o[1] for o in offsets])[:, None, None]
    dv = np.array([o[0] for o in offsets])[:, None, None]
    # The valid pixels must not all lie on one image line (they would
    # back-project into a plane through the camera): the integer scatter
    # matrix of their offsets must be non-singular.
    n = valid.sum(0)
    su, sv = (valid * du).sum(0), (valid * dv).sum(0)
    suu, svv, suv = (valid * du * du).sum(0), (valid * dv * dv).sum(0), (valid * du * dv).sum(0)
    spread = (n * suu - su * su) * (n * svv - sv * sv) - (n * suv - su * sv) ** 2 > 0
    ok = valid[0] & spread
    w = valid[..., None].astype(np.float64)
    mean = (pts * w).sum(0) / np.maximum(n, 1)[..., None]
    d = (pts - mean) * w
    cov = np.einsum("nhwi,nhwj->hwij", d, d) / np.maximum(n, 1)[..., None, None]
    normals = np.zeros((img.h, img.w, 3))
    if ok.any():
        _, vecs = np.linalg.eigh(cov[ok])
        normals[ok] = vecs[:, :, 0]                           # smallest eigenvalue
    return normals, ok


def estimate_normals(depth, K, method: str = "sne_plus", kernel: str = "central", radius: int = 1,
                     *, depth_scale: float | None = None, threads: int | None = None) -> np.ndarray:
    """NumPy twin of :func:`sneroadseg.normals.estimate_normals` (``threads`` is ignored)."""
    check_options(method, kernel, radius, threads)
    z = as_depth(depth, depth_scale)
    fx, fy, u0, v0 = as_intrinsics(K)
    img = _Image(z, radius)
    if method == "plane_pca":
        n, ok = _plane_pca(img, radius, fx, fy, u0, v0)
    else:
        n, ok = _arc_estimator(img, method, kernel, radius, fx, fy, u0, v0)
    n = _orient(n, img, fx, fy, u0, v0)
    ok = ok & np.all(np.isfinite(n), axis=-1)
    return (np.where(ok[..., None], n, 0.0) + 0.0).astype(np.float32)  # + 0.0: no -0
