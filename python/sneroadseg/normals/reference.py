"""Pure-NumPy reference of every normal estimator, written for clarity.

This follows the mathematics of ``docs/normals.md`` line by line, in float64,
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


# --- inverse-depth plane fit ------------------------------------------------
# The same operations, in the same order, as cpp/normals_fit*.cpp, so the two
# give identical bits: sliding window sums that restart every ROW_BLOCK rows
# and COL_BLOCK columns, a closed-form least-squares plane of w = 1/z per
# window centre, then per pixel the centred window unless it straddles a
# depth edge.

FIT_ROW_BLOCK, FIT_COL_BLOCK = 64, 64
#: Relative RMS residual of inverse depth above which a window straddles an edge.
EDGE_TOLERANCE = 0.01
#: A window of radius > 1 is used where its rho is within NOISE_FACTOR of the
#: smallest of the nine windows around the pixel (plus NOISE_FLOOR, for exact
#: depth) and the pixel lies on its plane (within INLIER_FACTOR rho + NOISE_FLOOR).
NOISE_FACTOR, NOISE_FLOOR, INLIER_FACTOR = 2.0, 1e-4, 2.0


def _sliding(x: np.ndarray, r: int, axis: int, block: int, ramp_of=None):
    """Box, ramp and quad window sums of ``x`` along ``axis`` (x zero-padded by r there).

    Box S = sum x[c+i], ramp R = sum i x[c+i], quad Q = sum i^2 x[c+i], i = -r..r.
    Restarts with a direct sum where c % block == 0, else slides:
    S' = S + x_in - x_out, R' = R - S' + (r+1) x_in + r x_out,
    Q' = Q - 2 R' - S' + (r+1)^2 x_in - r^2 x_out.
    """
    x = np.moveaxis(x, axis, 0)
    n = x.shape[0] - 2 * r
    S = np.empty((n,) + x.shape[1:]); R = np.empty_like(S); Q = np.empty_like(S)
    r1, rr, r1sq, rsq = float(r + 1), float(r), float((r + 1) ** 2), float(r * r)
    for c in range(n):
        xc = c + r                               # index of sample c in the padded axis
        if c % block == 0:
            s = np.zeros(x.shape[1:]); ra = np.zeros_like(s); q = np.zeros_like(s)
            for i in range(-r, r + 1):
                s = s + x[xc + i]
                ra = ra + float(i) * x[xc + i]
                q = q + float(i * i) * x[xc + i]
        else:
            xi, xo = x[xc + r], x[xc - r - 1]
            s = (S[c - 1] + xi) - xo
            ra = ((R[c - 1] - s) + r1 * xi) + rr * xo
            q = (((Q[c - 1] - 2.0 * ra) - s) + r1sq * xi) - rsq * xo
        S[c], R[c], Q[c] = s, ra, q
    return tuple(np.moveaxis(a, 0, axis) for a in (S, R, Q))


def _box(x, r, axis, block):
    return _sliding(x, r, axis, block)[0]


def _fit_moments(w: np.ndarray, r: int):
    """The ten window moments (n, su, suu, sv, suv, svv, sw, swu, swv, sww) of every
    window centre; offsets u, v relative to the centre; w padded by r on every side.
    At radius 1 every sum is a direct sum (blocks of one pixel)."""
    rows, cols = (1, 1) if r == 1 else (FIT_ROW_BLOCK, FIT_COL_BLOCK)
    m = (w > 0).astype(np.float64)
    hb_m, hr_m, hq_m = _sliding(m, r, 1, cols)
    hb_w, hr_w, _ = _sliding(w, r, 1, cols)
    # The C++ sums w*w box-wise in the same order: box of x*x.
    hb_ww = _box(w * w, r, 1, cols)
    n, sv, svv = _sliding(hb_m, r, 0, rows)
    su, suv, _ = _sliding(hr_m, r, 0, rows)
    suu = _box(hq_m, r, 0, rows)
    sw, swv, _ = _sliding(hb_w, r, 0, rows)
    swu = _box(hr_w, r, 0, rows)
    sww = _box(hb_ww, r, 0, rows)
    return n, su, suu, sv, suv, svv, sw, swu, swv, sww


def _fit_planes(moments, fx, fy, u0, v0):
    """Per window: unit normal (unoriented) and the length of (a fx, b fy, c + a u0 + b v0)
    as float32 H x W x 4 (the plane predicts w = len * n . (rx, ry, 1)), and rho^2
    (float32, NaN = no fit)."""
    n, su, suu, sv, suv, svv, sw, swu, swv, sww = moments
    h, w = n.shape
    v, u = np.indices((h, w), dtype=np.float64)
    cu, rv = u - u0, v - v0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        A = n * suu - su * su
        B = n * suv - su * sv
        C = n * svv - sv * sv
        det = A * C - B * B
        Fu = n * swu - su * sw
        Fv = n * swv - sv * sw
        idet, inv_n = 1.0 / det, 1.0 / n
        a = (C * Fu - B * Fv) * idet
        b = (A * Fv - B * Fu) * idet
        nx = a * fx
        ny = b * fy
        nz = (sw * inv_n - a * (cu + su * inv_n)) - b * (rv + sv * inv_n)
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        ok = (det > 0) & (length > 0) & (length <= np.finfo(np.float64).max)
        il = 1.0 / length
        unit = np.stack([nx * il, ny * il, nz * il], -1)
        unit = np.where(np.abs(unit) < 1e-10, 0.0, unit)
        unit = np.concatenate([unit, length[..., None]], -1)   # + the plane's scale
        nssr = (n * sww - sw * sw) - (a * Fu + b * Fv)
        rho2 = np.where(n > 3, ((nssr * n) / ((n - 3.0) * (sw * sw))).astype(np.float32),
                        np.float32(np.inf))
    rho2 = np.where(np.isnan(rho2), np.float32(np.inf), rho2)
    return (np.where(ok[..., None], unit, 0.0).astype(np.float32),
            np.where(ok, rho2, np.float32(np.nan)).astype(np.float32))


def _shifted(a: np.ndarray, dv: int, du: int, fill) -> np.ndarray:
    """``a`` at (v + dv, u + du) for every pixel, ``fill`` outside the image."""
    h, w = a.shape[:2]
    p = max(abs(dv), abs(du))
    pad = ((p, p), (p, p)) + ((0, 0),) * (a.ndim - 2)
    return np.pad(a, pad, constant_values=fill)[p + dv: p + dv + h, p + du: p + du + w]


def _choose(fit, r: int, thr, strict: bool, wp, rx, ry):
    """Per pixel, the window of radius r to use among the centred one and the eight
    shifted by r: the centred one if good (rho^2 <= thr and, when ``strict``, the
    pixel lies on its plane), else the smallest rho^2 of the shifted ones (only
    good ones when ``strict``). Returns (have, dv, du of the chosen window)."""
    fitn, fitr = fit

    def good(n4, rho):
        ok = rho.astype(np.float64) <= thr
        if strict:
            q = n4.astype(np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                pred = q[..., 3] * ((q[..., 0] * rx + q[..., 1] * ry) + q[..., 2])
                # |pred / w - 1| <= tol, as |pred - w| <= tol w (w > 0): no division
                tol = INLIER_FACTOR * np.sqrt(rho).astype(np.float64) + NOISE_FLOOR  # float32 root
                ok = ok & (np.abs(np.abs(pred) - wp) <= tol * wp)
        return ok

    valid = ~np.isnan(fitr)
    done = valid & good(fitn, fitr)
    have = done | (valid & ~strict)
    best_r = np.where(have, fitr, np.float32(0))
    odv = np.zeros(fitr.shape, np.int64); odu = np.zeros(fitr.shape, np.int64)
    for dv in (-r, 0, r):
        for du in (-r, 0, r):
            if dv == 0 and du == 0:
                continue
            cand = _shifted(fitr, dv, du, np.float32(np.nan))
            ok = ~np.isnan(cand)
            if strict:
                ok = ok & good(_shifted(fitn, dv, du, np.float32(0)), cand)
            take = ~done & ok & (~have | (cand < best_r))
            best_r = np.where(take, cand, best_r)
            odv = np.where(take, dv, odv); odu = np.where(take, du, odu)
            have = have | take
    return have, odv, odu


def _gather(fitn: np.ndarray, odv, odu) -> np.ndarray:
    h, w = odv.shape
    v, u = np.indices((h, w))
    return fitn[np.clip(v + odv, 0, h - 1), np.clip(u + odu, 0, w - 1)]


def _inverse_depth_fit(z: np.ndarray, radius: int, fx, fy, u0, v0) -> np.ndarray:
    """Oriented float32 normals of the inverse-depth plane fit (0 where invalid)."""
    R = radius
    h, w_ = z.shape
    zd = z.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        good = (zd >= 1e-150) & (zd <= 1e150)
        w = np.where(good, 1.0 / np.where(good, zd, 1.0), 0.0)
    tau2 = EDGE_TOLERANCE * EDGE_TOLERANCE
    v, u = np.indices((h, w_), dtype=np.float64)
    rx, ry = (u - u0) / fx, (v - v0) / fy
    fit1 = _fit_planes(_fit_moments(np.pad(w, 1), 1), fx, fy, u0, v0)
    n = np.zeros((h, w_, 4), np.float32)
    have = np.zeros((h, w_), bool)
    if R > 1:
        # A large window with no structure beyond the local noise level: the
        # smallest rho^2 of the nine windows of radius R around the pixel.
        fitR = _fit_planes(_fit_moments(np.pad(w, R), R), fx, fy, u0, v0)
        stack = np.stack([_shifted(fitR[1], dv, du, np.float32(np.nan))
                          for dv in (-R, 0, R) for du in (-R, 0, R)])
        noise = np.where(np.isnan(stack), np.float32(np.inf), stack).min(0).astype(np.float64)
        thr = np.minimum(tau2, (NOISE_FACTOR * NOISE_FACTOR) * noise + NOISE_FLOOR * NOISE_FLOOR)
        have, odv, odu = _choose(fitR, R, thr, True, w, rx, ry)
        n = np.where(have[..., None], _gather(fitR[0], odv, odu), n)
    have1, odv, odu = _choose(fit1, 1, tau2, False, w, rx, ry)
    n = np.where((~have & have1)[..., None], _gather(fit1[0], odv, odu), n)
    n = n[..., :3]
    ok = (have | have1) & (w > 0)
    n = n.astype(np.float64)
    s = (n[..., 0] * rx + n[..., 1] * ry) + n[..., 2]
    flip = (s > 0) | ((s == 0) & (n[..., 2] > 0))
    n = np.where(flip[..., None], -n, n)
    return (np.where(ok[..., None], n, 0.0).astype(np.float32) + np.float32(0.0))

def estimate_normals(depth, K, method: str = "sne_plus", kernel: str = "central", radius: int = 1,
                     *, depth_scale: float | None = None, num_threads: int | None = None) -> np.ndarray:
    """NumPy twin of :func:`sneroadseg.normals.estimate_normals` (``num_threads`` is ignored)."""
    check_options(method, kernel, radius, num_threads)
    z = as_depth(depth, depth_scale)
    fx, fy, u0, v0 = as_intrinsics(K)
    if method == "inverse_depth_fit":
        return _inverse_depth_fit(z, radius, fx, fy, u0, v0)
    img = _Image(z, radius)
    if method == "plane_pca":
        n, ok = _plane_pca(img, radius, fx, fy, u0, v0)
    else:
        n, ok = _arc_estimator(img, method, kernel, radius, fx, fy, u0, v0)
    n = _orient(n, img, fx, fy, u0, v0)
    ok = ok & np.all(np.isfinite(n), axis=-1)
    return (np.where(ok[..., None], n, 0.0) + 0.0).astype(np.float32)  # + 0.0: no -0
