// SNE+ and the shared machinery of every normal estimator: padding, the
// inverse-depth gradient, row-parallel dispatch. See normals.hpp.
//
// Speed comes from the loop order of SNE+: for each neighbour offset, one
// pass over a whole image row accumulates that neighbour's candidate into
// per-pixel sums. The inner loop is contiguous and branch-free, so the
// compiler vectorises it even at the default (SSE2) target.
//
// GCC (without -fno-math-errno -fno-trapping-math, which the default build
// does not pass) vectorises neither std::sqrt nor float selects. So the hot
// loops select by multiplying with 0/1 weights or by bit masks, and square
// roots of whole rows go through sqrt_row (SSE2 sqrtps where available:
// correctly rounded, so the same values as std::sqrt).
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <limits>
#include <type_traits>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "clones.hpp"
#include "normals.hpp"
#include "normals_common.hpp"
#include "parallel.hpp"
#include "sne_plus_simd.hpp"

// The hottest loops carry SNEROADSEG_CLONES (clones.hpp): element-wise IEEE
// arithmetic that calls no other function, so nothing loses inlining.

namespace sneroadseg {
namespace normals {

namespace {
// Zeros kept after every row buffer and band: the SIMD row (16 lanes at
// most) reads and writes whole vectors past a row's last pixel.
constexpr std::int64_t kSlack = 32;
}  // namespace

namespace {
// The one table of names: parsing and the binding's error messages read it.
template <typename E>
struct Named {
  const char* name;
  E value;
};
constexpr Named<Method> kMethods[] = {
    {"sne_plus", Method::SnePlus},         {"sne", Method::Sne},
    {"three_f2n_mean", Method::ThreeF2NMean}, {"three_f2n_median", Method::ThreeF2NMedian},
    {"plane_pca", Method::PlanePca},       {"inverse_depth_fit", Method::InverseDepthFit},
};
constexpr Named<Kernel> kKernels[] = {
    {"central", Kernel::Central}, {"sobel", Kernel::Sobel}, {"scharr", Kernel::Scharr}};

template <typename E, std::size_t N>
bool parse(const Named<E> (&table)[N], const std::string& name, E* out) {
  for (const auto& entry : table) {
    if (name == entry.name) {
      *out = entry.value;
      return true;
    }
  }
  return false;
}

template <typename E, std::size_t N>
std::string names(const Named<E> (&table)[N]) {
  std::string out;
  for (const auto& entry : table) out += (out.empty() ? "" : ", ") + std::string(entry.name);
  return out;
}
}  // namespace

bool parse_method(const std::string& name, Method* out) { return parse(kMethods, name, out); }
bool parse_kernel(const std::string& name, Kernel* out) { return parse(kKernels, name, out); }
std::string method_names() { return names(kMethods); }
std::string kernel_names() { return names(kKernels); }

namespace detail {

template <typename T>
void fill_padded_band(PaddedDepth<T>& Z, const T* depth, std::int64_t rows, std::int64_t cols,
                      std::int64_t pad, std::int64_t v0, std::int64_t v1) {
  Z.rows = rows;
  Z.cols = cols;
  Z.pad = pad;
  Z.stride = cols + 2 * pad;
  Z.top = v0 - pad;
  Z.held = (v1 - v0) + 2 * pad;
  // kSlack zeros after the band: the SIMD row reads whole vectors past its end.
  Z.z.resize(static_cast<std::size_t>(Z.held * Z.stride + kSlack));
  std::fill(Z.z.end() - kSlack, Z.z.end(), T(0));
  const T big = std::numeric_limits<T>::max();
  for (std::int64_t v = Z.top; v < Z.top + Z.held; ++v) {
    T* dst = Z.z.data() + (v - Z.top) * Z.stride;
    if (v < 0 || v >= rows) {
      std::fill(dst, dst + Z.stride, T(0));
      continue;
    }
    std::fill(dst, dst + pad, T(0));
    std::fill(dst + pad + cols, dst + Z.stride, T(0));
    const T* src = depth + v * cols;
    dst += pad;
    for (std::int64_t u = 0; u < cols; ++u) {
      const T z = src[u];
      // NaN fails both comparisons, so it becomes 0 as well.
      dst[u] = (z > T(0) && z <= big) ? z : T(0);
    }
  }
}

namespace {

// Weights of the three parallel lines a 3x3 gradient kernel averages
// (central difference = the middle line only). Sobel is [1 2 1] x [-1 0 1],
// Scharr [3 10 3] x [-1 0 1].
struct LineWeights {
  float w[3];
};

LineWeights line_weights(Kernel k) {
  switch (k) {
    case Kernel::Sobel: return {{1.0f, 2.0f, 1.0f}};
    case Kernel::Scharr: return {{3.0f, 10.0f, 3.0f}};
    case Kernel::Central: break;
  }
  return {{0.0f, 1.0f, 0.0f}};
}

// 1 where a (cleaned) depth is valid, else 0. Two comparisons on purpose:
// GCC 12 if-converts (and so vectorises) a conjunction of float comparisons
// but not a single one.
template <typename G, typename T>
inline G valid01(T z) {
  return static_cast<G>((z > T(0)) & (z <= std::numeric_limits<T>::max()));
}

// d(1/z)/ds along lines of three samples before/mid/after, spacing 1:
// central when both ends are valid, else one-sided against the middle,
// undefined when that is impossible. 1/b - 1/a is written (a - b) / (a b),
// which has no cancellation in float32. Validity flags are 0/1 values of G
// (see the note at the top), def = 1 where the derivative is defined. For
// each u: acc[u] += w d[u] and wsum[u] += w def[u]. This loop is also
// compiled for AVX2, so it calls no helper: the math is written out.
template <typename T, typename G>
SNEROADSEG_CLONES void accumulate_line(const T* __restrict before, const T* __restrict mid,
                                       const T* __restrict after, G w, G* __restrict acc,
                                       G* __restrict wsum, std::int64_t n) {
  const T big = std::numeric_limits<T>::max();
  for (std::int64_t u = 0; u < n; ++u) {
    const T zb = before[u], zm = mid[u], za = after[u];
    const G vb = static_cast<G>((zb > T(0)) & (zb <= big));
    const G va = static_cast<G>((za > T(0)) & (za <= big));
    const G vm = static_cast<G>((zm > T(0)) & (zm <= big));
    const G both = vb * va;
    const G either = vb + va - both;
    const G def = both + (G(1) - both) * vm * either;
    // Exact selections: x * 1 + y * 0 == x for finite (cleaned) depths;
    // where undefined, lo * hi may be 0: divide by 1 instead (result unused).
    const G lo = vb * G(zb) + (G(1) - vb) * G(zm);
    const G hi = va * G(za) + (G(1) - va) * G(zm);
    const G d = (lo - hi) / (lo * hi + (G(1) - def));
    acc[u] += w * (def * (d * (G(1) - G(0.5) * both)));
    wsum[u] += w * def;
  }
}

}  // namespace

template <typename T, typename G>
void row_gradient(const PaddedDepth<T>& Z, std::int64_t v, Kernel kernel, G* __restrict gu,
                  G* __restrict gv, G* __restrict ok, G* __restrict wsum_u,
                  G* __restrict wsum_v) {
  const LineWeights lw = line_weights(kernel);
  const T* rows3[3] = {Z.at(v - 1, 0), Z.at(v, 0), Z.at(v + 1, 0)};
  const std::int64_t n = Z.cols;
  // gu / gv first hold the weighted sums of the line derivatives.
  for (std::int64_t u = 0; u < n; ++u) gu[u] = gv[u] = wsum_u[u] = wsum_v[u] = G(0);
  for (int l = 0; l < 3; ++l) {
    if (lw.w[l] == 0.0f) continue;
    const G w = lw.w[l];
    const T* __restrict r = rows3[l];            // u-derivative along row v + l - 1
    const T* __restrict a = rows3[0] + (l - 1);  // v-derivative along column u + l - 1
    const T* __restrict m = rows3[1] + (l - 1);
    const T* __restrict b = rows3[2] + (l - 1);
    accumulate_line(r - 1, r, r + 1, w, gu, wsum_u, n);
    accumulate_line(a, m, b, w, gv, wsum_v, n);
  }
  const T* __restrict zc = rows3[1];
  if (kernel == Kernel::Central) {  // the weight sums are 0 or 1: nothing to divide
    for (std::int64_t u = 0; u < n; ++u) {
      const G gw = valid01<G>(zc[u]) * static_cast<G>((wsum_u[u] > G(0)) & (wsum_v[u] > G(0)));
      ok[u] = gw;
      gu[u] *= gw;
      gv[u] *= gw;
    }
    return;
  }
  for (std::int64_t u = 0; u < n; ++u) {
    const G gw = valid01<G>(zc[u]) * static_cast<G>((wsum_u[u] > G(0)) & (wsum_v[u] > G(0)));
    ok[u] = gw;
    gu[u] = gw * (gu[u] / (wsum_u[u] + (G(1) - gw)));
    gv[u] = gw * (gv[u] / (wsum_v[u] + (G(1) - gw)));
  }
}

template void fill_padded_band(PaddedDepth<float>&, const float*, std::int64_t, std::int64_t,
                               std::int64_t, std::int64_t, std::int64_t);
template void fill_padded_band(PaddedDepth<double>&, const double*, std::int64_t, std::int64_t,
                               std::int64_t, std::int64_t, std::int64_t);
template void row_gradient(const PaddedDepth<float>&, std::int64_t, Kernel, float*, float*,
                           float*, float*, float*);
template void row_gradient(const PaddedDepth<float>&, std::int64_t, Kernel, double*, double*,
                           double*, double*, double*);
template void row_gradient(const PaddedDepth<double>&, std::int64_t, Kernel, double*, double*,
                           double*, double*, double*);

}  // namespace detail

namespace {

using detail::PaddedDepth;

// Scratch of one image row and the padded band of one job. Each thread keeps
// its own between calls (thread_local): allocating it per call cost more
// than a job's work, and a fresh whole-image padded copy (1.9 MB at 1242 x
// 375) paid a page fault per 4 KB on every call.
template <typename T>
struct RowScratch {
  std::vector<T> gu, gv, wu, wv, g, p, c, s, nx, ny, nz;
  std::vector<double> gu_d, gv_d, wu_d, wv_d;  // the baselines' gradient, always double
  std::vector<T> ok;
  std::vector<double> ok_d;
  PaddedDepth<T> band;
  // n pixels and kSlack zeros after them (the SIMD row reads and writes
  // whole vectors past the row's end).
  void resize(std::int64_t n) {
    const auto m = static_cast<std::size_t>(n + kSlack);
    if (gu.size() == m) return;
    for (auto* v : {&gu, &gv, &wu, &wv, &g, &p, &c, &s, &nx, &ny, &nz, &ok}) v->assign(m, T(0));
    for (auto* v : {&gu_d, &gv_d, &wu_d, &wv_d, &ok_d}) v->assign(m, 0.0);
  }
};

// x[i] = sqrt(x[i]) for a whole row (x >= 0 or NaN).
inline void sqrt_row(float* x, std::int64_t n) {
  std::int64_t i = 0;
#if defined(__SSE2__)
  for (; i + 4 <= n; i += 4) _mm_storeu_ps(x + i, _mm_sqrt_ps(_mm_loadu_ps(x + i)));
#endif
  for (; i < n; ++i) x[i] = std::sqrt(x[i]);
}

inline void sqrt_row(double* x, std::int64_t n) {
  std::int64_t i = 0;
#if defined(__SSE2__)
  for (; i + 2 <= n; i += 2) _mm_storeu_pd(x + i, _mm_sqrt_pd(_mm_loadu_pd(x + i)));
#endif
  for (; i < n; ++i) x[i] = std::sqrt(x[i]);
}

// out[3u + k] = (x, y, z)[k][u]: the row's normals into the H x W x 3 output.
template <typename T>
void interleave3(const T* x, const T* y, const T* z, float* out, std::int64_t n) {
  for (std::int64_t u = 0; u < n; ++u) {
    out[3 * u + 0] = static_cast<float>(x[u]);
    out[3 * u + 1] = static_cast<float>(y[u]);
    out[3 * u + 2] = static_cast<float>(z[u]);
  }
}

#if defined(__SSE2__)
// float: four pixels per step with shuffles (the compiler emits scalar
// stores here). Pure data movement.
template <>
void interleave3(const float* x, const float* y, const float* z, float* out, std::int64_t n) {
  std::int64_t u = 0;
  for (; u + 4 <= n; u += 4) {
    __m128 v[3];
    detail::interleave_xyz4(_mm_loadu_ps(x + u), _mm_loadu_ps(y + u), _mm_loadu_ps(z + u), v);
    for (int i = 0; i < 3; ++i) _mm_storeu_ps(out + 3 * u + 4 * i, v[i]);
  }
  for (; u < n; ++u) {
    out[3 * u + 0] = x[u];
    out[3 * u + 1] = y[u];
    out[3 * u + 2] = z[u];
  }
}
#endif

// One neighbour offset's candidates, added to the sums C and S of a row.
// For pixel u: zn = zr[u] (the neighbour), a = g dz, nb = -b with
// b = -(gx dx + gy dy) = -(dz (Gu (u - u0) + Gv (v - v0)) + zn (Gu du + Gv dv)).
// The sign and the factor 2 of S are applied once per pixel by the caller
// (both exact, so the bits are those of summing 2ab/|m|^2). A separate
// function with __restrict parameters, so that GCC vectorises it without a
// runtime alias check.
template <typename T>
SNEROADSEG_CLONES void accumulate_neighbour(const T* __restrict zr, const T* __restrict zc, const T* __restrict g,
                          const T* __restrict p, const T* __restrict gu,
                          const T* __restrict gv, T fdu, T fdv, T* __restrict C,
                          T* __restrict S, std::int64_t n) {
  for (std::int64_t u = 0; u < n; ++u) {
    const T zn = zr[u];
    const T dz = zn - zc[u];
    const T a = g[u] * dz;
    const T nb = dz * p[u] + zn * (gu[u] * fdu + gv[u] * fdv);
    const T aa = a * a, bb = nb * nb;
    const T m2 = aa + bb;
    // An invalid neighbour or |m_i| = 0 carries no information. The 0/1
    // weight keeps the loop branch-free; where it is 0 the denominator is
    // >= 1, so the discarded term is finite.
    const T use = static_cast<T>((zn > T(0)) & (m2 > T(0)));
    const T inv = T(1) / (m2 + (T(1) - use));
    C[u] += use * ((bb - aa) * inv);
    S[u] += use * (a * nb * inv);
  }
}

// The normal from the sums: nz holds R = |(C, S)| on entry. (cos t, sin t)
// ~ (pc, ps) is half the angle of (C, S), in the form that does not cancel:
// (R + C, S) if C >= 0, else (S, R - C); t = 0 if R = 0. Then
// n = (sin t cos phi, sin t sin phi, cos t) scaled by g |(pc, ps)| into
// nx, ny, nz and |n|^2 into len2. g = 0: flat inverse depth, phi undefined,
// the normal is the z axis. Also compiled for AVX2: no helper calls.
template <typename T>
SNEROADSEG_CLONES void half_angle_normal(const T* __restrict C, const T* __restrict S,
                                         const T* __restrict g, const T* __restrict gu,
                                         const T* __restrict gv, T fx, T fy, T* __restrict nx,
                                         T* __restrict ny, T* __restrict nz,
                                         T* __restrict len2, std::int64_t n) {
  for (std::int64_t u = 0; u < n; ++u) {
    const T R = nz[u];
    const T cpos = static_cast<T>(C[u] >= T(0));
    const T r0 = static_cast<T>(R == T(0));
    T pc = cpos * (R + C[u]) + (T(1) - cpos) * S[u];
    T ps = cpos * S[u] + (T(1) - cpos) * (R - C[u]);
    pc = r0 + (T(1) - r0) * pc;
    ps = (T(1) - r0) * ps;
    const T g0 = static_cast<T>(g[u] == T(0));
    const T x = (T(1) - g0) * (ps * (fx * gu[u]));
    const T y = (T(1) - g0) * (ps * (fy * gv[u]));
    const T z = g0 + (T(1) - g0) * (pc * g[u]);
    nx[u] = x;
    ny[u] = y;
    nz[u] = z;
    len2[u] = x * x + y * y + z * z;
  }
}

// n / |n|, flipped to face the camera (n . q <= 0, ties take nz <= 0, as
// detail::orient), zeroed where ok is 0 or the result is not finite. Also
// compiled for AVX2: no helper calls (the bit masks are written out).
template <typename T>
SNEROADSEG_CLONES void normalise_and_orient(T* __restrict nx, T* __restrict ny,
                                            T* __restrict nz, const T* __restrict len,
                                            const T* __restrict rx, T ry,
                                            const T* __restrict ok, std::int64_t n) {
  using Bits = typename std::conditional<sizeof(T) == 4, std::uint32_t, std::uint64_t>::type;
  for (std::int64_t u = 0; u < n; ++u) {
    T x = nx[u] / len[u], y = ny[u] / len[u], z = nz[u] / len[u];
    const T s = x * rx[u] + y * ry + z;
    const T flip = static_cast<T>((s > T(0)) | ((s == T(0)) & (z > T(0))));
    const T sign = T(1) - T(2) * flip;
    x *= sign;
    y *= sign;
    z *= sign;
    // x - x == 0 exactly when x is finite; a NaN must not survive, so the
    // invalid ones are cleared by a bit mask, not a multiply.
    const bool good = (ok[u] != T(0)) & (x - x == T(0)) & (y - y == T(0)) & (z - z == T(0));
    const Bits mask = Bits(0) - static_cast<Bits>(good);
    Bits bx, by, bz;
    std::memcpy(&bx, &x, sizeof x);
    std::memcpy(&by, &y, sizeof y);
    std::memcpy(&bz, &z, sizeof z);
    bx &= mask;
    by &= mask;
    bz &= mask;
    std::memcpy(&x, &bx, sizeof x);
    std::memcpy(&y, &by, sizeof y);
    std::memcpy(&z, &bz, sizeof z);
    // + 0 turns the -0 of a flipped zero component into +0.
    nx[u] = x + T(0);
    ny[u] = y + T(0);
    nz[u] = z + T(0);
  }
}

// SNE+ for one row. For neighbour i of pixel q, with d_i = p_i - q,
//   a_i = g dz_i,  b_i = -(gx dx_i + gy dy_i),  |m_i|^2 = a_i^2 + b_i^2,
// the candidate's inclination theta_i has (sin, cos) ~ (a_i, b_i). The
// objective sum cos^2(t - theta_i) is maximised by 2t = arg(sum e^{2 i theta_i}),
// so only C = sum (b^2 - a^2)/|m|^2 and S = sum 2ab/|m|^2 are needed: one
// division per candidate and no trigonometry.
// Because gx = fx Gu and dx = ((u - u0) dz + du zn) / fx, fx cancels:
//   b_i = -(dz_i (Gu (u - u0) + Gv (v - v0)) + zn_i (Gu du + Gv dv)).
// The row's gradient (gu, gv, ok) goes into `w` first (the SIMD path of the central
// kernel computes it in registers instead).
template <typename T>
void row_sne_plus(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, Kernel kernel,
                  int radius, const T* __restrict cu, const T* __restrict rx, RowScratch<T>& w,
                  float* __restrict out_row) {
  const std::int64_t n = Z.cols;
  const T cv = static_cast<T>(static_cast<double>(v) - K.v0);
  const T ry = static_cast<T>((static_cast<double>(v) - K.v0) / K.fy);
  const T fx = static_cast<T>(K.fx), fy = static_cast<T>(K.fy);
#if defined(SNEROADSEG_AVX2_PATHS)
  if constexpr (std::is_same<T, float>::value) {
    // The same operations in one register-resident pass (sne_plus_simd.hpp
    // says where the time went and why this pays): 16 or 8 pixels a step.
    if (cpu_has_avx2()) {
      const detail::SnePlusRow r{Z.at(v, 0), Z.stride, radius, kernel == Kernel::Central,
                                 w.gu.data(), w.gv.data(), w.ok.data(), cu, rx, cv, ry, fx, fy,
                                 out_row, n};
      if (!r.central)
        detail::row_gradient(Z, v, kernel, w.gu.data(), w.gv.data(), w.ok.data(), w.wu.data(),
                             w.wv.data());
      if (cpu_has_avx512())
        detail::sne_plus_row_avx512(r);
      else
        detail::sne_plus_row_avx2(r);
      return;
    }
  }
#endif
  detail::row_gradient(Z, v, kernel, w.gu.data(), w.gv.data(), w.ok.data(), w.wu.data(),
                       w.wv.data());
  const T* __restrict gu = w.gu.data();
  const T* __restrict gv = w.gv.data();
  T* __restrict g = w.g.data();
  T* __restrict p = w.p.data();
  T* __restrict C = w.c.data();
  T* __restrict S = w.s.data();
  for (std::int64_t u = 0; u < n; ++u) {
    const T gx = fx * gu[u], gy = fy * gv[u];
    g[u] = gx * gx + gy * gy;
    p[u] = gu[u] * cu[u] + gv[u] * cv;
    C[u] = 0;
    S[u] = 0;
  }
  sqrt_row(g, n);
  const T* zc = Z.at(v, 0);
  for (int dv = -radius; dv <= radius; ++dv) {
    for (int du = -radius; du <= radius; ++du) {
      if (du == 0 && dv == 0) continue;
      accumulate_neighbour(Z.at(v + dv, du), zc, g, p, gu, gv, static_cast<T>(du),
                           static_cast<T>(dv), C, S, n);
    }
  }
  for (std::int64_t u = 0; u < n; ++u) S[u] *= T(-2);
  // R = |(C, S)| into nz (scratch), then the half angle.
  T* __restrict nx = w.nx.data();
  T* __restrict ny = w.ny.data();
  T* __restrict nz = w.nz.data();
  for (std::int64_t u = 0; u < n; ++u) nz[u] = C[u] * C[u] + S[u] * S[u];
  sqrt_row(nz, n);
  half_angle_normal(C, S, g, gu, gv, fx, fy, nx, ny, nz, p, n);
  sqrt_row(p, n);
  normalise_and_orient(nx, ny, nz, p, rx, ry, w.ok.data(), n);
  interleave3(nx, ny, nz, out_row, n);
}

template <typename T>
void estimate_impl(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                   Method method, Kernel kernel, int radius, int num_threads, float* out) {
  if (method == Method::InverseDepthFit) {
    detail::inverse_depth_fit(depth, rows, cols, K, radius, num_threads, out);
    return;
  }
  // Column constants in T, computed from the exact (double) intrinsics.
  std::vector<T> cu(cols + kSlack), rx(cols + kSlack);  // zeros past the row: see RowScratch
  for (std::int64_t u = 0; u < cols; ++u) {
    cu[u] = static_cast<T>(static_cast<double>(u) - K.u0);
    rx[u] = static_cast<T>((static_cast<double>(u) - K.u0) / K.fx);
  }
  // Jobs of whole rows, sized by the work per row (window size and method)
  // so that a job takes a few hundred microseconds: long enough to pay for
  // padding its band (2 radius rows more than it outputs), short enough
  // that the caller never waits long for a helper's last job. The cut
  // depends on the shape, method and radius only; per-pixel results do not
  // depend on it at all.
  const std::int64_t per_row =
      cols * ((2 * radius + 1) * (2 * radius + 1) - 1) * (method == Method::SnePlus ? 1 : 4);
  const std::int64_t rows_per_job = std::max<std::int64_t>(1, std::min<std::int64_t>(64, 80000 / per_row));
  // One-thread ns per pixel and neighbour, measured on a 2020s x86-64 core
  // (SNE+: the SIMD row on a dense frame).
  const double ns = method == Method::SnePlus          ? 1.4
                    : method == Method::PlanePca       ? 70.0
                    : method == Method::ThreeF2NMedian ? 40.0
                                                       : 15.0;
  const double work_ms = 1e-6 * ns * static_cast<double>(rows) * static_cast<double>(cols) *
                         ((2 * radius + 1) * (2 * radius + 1) - 1);
  share_jobs(block_count(rows, rows_per_job), threads_for(num_threads, work_ms), [&](int k) {
    thread_local RowScratch<T> w;
    w.resize(cols);
    const Block b = block(k, rows, rows_per_job);
    detail::fill_padded_band(w.band, depth, rows, cols, radius, b.begin, b.end);
    const PaddedDepth<T>& Z = w.band;
    for (std::int64_t v = b.begin; v < b.end; ++v) {
      float* out_row = out + v * cols * 3;
      if (method == Method::PlanePca) {
        detail::row_plane_pca(Z, v, K, radius, out_row);
        continue;
      }
      if (method == Method::SnePlus) {
        row_sne_plus(Z, v, K, kernel, radius, cu.data(), rx.data(), w, out_row);
      } else {
        detail::row_gradient(Z, v, kernel, w.gu_d.data(), w.gv_d.data(), w.ok_d.data(),
                             w.wu_d.data(), w.wv_d.data());
        detail::row_signed_arc(Z, v, K, method, radius, w.gu_d.data(), w.gv_d.data(),
                               w.ok_d.data(), out_row);
      }
    }
  });
}

}  // namespace

void estimate(const float* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
              Method method, Kernel kernel, int radius, int num_threads, float* out) {
  estimate_impl(depth, rows, cols, K, method, kernel, radius, num_threads, out);
}

void estimate(const double* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
              Method method, Kernel kernel, int radius, int num_threads, float* out) {
  estimate_impl(depth, rows, cols, K, method, kernel, radius, num_threads, out);
}

}  // namespace normals
}  // namespace sneroadseg
