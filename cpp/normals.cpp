// SNE+ and the shared machinery of every normal estimator: padding, the
// inverse-depth gradient, row-parallel dispatch. See normals.hpp.
//
// Speed comes from the loop order of SNE+: for each neighbour offset, one
// pass over a whole image row accumulates that neighbour's candidate into
// per-pixel sums. The inner loop is contiguous and branch-free, so the
// compiler vectorises it even at the default (SSE2) target.
#include <cmath>
#include <limits>

#include "normals.hpp"
#include "normals_common.hpp"
#include "parallel.hpp"

namespace sneroadseg {
namespace normals {

bool parse_method(const std::string& name, Method* out) {
  if (name == "sne_plus") *out = Method::SnePlus;
  else if (name == "sne") *out = Method::Sne;
  else if (name == "three_f2n_mean") *out = Method::ThreeF2NMean;
  else if (name == "three_f2n_median") *out = Method::ThreeF2NMedian;
  else if (name == "plane_pca") *out = Method::PlanePca;
  else return false;
  return true;
}

bool parse_kernel(const std::string& name, Kernel* out) {
  if (name == "central") *out = Kernel::Central;
  else if (name == "sobel") *out = Kernel::Sobel;
  else if (name == "scharr") *out = Kernel::Scharr;
  else return false;
  return true;
}

namespace detail {

template <typename T>
PaddedDepth<T> pad_depth(const T* depth, std::int64_t rows, std::int64_t cols, std::int64_t pad,
                         int threads) {
  PaddedDepth<T> Z;
  Z.rows = rows;
  Z.cols = cols;
  Z.pad = pad;
  Z.stride = cols + 2 * pad;
  Z.z.assign(static_cast<std::size_t>((rows + 2 * pad) * Z.stride), T(0));
  T* base = Z.z.data();
  const T big = std::numeric_limits<T>::max();
#pragma omp parallel for schedule(static) num_threads(resolve_threads(threads))
  for (std::int64_t v = 0; v < rows; ++v) {
    const T* src = depth + v * cols;
    T* dst = base + (v + pad) * Z.stride + pad;
    for (std::int64_t u = 0; u < cols; ++u) {
      const T z = src[u];
      // NaN fails both comparisons, so it becomes 0 as well.
      dst[u] = (z > T(0) && z <= big) ? z : T(0);
    }
  }
  return Z;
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

// d(1/z)/ds along one line of three samples before/mid/after, spacing 1:
// central when both ends are valid, else one-sided against the middle,
// undefined when that is impossible. 1/b - 1/a is written (a - b) / (a b),
// which has no cancellation in float32.
template <typename T>
inline T line_derivative(T before, T mid, T after, bool* defined) {
  const bool vb = before > T(0), va = after > T(0), vm = mid > T(0);
  const bool both = vb && va;
  *defined = both || (vm && (vb || va));
  const T lo = vb ? before : mid;
  const T hi = va ? after : mid;
  const T d = (lo - hi) / (lo * hi);
  return both ? T(0.5) * d : d;
}

}  // namespace

template <typename T, typename G>
void row_gradient(const PaddedDepth<T>& Z, std::int64_t v, Kernel kernel, G* gu, G* gv,
                  std::uint8_t* ok) {
  const LineWeights lw = line_weights(kernel);
  const T* rows3[3] = {Z.at(v - 1, 0), Z.at(v, 0), Z.at(v + 1, 0)};
  for (std::int64_t u = 0; u < Z.cols; ++u) {
    G acc_u = 0, wsum_u = 0, acc_v = 0, wsum_v = 0;
    for (int l = 0; l < 3; ++l) {
      if (lw.w[l] == 0.0f) continue;
      bool def = false;
      // u-derivative along row v + l - 1.
      const G w = lw.w[l];
      const T* r = rows3[l] + u;
      const G du = line_derivative<G>(r[-1], r[0], r[1], &def);
      acc_u += def ? w * du : G(0);
      wsum_u += def ? w : G(0);
      // v-derivative along column u + l - 1.
      const std::int64_t c = u + l - 1;
      const G dv = line_derivative<G>(rows3[0][c], rows3[1][c], rows3[2][c], &def);
      acc_v += def ? w * dv : G(0);
      wsum_v += def ? w : G(0);
    }
    const bool good = rows3[1][u] > T(0) && wsum_u > G(0) && wsum_v > G(0);
    ok[u] = good ? 1 : 0;
    gu[u] = good ? acc_u / wsum_u : G(0);
    gv[u] = good ? acc_v / wsum_v : G(0);
  }
}

template PaddedDepth<float> pad_depth(const float*, std::int64_t, std::int64_t, std::int64_t, int);
template PaddedDepth<double> pad_depth(const double*, std::int64_t, std::int64_t, std::int64_t,
                                       int);
template void row_gradient(const PaddedDepth<float>&, std::int64_t, Kernel, float*, float*,
                           std::uint8_t*);
template void row_gradient(const PaddedDepth<float>&, std::int64_t, Kernel, double*, double*,
                           std::uint8_t*);
template void row_gradient(const PaddedDepth<double>&, std::int64_t, Kernel, double*, double*,
                           std::uint8_t*);

}  // namespace detail

namespace {

using detail::PaddedDepth;

// Per-thread scratch of one image row, allocated once per thread per call.
template <typename T>
struct RowScratch {
  std::vector<T> gu, gv, g, p, c, s;
  std::vector<double> gu_d, gv_d;  // the baselines' gradient, always double
  std::vector<std::uint8_t> ok;
  explicit RowScratch(std::int64_t n)
      : gu(n), gv(n), g(n), p(n), c(n), s(n), gu_d(n), gv_d(n), ok(n) {}
};

// SNE+ for one row. For neighbour i of pixel q, with d_i = p_i - q,
//   a_i = g dz_i,  b_i = -(gx dx_i + gy dy_i),  |m_i|^2 = a_i^2 + b_i^2,
// the candidate's inclination theta_i has (sin, cos) ~ (a_i, b_i). The
// objective sum cos^2(t - theta_i) is maximised by 2t = arg(sum e^{2 i theta_i}),
// so only C = sum (b^2 - a^2)/|m|^2 and S = sum 2ab/|m|^2 are needed: one
// division per candidate and no trigonometry.
// Because gx = fx Gu and dx = ((u - u0) dz + du zn) / fx, fx cancels:
//   b_i = -(dz_i (Gu (u - u0) + Gv (v - v0)) + zn_i (Gu du + Gv dv)).
template <typename T>
void row_sne_plus(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, int radius,
                  const T* cu, const T* rx, RowScratch<T>& w, float* out_row) {
  const std::int64_t n = Z.cols;
  const T cv = static_cast<T>(static_cast<double>(v) - K.v0);
  const T ry = static_cast<T>((static_cast<double>(v) - K.v0) / K.fy);
  const T fx = static_cast<T>(K.fx), fy = static_cast<T>(K.fy);
  T* __restrict gu = w.gu.data();
  T* __restrict gv = w.gv.data();
  T* __restrict g = w.g.data();
  T* __restrict p = w.p.data();
  T* __restrict C = w.c.data();
  T* __restrict S = w.s.data();
  for (std::int64_t u = 0; u < n; ++u) {
    const T gx = fx * gu[u], gy = fy * gv[u];
    g[u] = std::sqrt(gx * gx + gy * gy);
    p[u] = gu[u] * cu[u] + gv[u] * cv;
    C[u] = 0;
    S[u] = 0;
  }
  const T* __restrict zc = Z.at(v, 0);
  for (int dv = -radius; dv <= radius; ++dv) {
    for (int du = -radius; du <= radius; ++du) {
      if (du == 0 && dv == 0) continue;
      const T* __restrict zr = Z.at(v + dv, du);
      const T fdu = static_cast<T>(du), fdv = static_cast<T>(dv);
      for (std::int64_t u = 0; u < n; ++u) {
        const T zn = zr[u];
        const T dz = zn - zc[u];
        const T a = g[u] * dz;
        const T b = -(dz * p[u] + zn * (gu[u] * fdu + gv[u] * fdv));
        const T aa = a * a, bb = b * b;
        const T m2 = aa + bb;
        // An invalid neighbour or |m_i| = 0 carries no information.
        // The weight w is 1 or 0 and multiplies instead of selecting: GCC
        // does not if-convert float selects without -fno-trapping-math, and
        // this form vectorises under the default flags. When w = 0 the
        // denominator is >= 1, so the discarded term is finite.
        const T w = static_cast<T>((zn > T(0)) & (m2 > T(0)));
        const T inv = T(1) / (m2 + (T(1) - w));
        C[u] += w * ((bb - aa) * inv);
        S[u] += w * (T(2) * a * b * inv);
      }
    }
  }
  const std::uint8_t* ok = w.ok.data();
  for (std::int64_t u = 0; u < n; ++u) {
    T nx, ny, nz;
    if (g[u] == T(0)) {
      // Flat inverse depth: phi is undefined, the normal is the z axis.
      nx = 0;
      ny = 0;
      nz = 1;
    } else {
      // (cos t, sin t) ~ (pc, ps): half the angle of (C, S), written so that
      // neither branch cancels.
      const T R = std::sqrt(C[u] * C[u] + S[u] * S[u]);
      T pc, ps;
      if (R == T(0)) {
        pc = 1;  // atan2(0, 0) = 0: t = 0
        ps = 0;
      } else if (C[u] >= T(0)) {
        pc = R + C[u];
        ps = S[u];
      } else {
        pc = S[u];
        ps = R - C[u];
      }
      // n = (sin t cos phi, sin t sin phi, cos t), scaled by g |(pc, ps)|.
      nx = ps * (fx * gu[u]);
      ny = ps * (fy * gv[u]);
      nz = pc * g[u];
    }
    const T len = std::sqrt(nx * nx + ny * ny + nz * nz);
    nx /= len;
    ny /= len;
    nz /= len;
    detail::orient(nx, ny, nz, rx[u], ry);
    const bool good = ok[u] && std::isfinite(nx) && std::isfinite(ny) && std::isfinite(nz);
    out_row[3 * u + 0] = good ? static_cast<float>(nx) : 0.0f;
    out_row[3 * u + 1] = good ? static_cast<float>(ny) : 0.0f;
    out_row[3 * u + 2] = good ? static_cast<float>(nz) : 0.0f;
  }
}

template <typename T>
void estimate_impl(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                   Method method, Kernel kernel, int radius, int num_threads, float* out) {
  const int threads = resolve_threads(num_threads);
  const PaddedDepth<T> Z = detail::pad_depth(depth, rows, cols, radius, threads);
  // Column constants in T, computed from the exact (double) intrinsics.
  std::vector<T> cu(cols), rx(cols);
  for (std::int64_t u = 0; u < cols; ++u) {
    cu[u] = static_cast<T>(static_cast<double>(u) - K.u0);
    rx[u] = static_cast<T>((static_cast<double>(u) - K.u0) / K.fx);
  }
#pragma omp parallel num_threads(threads)
  {
    RowScratch<T> w(cols);
#pragma omp for schedule(static)
    for (std::int64_t v = 0; v < rows; ++v) {
      float* out_row = out + v * cols * 3;
      if (method == Method::PlanePca) {
        detail::row_plane_pca(Z, v, K, radius, out_row);
        continue;
      }
      if (method == Method::SnePlus) {
        detail::row_gradient(Z, v, kernel, w.gu.data(), w.gv.data(), w.ok.data());
        row_sne_plus(Z, v, K, radius, cu.data(), rx.data(), w, out_row);
      } else {
        detail::row_gradient(Z, v, kernel, w.gu_d.data(), w.gv_d.data(), w.ok.data());
        detail::row_signed_arc(Z, v, K, method, radius, w.gu_d.data(), w.gv_d.data(),
                               w.ok.data(), out_row);
      }
    }
  }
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
