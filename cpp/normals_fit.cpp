// The inverse-depth plane fit ("inverse_depth_fit"): a least-squares plane
// of w = 1/z over image coordinates in a (2r+1)^2 window, with the window
// chosen per pixel so that it does not straddle a depth edge. See
// docs/normals.md for the mathematics and the reasons.
//
// Why inverse depth: on any plane n . X + d = 0, 1/z = a u + b v + c exactly,
// so an ordinary least-squares fit is exact on planes, linear in the data and
// built from window sums. Window sums are sliding sums (add the sample that
// enters, subtract the one that leaves), so the cost per pixel does not grow
// with the radius.
//
// Determinism: the sliding sums restart (a direct sum) at fixed columns
// (every kColBlock) and rows (every kRowBlock), and the work is split on those
// same blocks, so every value is computed by the same operations whatever the
// thread count. The NumPy reference performs the very same operations in the
// same order and so gives the same bits. The restarts also stop a huge sample
// (depth near 0) from leaving a rounding residue in the sums of a whole row.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "clones.hpp"
#include "normals_common.hpp"
#include "parallel.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {

namespace {

constexpr std::int64_t kRowBlock = 64;   // vertical restarts; the parallel unit
constexpr std::int64_t kColBlock = 64;   // horizontal restarts
constexpr std::int64_t kTileCols = 64;   // a multiple of kColBlock; keeps a tile in L2

// The six horizontal window sums of one row and the ten 2-D moments.
enum H { HbM, HrM, HqM, HbW, HrW, HbWW, kH };
enum M { N, SU, SUU, SV, SUV, SVV, SW, SWU, SWV, SWW, kM };

// Horizontal sums of kGroup rows at once, on a tile transposed to [column][row]
// so that the rows are the vector lanes (the sums along a row are a chain of
// dependent additions; independent rows hide its latency). x is the tile,
// x[c * kGroup + j] = w of row j at column c0 - r + c. Columns [c0, c1) of the
// image; h[j * kH + p][k] receives plane p of row j at column c0 + k.
// Box S = sum x, ramp R = sum i x, quad Q = sum i^2 x over i = -r..r; the
// updates are R' = R - S' + (r+1) x_in + r x_out and
// Q' = Q - 2 R' - S' + (r+1)^2 x_in - r^2 x_out.
constexpr int kGroup = 8;

SNEROADSEG_CLONES
void horizontal_group(const double* __restrict x, std::int64_t c0, std::int64_t c1, int r,
                      double* const* h) {
  const double r1 = r + 1, rr = r, r1sq = double(r + 1) * (r + 1), rsq = double(r) * r;
  double sm[kGroup], rm[kGroup], qm[kGroup], sw[kGroup], rw[kGroup], sww[kGroup];
  for (std::int64_t c = c0; c < c1; ++c) {
    const std::int64_t k = c - c0;
    const double* centre = x + (k + r) * kGroup;
    if (c % kColBlock == 0) {
      for (int j = 0; j < kGroup; ++j) sm[j] = rm[j] = qm[j] = sw[j] = rw[j] = sww[j] = 0.0;
      for (int i = -r; i <= r; ++i) {
        const double di = i, dii = double(i * i);
        const double* xs = centre + i * kGroup;
        for (int j = 0; j < kGroup; ++j) {
          const double xv = xs[j];
          const double m = xv > 0 ? 1.0 : 0.0;
          sm[j] = sm[j] + m;
          rm[j] = rm[j] + di * m;
          qm[j] = qm[j] + dii * m;
          sw[j] = sw[j] + xv;
          rw[j] = rw[j] + di * xv;
          sww[j] = sww[j] + xv * xv;
        }
      }
    } else {
      const double* xin = centre + r * kGroup;
      const double* xout = centre - (r + 1) * kGroup;
      for (int j = 0; j < kGroup; ++j) {
        const double xi = xin[j], xo = xout[j];
        const double mi = xi > 0 ? 1.0 : 0.0, mo = xo > 0 ? 1.0 : 0.0;
        sm[j] = (sm[j] + mi) - mo;
        rm[j] = ((rm[j] - sm[j]) + r1 * mi) + rr * mo;
        qm[j] = (((qm[j] - 2.0 * rm[j]) - sm[j]) + r1sq * mi) - rsq * mo;
        sw[j] = (sw[j] + xi) - xo;
        rw[j] = ((rw[j] - sw[j]) + r1 * xi) + rr * xo;
        sww[j] = (sww[j] + xi * xi) - xo * xo;
      }
    }
    for (int j = 0; j < kGroup; ++j) {
      double* const* hj = h + j * kH;
      hj[HbM][k] = sm[j];
      hj[HrM][k] = rm[j];
      hj[HqM][k] = qm[j];
      hj[HbW][k] = sw[j];
      hj[HrW][k] = rw[j];
      hj[HbWW][k] = sww[j];
    }
  }
}

// The mask sums of a window row in which every sample has depth: box
// 2r + 1, ramp 0, quad sum i^2 (i = -r .. r). The sliding and direct sums
// compute these small integers exactly (and the zero ramp as +0: no term is
// -0 once added to the +0 they start from), so writing them is the same
// bits as summing them.
struct MaskConstants {
  double box, quad;
};
inline MaskConstants masks_full(int r) {
  return {2.0 * r + 1.0, static_cast<double>(r) * (r + 1) * (2 * r + 1) / 3.0};
}

#if defined(SNEROADSEG_AVX2_PATHS)
// horizontal_group for four rows (lanes j0 .. j0 + 3 of the tile) in AVX2:
// the same operations in the same order, so the same bits. Four columns of
// results are transposed in registers (4 x 4 blocks) so that each output row
// gets whole-vector stores instead of one scalar store per value.
__attribute__((target("avx2"))) inline void flush_quad(const double (*buf)[4][4],
                                                      double* const* h, std::int64_t k0,
                                                      int cols, int p0) {
  for (int p = p0; p < kH; ++p) {
    const __m256d a = _mm256_load_pd(buf[p][0]), b = _mm256_load_pd(buf[p][1]);
    const __m256d c = _mm256_load_pd(buf[p][2]), d = _mm256_load_pd(buf[p][3]);
    const __m256d t0 = _mm256_unpacklo_pd(a, b), t1 = _mm256_unpackhi_pd(a, b);
    const __m256d t2 = _mm256_unpacklo_pd(c, d), t3 = _mm256_unpackhi_pd(c, d);
    const __m256d o[4] = {_mm256_permute2f128_pd(t0, t2, 0x20), _mm256_permute2f128_pd(t1, t3, 0x20),
                          _mm256_permute2f128_pd(t0, t2, 0x31), _mm256_permute2f128_pd(t1, t3, 0x31)};
    for (int j = 0; j < 4; ++j) {
      double* dst = h[j * kH + p] + k0;
      if (cols == 4) {
        _mm256_storeu_pd(dst, o[j]);
      } else {
        alignas(32) double tmp[4];
        _mm256_store_pd(tmp, o[j]);
        for (int q = 0; q < cols; ++q) dst[q] = tmp[q];
      }
    }
  }
}

// kMasks false: every sample of the tile has depth, so the mask sums are the
// constants of a full window (masks_full); only the three sums of w run.
template <bool kMasks>
__attribute__((target("avx2"))) void horizontal_quad_avx2(const double* __restrict x,
                                                          std::int64_t c0, std::int64_t c1, int r,
                                                          int j0, double* const* h) {
  const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
  const __m256d r1 = _mm256_set1_pd(r + 1), rr = _mm256_set1_pd(r);
  const __m256d r1sq = _mm256_set1_pd(double(r + 1) * (r + 1)), rsq = _mm256_set1_pd(double(r) * r);
  const __m256d two = _mm256_set1_pd(2.0);
  __m256d sm = zero, rm = zero, qm = zero, sw = zero, rw = zero, sww = zero;
  alignas(32) double buf[kH][4][4];  // [plane][column in the quad][row]
  for (std::int64_t c = c0; c < c1; ++c) {
    const std::int64_t k = c - c0;
    const double* centre = x + (k + r) * kGroup + j0;
    if (c % kColBlock == 0) {
      sm = rm = qm = sw = rw = sww = zero;
      for (int i = -r; i <= r; ++i) {
        const __m256d di = _mm256_set1_pd(i), dii = _mm256_set1_pd(double(i * i));
        const __m256d xv = _mm256_loadu_pd(centre + i * kGroup);
        if (kMasks) {
          const __m256d m = _mm256_and_pd(_mm256_cmp_pd(xv, zero, _CMP_GT_OQ), one);
          sm = _mm256_add_pd(sm, m);
          rm = _mm256_add_pd(rm, _mm256_mul_pd(di, m));
          qm = _mm256_add_pd(qm, _mm256_mul_pd(dii, m));
        }
        sw = _mm256_add_pd(sw, xv);
        rw = _mm256_add_pd(rw, _mm256_mul_pd(di, xv));
        sww = _mm256_add_pd(sww, _mm256_mul_pd(xv, xv));
      }
    } else {
      const __m256d xi = _mm256_loadu_pd(centre + r * kGroup);
      const __m256d xo = _mm256_loadu_pd(centre - (r + 1) * kGroup);
      if (kMasks) {
        const __m256d mi = _mm256_and_pd(_mm256_cmp_pd(xi, zero, _CMP_GT_OQ), one);
        const __m256d mo = _mm256_and_pd(_mm256_cmp_pd(xo, zero, _CMP_GT_OQ), one);
        sm = _mm256_sub_pd(_mm256_add_pd(sm, mi), mo);
        rm = _mm256_add_pd(_mm256_add_pd(_mm256_sub_pd(rm, sm), _mm256_mul_pd(r1, mi)),
                           _mm256_mul_pd(rr, mo));
        qm = _mm256_sub_pd(_mm256_add_pd(_mm256_sub_pd(_mm256_sub_pd(qm, _mm256_mul_pd(two, rm)), sm),
                                         _mm256_mul_pd(r1sq, mi)),
                           _mm256_mul_pd(rsq, mo));
      }
      sw = _mm256_sub_pd(_mm256_add_pd(sw, xi), xo);
      rw = _mm256_add_pd(_mm256_add_pd(_mm256_sub_pd(rw, sw), _mm256_mul_pd(r1, xi)), _mm256_mul_pd(rr, xo));
      sww = _mm256_sub_pd(_mm256_add_pd(sww, _mm256_mul_pd(xi, xi)), _mm256_mul_pd(xo, xo));
    }
    const int q = static_cast<int>(k & 3);
    if (kMasks) {
      _mm256_store_pd(buf[HbM][q], sm);
      _mm256_store_pd(buf[HrM][q], rm);
      _mm256_store_pd(buf[HqM][q], qm);
    }
    _mm256_store_pd(buf[HbW][q], sw);
    _mm256_store_pd(buf[HrW][q], rw);
    _mm256_store_pd(buf[HbWW][q], sww);
    if (q == 3) flush_quad(buf, h, k - 3, 4, kMasks ? 0 : HbW);
  }
  const std::int64_t n = c1 - c0;
  if (n & 3) flush_quad(buf, h, n & ~std::int64_t(3), static_cast<int>(n & 3), kMasks ? 0 : HbW);
  if (!kMasks) {
    const MaskConstants k = masks_full(r);
    for (int j = 0; j < 4; ++j) {
      std::fill(h[j * kH + HbM], h[j * kH + HbM] + n, k.box);
      std::fill(h[j * kH + HrM], h[j * kH + HrM] + n, 0.0);
      std::fill(h[j * kH + HqM], h[j * kH + HqM] + n, k.quad);
    }
  }
}
#endif

// Horizontal sums of one group of tile rows: AVX2 where the CPU has it.
// full: every sample of the tile has depth (the AVX2 path then writes the
// mask sums as constants; the plain path sums them anyway).
void horizontal(const double* x, std::int64_t c0, std::int64_t c1, int r, double* const* h,
                bool full) {
#if defined(SNEROADSEG_AVX2_PATHS)
  if (cpu_has_avx2()) {
    static_assert(kGroup == 8, "two quads of rows per group");
    auto quad = full ? horizontal_quad_avx2<false> : horizontal_quad_avx2<true>;
    quad(x, c0, c1, r, 0, h);
    quad(x, c0, c1, r, 4, h + 4 * kH);
    return;
  }
#endif
  (void)full;
  horizontal_group(x, c0, c1, r, h);
}

// Vertical sums of the horizontal sums: row j of plane p is hrow(j)[p]. The
// same box / ramp / quad updates as horizontal(), vectorised across columns.
struct Vertical {
  std::int64_t n = 0;
  std::vector<double> s[kM];
  explicit Vertical(std::int64_t cols) : n(cols) {
    for (auto& x : s) x.assign(static_cast<std::size_t>(cols), 0.0);
  }
};

// The ten moment rows are taken into named __restrict locals on purpose: with
// pointers read from an array inside the loop GCC 12 vectorises nothing.
SNEROADSEG_CLONES
void vertical_direct(double* const* const* hrows, int r, std::int64_t n, double* const* s) {
  double* __restrict sn = s[N];
  double* __restrict su = s[SU];
  double* __restrict suu = s[SUU];
  double* __restrict sv = s[SV];
  double* __restrict suv = s[SUV];
  double* __restrict svv = s[SVV];
  double* __restrict sw = s[SW];
  double* __restrict swu = s[SWU];
  double* __restrict swv = s[SWV];
  double* __restrict sww = s[SWW];
  for (int p = 0; p < kM; ++p) std::fill(s[p], s[p] + n, 0.0);
  for (int i = -r; i <= r; ++i) {
    double* const* h = hrows[i + r];
    const double* __restrict bm = h[HbM];
    const double* __restrict rm = h[HrM];
    const double* __restrict qm = h[HqM];
    const double* __restrict bw = h[HbW];
    const double* __restrict rw = h[HrW];
    const double* __restrict bww = h[HbWW];
    const double di = i, dii = double(i * i);
    for (std::int64_t k = 0; k < n; ++k) {
      sn[k] = sn[k] + bm[k];
      su[k] = su[k] + rm[k];
      suu[k] = suu[k] + qm[k];
      sv[k] = sv[k] + di * bm[k];
      suv[k] = suv[k] + di * rm[k];
      svv[k] = svv[k] + dii * bm[k];
      sw[k] = sw[k] + bw[k];
      swu[k] = swu[k] + rw[k];
      swv[k] = swv[k] + di * bw[k];
      sww[k] = sww[k] + bww[k];
    }
  }
}

SNEROADSEG_CLONES
void vertical_slide(double* const* in, double* const* out, int r, std::int64_t n,
                    double* const* s) {
  const double r1 = r + 1, rr = r, r1sq = double(r + 1) * (r + 1), rsq = double(r) * r;
  double* __restrict sn = s[N];
  double* __restrict su = s[SU];
  double* __restrict suu = s[SUU];
  double* __restrict sv = s[SV];
  double* __restrict suv = s[SUV];
  double* __restrict svv = s[SVV];
  double* __restrict sw = s[SW];
  double* __restrict swu = s[SWU];
  double* __restrict swv = s[SWV];
  double* __restrict sww = s[SWW];
  const double* __restrict bmi = in[HbM];
  const double* __restrict bmo = out[HbM];
  const double* __restrict rmi = in[HrM];
  const double* __restrict rmo = out[HrM];
  const double* __restrict qmi = in[HqM];
  const double* __restrict qmo = out[HqM];
  const double* __restrict bwi = in[HbW];
  const double* __restrict bwo = out[HbW];
  const double* __restrict rwi = in[HrW];
  const double* __restrict rwo = out[HrW];
  const double* __restrict bwwi = in[HbWW];
  const double* __restrict bwwo = out[HbWW];
  for (std::int64_t k = 0; k < n; ++k) {
    const double bi = bmi[k], bo = bmo[k];
    const double nn = (sn[k] + bi) - bo;
    const double uu = (su[k] + rmi[k]) - rmo[k];
    sn[k] = nn;
    su[k] = uu;
    suu[k] = (suu[k] + qmi[k]) - qmo[k];
    const double vv = ((sv[k] - nn) + r1 * bi) + rr * bo;
    sv[k] = vv;
    svv[k] = (((svv[k] - 2.0 * vv) - nn) + r1sq * bi) - rsq * bo;
    suv[k] = ((suv[k] - uu) + r1 * rmi[k]) + rr * rmo[k];
    const double wi = bwi[k], wo = bwo[k];
    const double ww = (sw[k] + wi) - wo;
    sw[k] = ww;
    swu[k] = (swu[k] + rwi[k]) - rwo[k];
    swv[k] = ((swv[k] - ww) + r1 * wi) + rr * wo;
    sww[k] = (sww[k] + bwwi[k]) - bwwo[k];
  }
}

#if defined(SNEROADSEG_AVX2_PATHS)
__attribute__((target("avx2"))) inline __m256d L(const double* p) { return _mm256_loadu_pd(p); }

// vertical_slide in AVX2, four columns at a time: the same operations in
// the same order (GCC does not vectorise the plain loop: 22 streams). kMasks
// false: every window of the tile is full, its six mask moments are the
// constants already in s (sliding would leave them unchanged), and only the
// four moments of w slide.
template <bool kMasks>
__attribute__((target("avx2"))) void vertical_slide_avx2(double* const* in, double* const* out,
                                                         int r, std::int64_t n, double* const* s) {
  const __m256d r1 = _mm256_set1_pd(r + 1), rr = _mm256_set1_pd(r);
  const __m256d r1sq = _mm256_set1_pd(double(r + 1) * (r + 1)), rsq = _mm256_set1_pd(double(r) * r);
  const __m256d two = _mm256_set1_pd(2.0);
  std::int64_t k = 0;
  for (; k + 4 <= n; k += 4) {
    if (kMasks) {
      const __m256d bi = L(in[HbM] + k), bo = L(out[HbM] + k);
      const __m256d rmi = L(in[HrM] + k), rmo = L(out[HrM] + k);
      const __m256d nn = _mm256_sub_pd(_mm256_add_pd(L(s[N] + k), bi), bo);
      const __m256d uu = _mm256_sub_pd(_mm256_add_pd(L(s[SU] + k), rmi), rmo);
      _mm256_storeu_pd(s[N] + k, nn);
      _mm256_storeu_pd(s[SU] + k, uu);
      _mm256_storeu_pd(s[SUU] + k, _mm256_sub_pd(_mm256_add_pd(L(s[SUU] + k), L(in[HqM] + k)), L(out[HqM] + k)));
      const __m256d vv = _mm256_add_pd(_mm256_add_pd(_mm256_sub_pd(L(s[SV] + k), nn), _mm256_mul_pd(r1, bi)),
                                       _mm256_mul_pd(rr, bo));
      _mm256_storeu_pd(s[SV] + k, vv);
      _mm256_storeu_pd(s[SVV] + k,
                       _mm256_sub_pd(_mm256_add_pd(_mm256_sub_pd(_mm256_sub_pd(L(s[SVV] + k), _mm256_mul_pd(two, vv)), nn),
                                                   _mm256_mul_pd(r1sq, bi)),
                                     _mm256_mul_pd(rsq, bo)));
      _mm256_storeu_pd(s[SUV] + k, _mm256_add_pd(_mm256_add_pd(_mm256_sub_pd(L(s[SUV] + k), uu), _mm256_mul_pd(r1, rmi)),
                                                 _mm256_mul_pd(rr, rmo)));
    }
    const __m256d wi = L(in[HbW] + k), wo = L(out[HbW] + k);
    const __m256d ww = _mm256_sub_pd(_mm256_add_pd(L(s[SW] + k), wi), wo);
    _mm256_storeu_pd(s[SW] + k, ww);
    _mm256_storeu_pd(s[SWU] + k, _mm256_sub_pd(_mm256_add_pd(L(s[SWU] + k), L(in[HrW] + k)), L(out[HrW] + k)));
    _mm256_storeu_pd(s[SWV] + k, _mm256_add_pd(_mm256_add_pd(_mm256_sub_pd(L(s[SWV] + k), ww), _mm256_mul_pd(r1, wi)),
                                               _mm256_mul_pd(rr, wo)));
    _mm256_storeu_pd(s[SWW] + k, _mm256_sub_pd(_mm256_add_pd(L(s[SWW] + k), L(in[HbWW] + k)), L(out[HbWW] + k)));
  }
  if (k < n) {
    double* tail_s[kM];
    double* const* tin = in;
    double* const* tout = out;
    double* ti[kH];
    double* to[kH];
    for (int p = 0; p < kM; ++p) tail_s[p] = s[p] + k;
    for (int p = 0; p < kH; ++p) {
      ti[p] = tin[p] + k;
      to[p] = tout[p] + k;
    }
    vertical_slide(ti, to, r, n - k, tail_s);
  }
}
#endif

// One row down: AVX2 where the CPU has it.
// full: every window of the tile is full (see vertical_slide_avx2).
void slide(double* const* in, double* const* out, int r, std::int64_t n, double* const* s,
           bool full) {
#if defined(SNEROADSEG_AVX2_PATHS)
  if (cpu_has_avx2()) {
    (full ? vertical_slide_avx2<false> : vertical_slide_avx2<true>)(in, out, r, n, s);
    return;
  }
#endif
  (void)full;
  vertical_slide(in, out, r, n, s);
}

// The planes of n windows of one row (moments s[p][k]): unit normals (not
// yet oriented) into nrm[k], nrm[ps + k], nrm[2 ps + k] (planes, so that pass
// 2 loads four neighbouring windows' components without a transpose), the
// length of (a fx, b fy, c + a u0 + b v0) into nrm[3 ps + k] (the plane
// predicts w = len * n . (rx, ry, 1)), and the unbiased relative residual
// rho^2 = SSR / ((n - 3) wbar^2) into rho2[k] (+inf for n = 3, NaN where the
// valid pixels are collinear or fewer than three: no fit). cu[k] = c - u0 of
// each window centre, rv = v - v0. With kTol, also the pixel-on-plane
// tolerance of each window (kInlierFactor rho + kNoiseFloor, see choose())
// into tol[k]: pass 2 tests up to nine windows per pixel against it, and a
// square root there costs more than here, where it vectorises. Branch-free,
// so that it vectorises.
template <bool kTol>
__attribute__((always_inline)) inline void fit_row_body(
    double* const* s, const double* __restrict cu, double rv, double fx, double fy,
    std::int64_t count, float* __restrict nrm, std::int64_t ps, float* __restrict rho2,
    double* __restrict tol) {
  constexpr double kSnap = 1e-10;  // sliding-sum residues (~1e-16): an exact wall gives an exact axis
  constexpr double kInf = std::numeric_limits<double>::infinity();
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  constexpr double kMax = std::numeric_limits<double>::max();
  const double* __restrict mn = s[N];
  const double* __restrict msu = s[SU];
  const double* __restrict msv = s[SV];
  const double* __restrict msw = s[SW];
  const double* __restrict msuu = s[SUU];
  const double* __restrict msuv = s[SUV];
  const double* __restrict msvv = s[SVV];
  const double* __restrict mswu = s[SWU];
  const double* __restrict mswv = s[SWV];
  const double* __restrict msww = s[SWW];
  for (std::int64_t k = 0; k < count; ++k) {
    const double n = mn[k], su = msu[k], sv = msv[k], sw = msw[k];
    // The pixel moments are small integers: A, B, C and det are exact.
    const double A = n * msuu[k] - su * su;
    const double B = n * msuv[k] - su * sv;
    const double C = n * msvv[k] - sv * sv;
    const double det = A * C - B * B;
    const double Fu = n * mswu[k] - su * sw;
    const double Fv = n * mswv[k] - sv * sw;
    // Reciprocals, then products: four divisions instead of nine.
    const double idet = 1.0 / det, in = 1.0 / n;
    const double a = (C * Fu - B * Fv) * idet;
    const double b = (A * Fv - B * Fu) * idet;
    const double nx = a * fx;
    const double ny = b * fy;
    const double nz = (sw * in - a * (cu[k] + su * in)) - b * (rv + sv * in);
    const double len = std::sqrt(nx * nx + ny * ny + nz * nz);
    const bool ok = det > 0 && len > 0 && len <= kMax;
    const double il = 1.0 / len;
    double x = nx * il, y = ny * il, z = nz * il;
    x = std::fabs(x) < kSnap ? 0.0 : x;
    y = std::fabs(y) < kSnap ? 0.0 : y;
    z = std::fabs(z) < kSnap ? 0.0 : z;
    nrm[k] = ok ? static_cast<float>(x) : 0.0f;
    nrm[ps + k] = ok ? static_cast<float>(y) : 0.0f;
    nrm[2 * ps + k] = ok ? static_cast<float>(z) : 0.0f;
    nrm[3 * ps + k] = ok ? static_cast<float>(len) : 0.0f;
    const double nssr = (n * msww[k] - sw * sw) - (a * Fu + b * Fv);
    const float q = static_cast<float>((nssr * n) / ((n - 3.0) * (sw * sw)));
    const float rho = n > 3 ? (q == q ? q : static_cast<float>(kInf)) : static_cast<float>(kInf);
    const float out = ok ? rho : static_cast<float>(kNaN);
    rho2[k] = out;
    // The square root in single precision (rho^2 is a float): a quarter of the
    // double one's cost, and the solve is bound by the divider.
    if (kTol) tol[k] = kInlierFactor * static_cast<double>(std::sqrt(out)) + kNoiseFloor;
  }
}

SNEROADSEG_CLONES
void fit_row(double* const* s, const double* cu, double rv, double fx, double fy,
             std::int64_t count, float* nrm, std::int64_t ps, float* rho2) {
  fit_row_body<false>(s, cu, rv, fx, fy, count, nrm, ps, rho2, nullptr);
}

SNEROADSEG_CLONES
void fit_row_tol(double* const* s, const double* cu, double rv, double fx, double fy,
                 std::int64_t count, float* nrm, std::int64_t ps, float* rho2, double* tol) {
  fit_row_body<true>(s, cu, rv, fx, fy, count, nrm, ps, rho2, tol);
}

// A window without depth has no fit, and no pass reads it: every window
// that pass 2 looks at for a pixel (centred on it or shifted by the radius)
// holds that pixel, so it has depth. Such windows are neither computed nor
// written; their entries in the buffers keep whatever an earlier call left.

// w = 1/z of one row, 0 where there is no valid depth. Valid depth spans
// 1e-150 .. 1e150 m, so that w^2 stays finite and normal.
template <typename T>
SNEROADSEG_CLONES void inverse_row(const T* __restrict z, std::int64_t n, double* __restrict w) {
  for (std::int64_t c = 0; c < n; ++c) {
    const double d = static_cast<double>(z[c]);
    const bool ok = d >= 1e-150 && d <= 1e150;
    w[c] = ok ? 1.0 / (ok ? d : 1.0) : 0.0;
  }
}

struct FitBuffers {
  std::vector<double> w, tol;
  std::vector<float> n, r, n1, r1, m;
  std::vector<std::int64_t> lo, hi;
  std::vector<unsigned char> state;  // pass 2's progress per pixel (AVX2, R > 1)
};

// w = 1/z of the image in a zero frame of `pad` pixels, and per row the
// first and last column with depth (lo > hi: none). Real depth leaves whole
// bands of rows empty (above the LiDAR's top beam, a third of the image or
// more); a window of empty rows has no fit, and pass 1 writes that without
// computing it.
struct Inverse {
  const double* w;
  std::int64_t stride, pad, rows;
  const std::int64_t* lo;
  const std::int64_t* hi;
  const double* at(std::int64_t v, std::int64_t c) const { return w + (v + pad) * stride + (c + pad); }
  // Row v (any integer) has no depth in columns c_from .. c_to.
  bool empty(std::int64_t v, std::int64_t c_from, std::int64_t c_to) const {
    return v < 0 || v >= rows || hi[v] < c_from || lo[v] > c_to;
  }
};

// Radius 1: every sum is a direct sum (the restart rule with blocks of one
// pixel), computed across whole rows so that it vectorises in the image's
// own layout. x points at column 0 of a padded row (x[-1], x[cols] readable).
// One sum per loop: GCC 12 vectorises none of these loops once a second
// store joins the body (with the pointers taken from arrays), one store each
// it vectorises; the data of a row stays in L1/L2 between the loops.
SNEROADSEG_CLONES
void direct3(const double* __restrict a, const double* __restrict b, const double* __restrict d,
             double ca, double cb, double cd, std::int64_t n, double* __restrict out) {
  for (std::int64_t k = 0; k < n; ++k) out[k] = ((0.0 + ca * a[k]) + cb * b[k]) + cd * d[k];
}

SNEROADSEG_CLONES
void direct3_mask(const double* __restrict x, double ca, double cb, double cd, std::int64_t n,
                  double* __restrict out) {
  for (std::int64_t k = 0; k < n; ++k) {
    const double ma = x[k - 1] > 0 ? 1.0 : 0.0, mb = x[k] > 0 ? 1.0 : 0.0, md = x[k + 1] > 0 ? 1.0 : 0.0;
    out[k] = ((0.0 + ca * ma) + cb * mb) + cd * md;
  }
}

SNEROADSEG_CLONES
void direct3_square(const double* __restrict x, std::int64_t n, double* __restrict out) {
  for (std::int64_t k = 0; k < n; ++k) out[k] = ((0.0 + x[k - 1] * x[k - 1]) + x[k] * x[k]) + x[k + 1] * x[k + 1];
}

// Radius 1: every sum is a direct sum (the restart rule with blocks of one
// pixel, written out: 0 + c_-1 x_-1 + c_0 x_0 + c_1 x_1), over whole rows in
// the image's own layout. x points at column 0 of a padded row.
void horizontal_r1(const double* x, std::int64_t cols, double* const* h) {
  direct3_mask(x, 1.0, 1.0, 1.0, cols, h[HbM]);
  direct3_mask(x, -1.0, 0.0, 1.0, cols, h[HrM]);
  direct3_mask(x, 1.0, 0.0, 1.0, cols, h[HqM]);
  direct3(x - 1, x, x + 1, 1.0, 1.0, 1.0, cols, h[HbW]);
  direct3(x - 1, x, x + 1, -1.0, 0.0, 1.0, cols, h[HrW]);
  direct3_square(x, cols, h[HbWW]);
}

void vertical_r1(double* const* h0, double* const* h1, double* const* h2, std::int64_t n,
                 double* const* s) {
  direct3(h0[HbM], h1[HbM], h2[HbM], 1.0, 1.0, 1.0, n, s[N]);
  direct3(h0[HrM], h1[HrM], h2[HrM], 1.0, 1.0, 1.0, n, s[SU]);
  direct3(h0[HqM], h1[HqM], h2[HqM], 1.0, 1.0, 1.0, n, s[SUU]);
  direct3(h0[HbM], h1[HbM], h2[HbM], -1.0, 0.0, 1.0, n, s[SV]);
  direct3(h0[HrM], h1[HrM], h2[HrM], -1.0, 0.0, 1.0, n, s[SUV]);
  direct3(h0[HbM], h1[HbM], h2[HbM], 1.0, 0.0, 1.0, n, s[SVV]);
  direct3(h0[HbW], h1[HbW], h2[HbW], 1.0, 1.0, 1.0, n, s[SW]);
  direct3(h0[HrW], h1[HrW], h2[HrW], 1.0, 1.0, 1.0, n, s[SWU]);
  direct3(h0[HbW], h1[HbW], h2[HbW], -1.0, 0.0, 1.0, n, s[SWV]);
  direct3(h0[HbWW], h1[HbWW], h2[HbWW], 1.0, 1.0, 1.0, n, s[SWW]);
}

#if defined(SNEROADSEG_AVX2_PATHS)
// The radius-1 window centred at (v, c) on its own: the direct sums of
// horizontal_r1 and vertical_r1 for that one window, then fit_row, so the
// same bits as fit_windows_r1 gives it. Its unit normal goes to n[0], n[ps],
// n[2 ps], its rho^2 to *rho2: the last windows of a run that fit4_r1_avx2,
// four at a time, leaves.
void fit_r1_at(const Inverse& W, const double* cu, double rv, double fx, double fy,
               std::int64_t v, std::int64_t c, float* n, std::int64_t ps, float* rho2) {
  double h[3][kH];
  for (int j = 0; j < 3; ++j) {
    const double* x = W.at(v - 1 + j, c);
    const double a = x[-1], b = x[0], d = x[1];
    const double ma = a > 0 ? 1.0 : 0.0, mb = b > 0 ? 1.0 : 0.0, md = d > 0 ? 1.0 : 0.0;
    h[j][HbM] = ((0.0 + 1.0 * ma) + 1.0 * mb) + 1.0 * md;
    h[j][HrM] = ((0.0 + -1.0 * ma) + 0.0 * mb) + 1.0 * md;
    h[j][HqM] = ((0.0 + 1.0 * ma) + 0.0 * mb) + 1.0 * md;
    h[j][HbW] = ((0.0 + 1.0 * a) + 1.0 * b) + 1.0 * d;
    h[j][HrW] = ((0.0 + -1.0 * a) + 0.0 * b) + 1.0 * d;
    h[j][HbWW] = ((0.0 + a * a) + b * b) + d * d;
  }
  auto d3 = [&](int p, double ca, double cb, double cd) {
    return ((0.0 + ca * h[0][p]) + cb * h[1][p]) + cd * h[2][p];
  };
  double m[kM];
  m[N] = d3(HbM, 1.0, 1.0, 1.0);
  m[SU] = d3(HrM, 1.0, 1.0, 1.0);
  m[SUU] = d3(HqM, 1.0, 1.0, 1.0);
  m[SV] = d3(HbM, -1.0, 0.0, 1.0);
  m[SUV] = d3(HrM, -1.0, 0.0, 1.0);
  m[SVV] = d3(HbM, 1.0, 0.0, 1.0);
  m[SW] = d3(HbW, 1.0, 1.0, 1.0);
  m[SWU] = d3(HrW, 1.0, 1.0, 1.0);
  m[SWV] = d3(HbW, -1.0, 0.0, 1.0);
  m[SWW] = d3(HbWW, 1.0, 1.0, 1.0);
  double* sp[kM];
  for (int p = 0; p < kM; ++p) sp[p] = m + p;
  fit_row_body<false>(sp, cu + c, rv, fx, fy, 1, n, ps, rho2, nullptr);
}

#define SNEROADSEG_AVX2 __attribute__((target("avx2"))) inline
SNEROADSEG_AVX2 __m256d vmul(__m256d a, __m256d b) { return _mm256_mul_pd(a, b); }
SNEROADSEG_AVX2 __m256d vsub(__m256d a, __m256d b) { return _mm256_sub_pd(a, b); }
SNEROADSEG_AVX2 __m256d vadd(__m256d a, __m256d b) { return _mm256_add_pd(a, b); }
#undef SNEROADSEG_AVX2

// fit_r1_at for the four windows centred at (v, c .. c + 3), in AVX2, with
// the same bits. The direct sums drop the terms that cannot change a bit:
// no sum here is ever -0 (masks and w are +0 or positive, and x - x is +0),
// so 0 + x = x, x + 0 y = x (y finite), (0 - x) + y = y - x and 1 x = x,
// exactly. What is left is, along each row, the box m_-1 + m_0 + m_1, the
// ramp m_1 - m_-1 and the quad m_-1 + m_1 (the same for w, and the box of
// w^2), and down the rows the same three forms. Unit normals go to n[0..3],
// n[ps ..], n[2 ps ..] (the plane's length, n[3 ps], is not written: only
// the pixel-on-plane test of radius R reads it), rho^2 to rho2[0..3].
// Reads columns c - 1 .. c + 4 of rows v - 1 .. v + 1 of W.
__attribute__((target("avx2"), always_inline)) inline void fit4_r1_avx2(
    const Inverse& W, const double* cu, double rv, double fx, double fy, std::int64_t v,
    std::int64_t c, float* n, std::int64_t ps, float* rho2) {
  const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
  // The ten moments, row by row: ((h0 + h1) + h2), (h2 - h0), (h0 + h2).
  __m256d nn, su, suu, sv, suv, svv, sw, swu, swv, sww;
  __m256d bm0 = zero, rm0 = zero, bw0 = zero;  // the first row's box and ramps (for the v terms)
  for (int j = 0; j < 3; ++j) {
    const double* x = W.at(v - 1 + j, c);
    const __m256d a = _mm256_loadu_pd(x - 1), b = _mm256_loadu_pd(x), d = _mm256_loadu_pd(x + 1);
    const __m256d ma = _mm256_and_pd(_mm256_cmp_pd(a, zero, _CMP_GT_OQ), one);
    const __m256d mb = _mm256_and_pd(_mm256_cmp_pd(b, zero, _CMP_GT_OQ), one);
    const __m256d md = _mm256_and_pd(_mm256_cmp_pd(d, zero, _CMP_GT_OQ), one);
    const __m256d hbm = _mm256_add_pd(_mm256_add_pd(ma, mb), md);
    const __m256d hrm = _mm256_sub_pd(md, ma);
    const __m256d hqm = _mm256_add_pd(ma, md);
    const __m256d hbw = _mm256_add_pd(_mm256_add_pd(a, b), d);
    const __m256d hrw = _mm256_sub_pd(d, a);
    const __m256d hww = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(a, a), _mm256_mul_pd(b, b)),
                                      _mm256_mul_pd(d, d));
    if (j == 0) {
      nn = hbm, su = hrm, suu = hqm, sw = hbw, swu = hrw, sww = hww;
      bm0 = hbm, rm0 = hrm, bw0 = hbw;
    } else {
      nn = _mm256_add_pd(nn, hbm), su = _mm256_add_pd(su, hrm), suu = _mm256_add_pd(suu, hqm);
      sw = _mm256_add_pd(sw, hbw), swu = _mm256_add_pd(swu, hrw), sww = _mm256_add_pd(sww, hww);
    }
    if (j == 2) {
      sv = _mm256_sub_pd(hbm, bm0), suv = _mm256_sub_pd(hrm, rm0), svv = _mm256_add_pd(bm0, hbm);
      swv = _mm256_sub_pd(hbw, bw0);
    }
  }
  // fit_row_body, term by term.
  const __m256d A = vsub(vmul(nn, suu), vmul(su, su));
  const __m256d B = vsub(vmul(nn, suv), vmul(su, sv));
  const __m256d C = vsub(vmul(nn, svv), vmul(sv, sv));
  const __m256d det = vsub(vmul(A, C), vmul(B, B));
  const __m256d Fu = vsub(vmul(nn, swu), vmul(su, sw));
  const __m256d Fv = vsub(vmul(nn, swv), vmul(sv, sw));
  const __m256d idet = _mm256_div_pd(one, det), in = _mm256_div_pd(one, nn);
  const __m256d a = vmul(vsub(vmul(C, Fu), vmul(B, Fv)), idet);
  const __m256d b = vmul(vsub(vmul(A, Fv), vmul(B, Fu)), idet);
  const __m256d nx = vmul(a, _mm256_set1_pd(fx)), ny = vmul(b, _mm256_set1_pd(fy));
  const __m256d nz = vsub(vsub(vmul(sw, in), vmul(a, vadd(_mm256_loadu_pd(cu + c), vmul(su, in)))),
                         vmul(b, vadd(_mm256_set1_pd(rv), vmul(sv, in))));
  const __m256d len = _mm256_sqrt_pd(vadd(vadd(vmul(nx, nx), vmul(ny, ny)), vmul(nz, nz)));
  const __m256d ok = _mm256_and_pd(
      _mm256_and_pd(_mm256_cmp_pd(det, zero, _CMP_GT_OQ), _mm256_cmp_pd(len, zero, _CMP_GT_OQ)),
      _mm256_cmp_pd(len, _mm256_set1_pd(std::numeric_limits<double>::max()), _CMP_LE_OQ));
  const __m256d il = _mm256_div_pd(one, len);
  const __m256d absmask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffffLL));
  const __m256d snap = _mm256_set1_pd(1e-10);  // fit_row_body's kSnap
  const __m256d comp[3] = {nx, ny, nz};
  for (int k = 0; k < 3; ++k) {
    const __m256d x = vmul(comp[k], il);
    // !(|x| < snap)
    const __m256d keep = _mm256_cmp_pd(_mm256_and_pd(x, absmask), snap, _CMP_NLT_UQ);
    _mm_storeu_ps(n + ps * k, _mm256_cvtpd_ps(_mm256_and_pd(_mm256_and_pd(x, keep), ok)));
  }
  const __m256d nssr = vsub(vsub(vmul(nn, sww), vmul(sw, sw)), vadd(vmul(a, Fu), vmul(b, Fv)));
  const __m256d three = _mm256_set1_pd(3.0);
  const __m128 q = _mm256_cvtpd_ps(
      _mm256_div_pd(vmul(nssr, nn), vmul(vsub(nn, three), vmul(sw, sw))));
  const __m128 inf = _mm_set1_ps(std::numeric_limits<float>::infinity());
  const __m128 more = _mm256_cvtpd_ps(_mm256_and_pd(_mm256_cmp_pd(nn, three, _CMP_GT_OQ), one));
  __m128 rho = _mm_blendv_ps(inf, q, _mm_cmpord_ps(q, q));
  rho = _mm_blendv_ps(inf, rho, _mm_cmpgt_ps(more, _mm_setzero_ps()));
  const __m128 okf = _mm256_cvtpd_ps(_mm256_and_pd(ok, one));
  rho = _mm_blendv_ps(_mm_set1_ps(std::numeric_limits<float>::quiet_NaN()), rho,
                      _mm_cmpgt_ps(okf, _mm_setzero_ps()));
  _mm_storeu_ps(rho2, rho);
}

// The radius-1 windows centred at (v, c0 .. c1 - 1), four at a time, the
// last c1 - c0 mod 4 one by one; fits to fitn[c] (plane stride ps), rho^2
// to fitr[c]. The sums and the solve of each window in one go: nothing is
// stored in between, and the direct sums lose their zero terms.
__attribute__((target("avx2"))) void fit_run_r1_avx2(const Inverse& W, const double* cu, double rv,
                                                     double fx, double fy, std::int64_t v,
                                                     std::int64_t c0, std::int64_t c1, float* fitn,
                                                     std::int64_t ps, float* fitr) {
  std::int64_t c = c0;
  for (; c + 4 <= c1; c += 4) fit4_r1_avx2(W, cu, rv, fx, fy, v, c, fitn + c, ps, fitr + c);
  for (; c < c1; ++c) fit_r1_at(W, cu, rv, fx, fy, v, c, fitn + c, ps, fitr + c);
}

#endif

// Rows per job of the row-wise passes: 32 rows of a 1242-pixel image are
// about 0.2 ms of work.
constexpr std::int64_t kJobRows = 32;

// Pass 1 at radius 1, jobs of kJobRows rows.
void fit_windows_r1(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                    float* fitn, float* fitr, int num_threads) {
#if defined(SNEROADSEG_AVX2_PATHS)
  const bool avx2 = cpu_has_avx2();
#endif
  share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
    // Per-thread buffers, kept between calls.
    thread_local std::vector<double> hbuf, sbuf, cu;
    cu.resize(static_cast<std::size_t>(cols));
    for (std::int64_t c = 0; c < cols; ++c) cu[c] = static_cast<double>(c) - K.u0;
    const Block blk = block(job, rows, kJobRows);
    // Windows without depth are not written (see above).
    auto no_depth = [&](std::int64_t v) {
      return W.empty(v - 1, 0, cols - 1) && W.empty(v, 0, cols - 1) && W.empty(v + 1, 0, cols - 1);
    };
#if defined(SNEROADSEG_AVX2_PATHS)
    if (avx2) {  // each window summed and solved in one go: no row buffers
      for (std::int64_t v = blk.begin; v < blk.end; ++v)
        if (!no_depth(v))
          fit_run_r1_avx2(W, cu.data(), static_cast<double>(v) - K.v0, K.fx, K.fy, v, 0, cols,
                          fitn + v * cols, rows * cols, fitr + v * cols);
      return;
    }
#endif
    hbuf.resize(static_cast<std::size_t>(3 * kH * cols));
    sbuf.resize(static_cast<std::size_t>(kM * cols));
    double* hp[3 * kH];
    for (int j = 0; j < 3; ++j)
      for (int p = 0; p < kH; ++p) hp[j * kH + p] = hbuf.data() + (j * kH + p) * cols;
    double* sp[kM];
    for (int p = 0; p < kM; ++p) sp[p] = sbuf.data() + p * cols;
    // The horizontal sums of a row serve three output rows: a ring of three,
    // slot = row mod 3, filled afresh by each job (a pure function of the
    // row, so a job's first rows recomputed by the next give the same sums).
    std::int64_t cached[3] = {-2, -2, -2};
    auto hrow = [&](std::int64_t row) {
      const int slot = static_cast<int>(((row % 3) + 3) % 3);
      if (cached[slot] != row) {
        horizontal_r1(W.at(row, 0), cols, hp + slot * kH);
        cached[slot] = row;
      }
      return hp + slot * kH;
    };
    for (std::int64_t v = blk.begin; v < blk.end; ++v) {
      if (no_depth(v)) continue;
      double* const* h0 = hrow(v - 1);
      double* const* h1 = hrow(v);
      double* const* h2 = hrow(v + 1);
      vertical_r1(h0, h1, h2, cols, sp);
      fit_row(sp, cu.data(), static_cast<double>(v) - K.v0, K.fx, K.fy, cols, fitn + v * cols,
              rows * cols, fitr + v * cols);
    }
  });
}

#if defined(SNEROADSEG_AVX2_PATHS)
// Radius-1 windows for R > 1, only where pass 2 will look, for the pixels of
// rows b0 .. b1 - 1: the windows within one pixel (the 3 x 3 neighbourhood)
// of a pixel that the windows of radius R left undecided (state[] not
// done_mark). Those are a small part of the image on real depth (about a
// sixth of the pixels at R = 10), and each fit is a pure function of its
// 3 x 3 samples (direct sums, fit_run_r1_avx2), so the windows computed get
// the same bits as fit_windows_r1 gives them; the others are never read.
// Rows b0 - 1 .. b1 go to fitn / fitr, which hold those rows only (row
// b0 - 1 first), so that they stay in the calling thread's cache for the
// rest of pass 2. The work goes by chunks of kNearChunk columns: a row's
// fits are computed over the runs of chunks that an undecided pixel reaches.
constexpr std::int64_t kNearChunk = 16;

void fit_r1_around(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                   const unsigned char* state, unsigned char done_mark, std::int64_t b0,
                   std::int64_t b1, float* fitn, std::int64_t ps, float* fitr) {
  const std::int64_t chunks = (cols + kNearChunk - 1) / kNearChunk;
  const std::int64_t nb = b1 - b0;
  thread_local std::vector<double> cu;
  thread_local std::vector<unsigned char> flags;
  cu.resize(static_cast<std::size_t>(cols));
  for (std::int64_t c = 0; c < cols; ++c) cu[c] = static_cast<double>(c) - K.u0;
  // Chunk flags, one row of `chunks` each: touch for the rows b0 .. b1 - 1
  // (an undecided pixel's 3 x 3 neighbourhood reaches the chunk), need for
  // the fit rows b0 - 1 .. b1 (touch of the row and its two neighbours).
  flags.assign(static_cast<std::size_t>((2 * nb + 2) * chunks), 0);
  unsigned char* const touch = flags.data();
  unsigned char* const need = touch + nb * chunks;
  for (std::int64_t j = 0; j < nb; ++j) {
    const unsigned char* st = state + (b0 + j) * cols;
    unsigned char* t = touch + j * chunks;
    for (std::int64_t k = 0; k < chunks; ++k) {
      const std::int64_t ca = k * kNearChunk, cb = std::min(cols, ca + kNearChunk);
      unsigned char open = 0;
      for (std::int64_t c = ca; c < cb; ++c) open |= static_cast<unsigned char>(st[c] ^ done_mark);
      if (!open) continue;
      t[k] = 1;
      if (k > 0 && st[ca] != done_mark) t[k - 1] = 1;
      if (k + 1 < chunks && st[cb - 1] != done_mark) t[k + 1] = 1;
    }
  }
  for (std::int64_t j = 0; j < nb; ++j) {  // pixel row b0 + j: fit rows j .. j + 2 (b0 + j - 1 ..)
    const unsigned char* t = touch + j * chunks;
    for (std::int64_t k = 0; k < chunks; ++k) {
      if (!t[k]) continue;
      for (int d = 0; d < 3; ++d) need[(j + d) * chunks + k] = 1;
    }
  }
  // Calls f(column from, column to) for each run of flagged chunks.
  auto runs = [&](const unsigned char* flag, auto f) {
    for (std::int64_t k = 0; k < chunks;) {
      if (!flag[k]) {
        ++k;
        continue;
      }
      const std::int64_t ka = k;
      while (k < chunks && flag[k]) ++k;
      f(ka * kNearChunk, std::min(cols, k * kNearChunk));
    }
  };
  for (std::int64_t v = std::max<std::int64_t>(b0 - 1, 0); v < std::min(rows, b1 + 1); ++v) {
    if (W.empty(v - 1, 0, cols - 1) && W.empty(v, 0, cols - 1) && W.empty(v + 1, 0, cols - 1))
      continue;  // windows without depth: not written
    const std::int64_t row = (v - b0 + 1) * cols;
    runs(need + (v - b0 + 1) * chunks, [&](std::int64_t ca, std::int64_t cb) {
      fit_run_r1_avx2(W, cu.data(), static_cast<double>(v) - K.v0, K.fx, K.fy, v, ca, cb,
                      fitn + row, ps, fitr + row);
    });
  }
}
#endif

// The tile of horizontal(): w of rows y0 .. y0 + kGroup - 1 (the first
// `valid` of them, zeros for the others), columns x0 .. x0 + m - 1, as
// tile[c * kGroup + j] (row j, column x0 + c). In AVX2, 4 x 4 blocks
// transposed in registers. Returns whether every sample of the `valid` rows
// has depth.
#if defined(SNEROADSEG_AVX2_PATHS)
__attribute__((target("avx2"))) bool transpose_group_avx2(const Inverse& W, std::int64_t y0,
                                                          int valid, std::int64_t x0,
                                                          std::int64_t m, double* tile) {
  static_assert(kGroup == 8, "two blocks of four rows");
  const __m256d zero = _mm256_setzero_pd(), ones = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
  __m256d all = ones;  // every sample so far has depth
  bool full = true;
  for (int j0 = 0; j0 < kGroup; j0 += 4) {
    static const double kZeros[kTileCols + 2 * kMaxRadius] = {};  // the rows past `valid`
    const double* row[4];
    __m256d ignore[4];  // the rows past `valid` do not count for the result
    for (int j = 0; j < 4; ++j) {
      const bool has = j0 + j < valid;
      row[j] = has ? W.at(y0 + j0 + j, x0) : kZeros;
      ignore[j] = has ? zero : ones;
    }
    std::int64_t c = 0;
    for (; c + 4 <= m; c += 4) {
      const __m256d r0 = _mm256_loadu_pd(row[0] + c), r1 = _mm256_loadu_pd(row[1] + c);
      const __m256d r2 = _mm256_loadu_pd(row[2] + c), r3 = _mm256_loadu_pd(row[3] + c);
      const __m256d d01 = _mm256_and_pd(_mm256_or_pd(_mm256_cmp_pd(r0, zero, _CMP_GT_OQ), ignore[0]),
                                        _mm256_or_pd(_mm256_cmp_pd(r1, zero, _CMP_GT_OQ), ignore[1]));
      const __m256d d23 = _mm256_and_pd(_mm256_or_pd(_mm256_cmp_pd(r2, zero, _CMP_GT_OQ), ignore[2]),
                                        _mm256_or_pd(_mm256_cmp_pd(r3, zero, _CMP_GT_OQ), ignore[3]));
      all = _mm256_and_pd(all, _mm256_and_pd(d01, d23));
      const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
      const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
      double* out = tile + c * kGroup + j0;
      _mm256_storeu_pd(out, _mm256_permute2f128_pd(t0, t2, 0x20));
      _mm256_storeu_pd(out + kGroup, _mm256_permute2f128_pd(t1, t3, 0x20));
      _mm256_storeu_pd(out + 2 * kGroup, _mm256_permute2f128_pd(t0, t2, 0x31));
      _mm256_storeu_pd(out + 3 * kGroup, _mm256_permute2f128_pd(t1, t3, 0x31));
    }
    for (; c < m; ++c)
      for (int j = 0; j < 4; ++j) {
        tile[c * kGroup + j0 + j] = row[j][c];
        if (j0 + j < valid && !(row[j][c] > 0)) full = false;
      }
  }
  return full && _mm256_movemask_pd(all) == 0xf;
}
#endif

bool transpose_group(const Inverse& W, std::int64_t y0, int valid, std::int64_t x0, std::int64_t m,
                     double* tile) {
#if defined(SNEROADSEG_AVX2_PATHS)
  if (cpu_has_avx2()) return transpose_group_avx2(W, y0, valid, x0, m, tile);
#endif
  bool full = true;
  for (std::int64_t c = 0; c < m; ++c)
    for (int j = 0; j < kGroup; ++j) {
      tile[c * kGroup + j] = j < valid ? *W.at(y0 + j, x0 + c) : 0.0;
      if (j < valid && !(tile[c * kGroup + j] > 0)) full = false;
    }
  return full;
}

// Pass 1 for a radius r > 1: the moments of every window of radius r, its
// plane and its pixel-on-plane tolerance, one job per (row block, column
// tile).
//
// Empty rows cost nothing and change no bit: the horizontal sums of an empty
// row are exact zeros (sums of +0), so they are written as zeros; while the
// window has seen only empty rows every vertical sum is still +0, so the
// sums start from zeros at the first row that brings depth, as the full
// computation would; and the windows that see no depth at all are neither
// computed nor written (nothing reads them, see above).
void fit_windows_wide(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                      int r, float* fitn, float* fitr, double* tol, int num_threads) {
  const std::int64_t row_blocks = (rows + kRowBlock - 1) / kRowBlock;
  const std::int64_t col_tiles = (cols + kTileCols - 1) / kTileCols;
  const std::int64_t hrows = kRowBlock + 2 * r;
  const std::int64_t hrows_al = (hrows + kGroup - 1) / kGroup * kGroup;
  share_jobs(static_cast<int>(row_blocks * col_tiles), num_threads, [&](int unit) {
    // Per-thread buffers, kept between calls.
    thread_local std::vector<double> hbuf, tile, sbuf, cu;
    thread_local std::vector<double*> hptr;
    thread_local std::vector<double* const*> window;
    hbuf.resize(static_cast<std::size_t>(hrows_al * kH * kTileCols));
    hptr.resize(static_cast<std::size_t>(hrows_al * kH));
    for (std::int64_t j = 0; j < hrows_al; ++j)
      for (int p = 0; p < kH; ++p) hptr[j * kH + p] = hbuf.data() + (j * kH + p) * kTileCols;
    tile.resize(static_cast<std::size_t>((kTileCols + 2 * r) * kGroup));
    sbuf.resize(static_cast<std::size_t>(kM * kTileCols));
    double* sp[kM];
    for (int p = 0; p < kM; ++p) sp[p] = sbuf.data() + p * kTileCols;
    window.resize(static_cast<std::size_t>(2 * r + 1));
    cu.resize(static_cast<std::size_t>(kTileCols));

    const std::int64_t b0 = (unit / col_tiles) * kRowBlock;
    const std::int64_t b1 = std::min(rows, b0 + kRowBlock);
    const std::int64_t c0 = (unit % col_tiles) * kTileCols;
    const std::int64_t c1 = std::min(cols, c0 + kTileCols);
    const std::int64_t n = c1 - c0;
    // The rows with depth among b0 - r .. b1 + r - 1 in the tile's columns
    // and their frame: first .. last (first > last: none).
    std::int64_t first = b1 + r, last = b0 - r - 1;
    for (std::int64_t y = b0 - r; y < b1 + r; ++y) {
      if (W.empty(y, c0 - r, c1 + r - 1)) continue;
      first = std::min(first, y);
      last = y;
    }
    if (first > last) return;  // no window of the tile has depth: none is written
    // Horizontal sums of rows b0 - r .. b1 + r - 1 (zero rows outside the
    // image), kGroup rows at a time; rows past the last are zeros.
    // full: every sample the tile's windows hold has depth, so every window's
    // six mask moments are those of a full window (MaskConstants) and only
    // the sums of w need computing.
    const std::int64_t need = (b1 - b0) + 2 * r;
    bool full = true;
    for (std::int64_t g = 0; g < need; g += kGroup) {
      const std::int64_t y0 = b0 - r + g;  // the group's first row
      if (y0 + kGroup - 1 < first || y0 > last) {
        std::fill(hptr[g * kH], hptr[g * kH] + kGroup * kH * kTileCols, 0.0);
        full = false;
        continue;
      }
      const bool group_full = transpose_group(
          W, y0, static_cast<int>(std::min<std::int64_t>(kGroup, need - g)), c0 - r, n + 2 * r,
          tile.data());
      full = full && group_full;
      horizontal(tile.data(), c0, c1, r, hptr.data() + g * kH, group_full);
    }
    for (std::int64_t k = 0; k < n; ++k) cu[k] = static_cast<double>(c0 + k) - K.u0;
    bool started = false;
    for (std::int64_t v = b0; v < b1; ++v) {
      const std::int64_t j = v - b0;  // hrow index of row v - r
      if (v + r < first || v - r > last) continue;  // a window without depth: not written
      if (v == b0) {
        for (int i = 0; i <= 2 * r; ++i) window[i] = hptr.data() + (j + i) * kH;
        vertical_direct(window.data(), r, n, sp);
      } else {
        if (!started) {
          for (double* p : sp) std::fill(p, p + n, 0.0);
        }
        slide(hptr.data() + (j + 2 * r) * kH, hptr.data() + (j - 1) * kH, r, n, sp, full);
      }
      started = true;
      const std::int64_t idx = v * cols + c0;
      fit_row_tol(sp, cu.data(), static_cast<double>(v) - K.v0, K.fx, K.fy, n, fitn + idx,
                  rows * cols, fitr + idx, tol + idx);
    }
  });
}

// Among the windows of radius r centred at the pixel (v, c) and at the eight
// offsets of r from it: the centred one if it is good (rho^2 <= thr, and
// with `strict` the pixel an inlier of its plane), else the smallest rho^2
// of the shifted ones; with `strict`, only good windows count at all.
// Returns the index of the window in fitn / fitr, which hold the rows from
// row0 on, or -1. `tol` (strict only) holds each window's pixel-on-plane
// tolerance.
__attribute__((always_inline)) inline std::int64_t choose(const float* fitn, std::int64_t ps,
                                                          const float* fitr, const double* tol,
                                                          std::int64_t row0,
                                                          std::int64_t rows, std::int64_t cols,
                                                          std::int64_t v, std::int64_t c, int r,
                                                          double thr, bool strict, double wp,
                                                          double rx, double ry) {
  // The pixel lies on the window's plane: |w_pred / w - 1| <= kInlier rho +
  // floor, tested as |w_pred - w| <= tol w (w > 0): no division.
  auto inlier = [&](std::int64_t i) {
    const float* q = fitn + i;
    const double pred = static_cast<double>(q[3 * ps]) *
                        ((static_cast<double>(q[0]) * rx + static_cast<double>(q[ps]) * ry) +
                         static_cast<double>(q[2 * ps]));
    return std::fabs(std::fabs(pred) - wp) <= tol[i] * wp;
  };
  auto good = [&](std::int64_t i, float rho2) {
    return static_cast<double>(rho2) <= thr && (!strict || inlier(i));
  };
  const std::int64_t centre = (v - row0) * cols + c;
  std::int64_t best = -1;
  float best_rho = 0;
  const float rc = fitr[centre];
  if (!std::isnan(rc)) {
    const bool g = good(centre, rc);
    if (g) return centre;
    if (!strict) {
      best = centre;
      best_rho = rc;
    }
  }
  for (int dv = -r; dv <= r; dv += r) {
    for (int du = -r; du <= r; du += r) {
      const std::int64_t vv = v + dv, cc = c + du;
      if ((dv == 0 && du == 0) || vv < 0 || vv >= rows || cc < 0 || cc >= cols) continue;
      const std::int64_t i = (vv - row0) * cols + cc;
      const float rho = fitr[i];
      if (std::isnan(rho) || (strict && !good(i, rho))) continue;
      if (best < 0 || rho < best_rho) {
        best = i;
        best_rho = rho;
      }
    }
  }
  return best;
}

// hmin[c] = the smallest rho^2 of the windows centred at columns c - r, c and
// c + r of one row (NaN and outside the image ignored; none: +inf).
SNEROADSEG_CLONES
void min3_row(const float* __restrict f, std::int64_t cols, int r, float* __restrict hmin) {
  const float inf = std::numeric_limits<float>::infinity();
  for (std::int64_t c = 0; c < cols; ++c) {
    float m = inf;
    const float a = f[c];
    m = a < m ? a : m;
    hmin[c] = m;
  }
  for (std::int64_t c = r; c < cols; ++c) {
    const float a = f[c - r];
    hmin[c] = a < hmin[c] ? a : hmin[c];
  }
  for (std::int64_t c = 0; c + r < cols; ++c) {
    const float a = f[c + r];
    hmin[c] = a < hmin[c] ? a : hmin[c];
  }
}

#if defined(SNEROADSEG_AVX2_PATHS)
constexpr unsigned char kDone = 1, kCentreTested = 2, kNear = 3;

// Four neighbouring windows (from flat index i) tested at four pixels: their
// unit normals q0..q2, n . (rx, ry, 1) of each pixel's ray, and whether each
// pixel lies on its window's plane (inlier() of choose(), the same
// operations).
struct Planes4 {
  __m256d q0, q1, q2, dot, on;
};

__attribute__((target("avx2"), always_inline)) inline Planes4 planes4_avx2(
    const float* fitn, std::int64_t ps, const double* tol, std::int64_t i, __m256d rx, __m256d ry,
    __m256d wp) {
  const __m256d absmask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffffLL));
  Planes4 p;
  p.q0 = _mm256_cvtps_pd(_mm_loadu_ps(fitn + i));
  p.q1 = _mm256_cvtps_pd(_mm_loadu_ps(fitn + ps + i));
  p.q2 = _mm256_cvtps_pd(_mm_loadu_ps(fitn + 2 * ps + i));
  const __m128 a3 = _mm_loadu_ps(fitn + 3 * ps + i);
  p.dot = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(p.q0, rx), _mm256_mul_pd(p.q1, ry)), p.q2);
  const __m256d pred = _mm256_mul_pd(_mm256_cvtps_pd(a3), p.dot);
  const __m256d dev = _mm256_and_pd(_mm256_sub_pd(_mm256_and_pd(pred, absmask), wp), absmask);
  p.on = _mm256_cmp_pd(dev, _mm256_mul_pd(_mm256_loadu_pd(tol + i), wp), _CMP_LE_OQ);
  return p;
}

// The unit normals of four neighbouring windows (from flat index i).
__attribute__((target("avx2"), always_inline)) inline void normals4_avx2(const float* fitn,
                                                                      std::int64_t ps,
                                                                      std::int64_t i, __m256d* q) {
  q[0] = _mm256_cvtps_pd(_mm_loadu_ps(fitn + i));
  q[1] = _mm256_cvtps_pd(_mm_loadu_ps(fitn + ps + i));
  q[2] = _mm256_cvtps_pd(_mm_loadu_ps(fitn + 2 * ps + i));
}

// orient() of four normals (flip where n . (rx, ry, 1) > 0, or = 0 with
// nz > 0), as floats (-0 made +0) into o[component][lane].
__attribute__((target("avx2"), always_inline)) inline void oriented4_avx2(
    __m256d q0, __m256d q1, __m256d q2, __m256d dot, float (*o)[4]) {
  const __m256d zero = _mm256_setzero_pd();
  const __m128 zf = _mm_setzero_ps();
  const __m256d flip = _mm256_or_pd(_mm256_cmp_pd(dot, zero, _CMP_GT_OQ),
                                    _mm256_and_pd(_mm256_cmp_pd(dot, zero, _CMP_EQ_OQ),
                                                  _mm256_cmp_pd(q2, zero, _CMP_GT_OQ)));
  const __m256d sign = _mm256_and_pd(flip, _mm256_castsi256_pd(_mm256_set1_epi64x(INT64_MIN)));
  _mm_store_ps(o[0], _mm_add_ps(_mm256_cvtpd_ps(_mm256_xor_pd(q0, sign)), zf));
  _mm_store_ps(o[1], _mm_add_ps(_mm256_cvtpd_ps(_mm256_xor_pd(q1, sign)), zf));
  _mm_store_ps(o[2], _mm_add_ps(_mm256_cvtpd_ps(_mm256_xor_pd(q2, sign)), zf));
}

// Per set of four lanes (bit j: lane j): a float mask of the lanes, and
// four state bytes that hold `byte` in the lanes of the set and 0 elsewhere.
struct LaneMasks {
  alignas(16) std::uint32_t of[16][4];
  constexpr LaneMasks() : of() {
    for (int m = 0; m < 16; ++m)
      for (int j = 0; j < 4; ++j) of[m][j] = ((m >> j) & 1) ? 0xffffffffU : 0U;
  }
};
constexpr LaneMasks kLaneMasks{};
struct LaneBytes {
  std::uint32_t of[16];
  explicit constexpr LaneBytes(unsigned char byte) : of() {
    for (int m = 0; m < 16; ++m)
      for (int j = 0; j < 4; ++j)
        if ((m >> j) & 1) of[m] |= std::uint32_t(byte) << (8 * j);  // byte j, little-endian
  }
};
constexpr LaneBytes kAllBytes(0xff), kDoneBytes(kDone), kTestedBytes(kCentreTested);
constexpr LaneBytes kNearBytes(kNear);

// Four state bytes at p: the lanes in m set to `to` (a LaneBytes), the others kept.
inline void set_lanes(unsigned char* p, int m, const LaneBytes& to) {
  std::uint32_t four;
  std::memcpy(&four, p, 4);
  four = (four & ~kAllBytes.of[m]) | to.of[m];
  std::memcpy(p, &four, 4);
}

// Four pixels' (x, y, z) from the normals o of the lanes in m (zeros in the
// other lanes), interleaved as the output holds them (interleave_xyz4).
__attribute__((target("avx2"), always_inline)) inline void lanes_xyz4(const float (*o)[4], int m,
                                                                     __m128* v) {
  const __m128 keep =
      _mm_castsi128_ps(_mm_load_si128(reinterpret_cast<const __m128i*>(kLaneMasks.of[m])));
  interleave_xyz4(_mm_and_ps(_mm_load_ps(o[0]), keep), _mm_and_ps(_mm_load_ps(o[1]), keep),
                  _mm_and_ps(_mm_load_ps(o[2]), keep), v);
}

// The normals o of the lanes in m into four pixels of the output (dst, 12
// floats), the other pixels kept: those of m hold zeros (the centred test
// wrote them), so a bitwise or puts the new values in.
__attribute__((target("avx2"), always_inline)) inline void merge_xyz4(float* dst,
                                                                     const float (*o)[4], int m) {
  __m128 v[3];
  lanes_xyz4(o, m, v);
  for (int i = 0; i < 3; ++i)
    _mm_storeu_ps(dst + 4 * i, _mm_or_ps(_mm_loadu_ps(dst + 4 * i), v[i]));
}

// Pass 2's common case, four pixels at a time: a pixel without depth, or one
// whose centred window of radius R is good (the first test of choose()), is
// written here and marked kDone in done[]; the others (about half the pixels
// on real depth) are marked kCentreTested, and the last cols % 4 are left
// untested (0). Each pixel's threshold on rho^2 goes to thr_out[]. The same
// operations as choose() and orient() in the same order, so the same bits.
__attribute__((target("avx2"))) void centred_windows_avx2(
    const double* wrow, const float* hm, const float* hm_up, const float* hm_dn, const float* fr,
    const float* fn, std::int64_t ps, const double* tl, const double* rxs, double ry,
    std::int64_t cols, double tau2, double kappa2, double floor2, float* out, unsigned char* done,
    double* thr_out) {
  const __m256d zero = _mm256_setzero_pd();
  const __m256d vtau2 = _mm256_set1_pd(tau2), vkappa2 = _mm256_set1_pd(kappa2);
  const __m256d vfloor2 = _mm256_set1_pd(floor2), vry = _mm256_set1_pd(ry);
  std::int64_t c = 0;
  for (; c + 4 <= cols; c += 4) {
    const __m256d wp = _mm256_loadu_pd(wrow + c);
    __m128 m = _mm_loadu_ps(hm + c);
    const __m128 up = _mm_loadu_ps(hm_up + c);
    m = _mm_blendv_ps(m, up, _mm_cmplt_ps(up, m));
    const __m128 dn = _mm_loadu_ps(hm_dn + c);
    m = _mm_blendv_ps(m, dn, _mm_cmplt_ps(dn, m));
    const __m256d x = _mm256_add_pd(_mm256_mul_pd(vkappa2, _mm256_cvtps_pd(m)), vfloor2);
    const __m256d thr = _mm256_blendv_pd(vtau2, x, _mm256_cmp_pd(x, vtau2, _CMP_LT_OQ));
    _mm256_storeu_pd(thr_out + c, thr);
    __m256d good = _mm256_cmp_pd(_mm256_cvtps_pd(_mm_loadu_ps(fr + c)), thr, _CMP_LE_OQ);
    const Planes4 p = planes4_avx2(fn, ps, tl, c, _mm256_loadu_pd(rxs + c), vry, wp);
    good = _mm256_and_pd(good, p.on);
    const __m256d valid = _mm256_cmp_pd(wp, zero, _CMP_GT_OQ);
    good = _mm256_and_pd(good, valid);
    const int g = _mm256_movemask_pd(good), ok = _mm256_movemask_pd(valid);
    alignas(16) float o[3][4];
    oriented4_avx2(p.q0, p.q1, p.q2, p.dot, o);
    __m128 xyz[3];
    lanes_xyz4(o, g, xyz);
    for (int i = 0; i < 3; ++i) _mm_storeu_ps(out + 3 * c + 4 * i, xyz[i]);
    const int finished = g | (~ok & 15);  // good, or no depth
    const std::uint32_t four = kDoneBytes.of[finished] | kTestedBytes.of[~finished & 15];
    std::memcpy(done + c, &four, 4);
  }
  for (; c < cols; ++c) done[c] = 0;
}

// choose(not strict) at radius 1 for four neighbouring pixels (flat index
// i0 of the first; all their 3 x 3 neighbours in the image): the centred
// window if its rho^2 is at most tau^2, else the smallest rho^2 of the nine,
// the first of equals with the centre first, then choose()'s order (+inf
// counts, NaN = no fit does not). Returns the lanes that have a window;
// their normals go to q[0..2]. Only the lanes in `want` are needed: where
// all of them keep their centred window (the common case on smooth
// surfaces) the neighbours are not looked at.
__attribute__((target("avx2"), always_inline)) inline int near4_avx2(const float* fitn1,
                                                                 std::int64_t ps,
                                                                 const float* fitr1,
                                                                 std::int64_t cols, std::int64_t i0,
                                                                 double tau2, int want, __m256d* q) {
  const __m256d rc = _mm256_cvtps_pd(_mm_loadu_ps(fitr1 + i0));
  __m256d has = _mm256_cmp_pd(rc, rc, _CMP_ORD_Q), best = rc;
  normals4_avx2(fitn1, ps, i0, q);
  const __m256d keep = _mm256_cmp_pd(rc, _mm256_set1_pd(tau2), _CMP_LE_OQ);  // false for NaN
  if ((_mm256_movemask_pd(keep) & want) == want) return _mm256_movemask_pd(has);
  const __m256d centre[3] = {q[0], q[1], q[2]};
  for (int dv = -1; dv <= 1; ++dv) {
    for (int du = -1; du <= 1; ++du) {
      if (dv == 0 && du == 0) continue;
      const std::int64_t i = i0 + dv * cols + du;
      const __m256d rho = _mm256_cvtps_pd(_mm_loadu_ps(fitr1 + i));
      const __m256d valid = _mm256_cmp_pd(rho, rho, _CMP_ORD_Q);
      // The first valid window, then strictly smaller ones only (NaN compares false).
      const __m256d take = _mm256_or_pd(_mm256_andnot_pd(has, valid), _mm256_cmp_pd(rho, best, _CMP_LT_OQ));
      if (_mm256_movemask_pd(take) == 0) continue;
      __m256d n[3];
      normals4_avx2(fitn1, ps, i, n);
      best = _mm256_blendv_pd(best, rho, take);
      has = _mm256_or_pd(has, valid);
      for (int k = 0; k < 3; ++k) q[k] = _mm256_blendv_pd(q[k], n[k], take);
    }
  }
  for (int k = 0; k < 3; ++k) q[k] = _mm256_blendv_pd(q[k], centre[k], keep);
  return _mm256_movemask_pd(has);
}

// Pass 2 at radius 1 (R = 1) for row v (1 <= v < rows - 1), four pixels at
// a time over columns [1, cols - 1): near4_avx2 for every pixel with depth.
// The pixels done are marked kDone; the others (the last columns) are left 0.
__attribute__((target("avx2"))) void near_row_avx2(const float* fitn1, std::int64_t ps,
                                                   const float* fitr1, std::int64_t cols,
                                                   std::int64_t v,
                                                   const double* wrow, const double* rxs, double ry,
                                                   double tau2, float* out, unsigned char* done) {
  const __m256d zero = _mm256_setzero_pd(), vry = _mm256_set1_pd(ry);
  for (std::int64_t c = 1; c + 4 <= cols - 1; c += 4) {
    const int depth = _mm256_movemask_pd(_mm256_cmp_pd(_mm256_loadu_pd(wrow + c), zero, _CMP_GT_OQ));
    int found = 0;
    alignas(16) float o[3][4];
    if (depth) {
      __m256d q[3];
      found = near4_avx2(fitn1, ps, fitr1, cols, v * cols + c, tau2, depth, q) & depth;
      const __m256d rx = _mm256_loadu_pd(rxs + c);
      const __m256d dot =
          _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(q[0], rx), _mm256_mul_pd(q[1], vry)), q[2]);
      oriented4_avx2(q[0], q[1], q[2], dot, o);
    }
    for (int j = 0; j < 4; ++j) {
      const bool f = (found >> j) & 1;
      float* px = out + 3 * (c + j);
      px[0] = f ? o[0][j] : 0.0f;
      px[1] = f ? o[1][j] : 0.0f;
      px[2] = f ? o[2][j] : 0.0f;
      done[c + j] = kDone;
    }
  }
}

// The rest of choose() for the kCentreTested pixels of row v, four
// neighbouring pixels at a time: their eight shifted windows of radius R
// are, shift by shift, four neighbouring windows, so each test is four
// contiguous loads (like the centred test) rather than eight gathers per
// pixel. Columns [c0, c1) with R <= c0, c1 <= cols - R and R <= v < rows - R
// (every shifted window in the image). Every kCentreTested pixel with a
// good window is written and marked kDone, the others are marked kNear (for
// radius 1, near_rest_row_avx2). Radius R: the good window with the smallest
// rho^2, the first of equals in choose()'s order; the same bits as choose().
__attribute__((target("avx2"))) void shifted_windows_row_avx2(
    const float* fitn, std::int64_t ps, const float* fitr, const double* tol, std::int64_t cols,
    std::int64_t v, int R, std::int64_t c0, std::int64_t c1, const double* wrow,
    const double* thr_row, const double* rxs, double ry, float* out, unsigned char* done) {
  const __m256d zero = _mm256_setzero_pd();
  const __m256d inf = _mm256_set1_pd(std::numeric_limits<double>::infinity());
  const __m256d vry = _mm256_set1_pd(ry);
  for (std::int64_t c = c0; c + 4 <= c1; c += 4) {
    int tested = 0;
    for (int j = 0; j < 4; ++j) tested |= (done[c + j] == kCentreTested) << j;
    if (!tested) continue;
    const __m256d wp = _mm256_loadu_pd(wrow + c), rx = _mm256_loadu_pd(rxs + c);
    const __m256d thr = _mm256_loadu_pd(thr_row + c);
    __m256d best = inf, b0 = zero, b1 = zero, b2 = zero, bdot = zero;
    for (int dv = -R; dv <= R; dv += R) {
      for (int du = -R; du <= R; du += R) {
        if (dv == 0 && du == 0) continue;
        const std::int64_t i = (v + dv) * cols + c + du;
        const Planes4 p = planes4_avx2(fitn, ps, tol, i, rx, vry, wp);
        const __m256d rho = _mm256_cvtps_pd(_mm_loadu_ps(fitr + i));
        const __m256d good = _mm256_and_pd(_mm256_cmp_pd(rho, thr, _CMP_LE_OQ), p.on);
        // Strictly smaller only: the first of equals stays. A good rho^2 is
        // at most the finite threshold, so +inf marks "none yet".
        const __m256d take = _mm256_cmp_pd(_mm256_blendv_pd(inf, rho, good), best, _CMP_LT_OQ);
        best = _mm256_blendv_pd(best, rho, take);
        b0 = _mm256_blendv_pd(b0, p.q0, take);
        b1 = _mm256_blendv_pd(b1, p.q1, take);
        b2 = _mm256_blendv_pd(b2, p.q2, take);
        bdot = _mm256_blendv_pd(bdot, p.dot, take);
      }
    }
    const int any = _mm256_movemask_pd(_mm256_cmp_pd(best, thr, _CMP_LE_OQ));
    alignas(16) float o[3][4];
    oriented4_avx2(b0, b1, b2, bdot, o);
    const int take = tested & any;
    merge_xyz4(out + 3 * c, o, take);
    set_lanes(done + c, take, kDoneBytes);
    set_lanes(done + c, tested & ~any, kNearBytes);  // radius 1, in near_rest_row_avx2
  }
}

// The radius-1 fallback of pass 2 (R > 1) for the pixels of a row that
// shifted_windows_row_avx2 marked kNear, four neighbouring pixels at a time
// over the same columns [c0, c1); each is written and marked kDone. v is the
// row's index in fitn1 / fitr1, where fit_r1_around has put the radius-1
// windows they need.
__attribute__((target("avx2"))) void near_rest_row_avx2(const float* fitn1, std::int64_t ps,
                                                        const float* fitr1, std::int64_t cols,
                                                        std::int64_t v,
                                                        std::int64_t c0, std::int64_t c1,
                                                        const double* rxs, double ry, double tau2,
                                                        float* out, unsigned char* done) {
  const __m256d vry = _mm256_set1_pd(ry);
  for (std::int64_t c = c0; c + 4 <= c1; c += 4) {
    std::uint32_t four;
    std::memcpy(&four, done + c, 4);
    if (four == 0x01010101U) continue;  // all kDone, the common case
    int near = 0;
    for (int j = 0; j < 4; ++j) near |= (done[c + j] == kNear) << j;
    if (!near) continue;
    __m256d q[3];
    const int found = near4_avx2(fitn1, ps, fitr1, cols, v * cols + c, tau2, near, q);
    const __m256d rx = _mm256_loadu_pd(rxs + c);
    const __m256d dot = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(q[0], rx), _mm256_mul_pd(q[1], vry)), q[2]);
    alignas(16) float o[3][4];
    oriented4_avx2(q[0], q[1], q[2], dot, o);
    for (int j = 0; j < 4; ++j) {
      if (!((near >> j) & 1)) continue;
      done[c + j] = kDone;
      if (!((found >> j) & 1)) continue;  // no fit at all: stays 0 (the centred test wrote it)
      float* px = out + 3 * (c + j);
      px[0] = o[0][j];
      px[1] = o[1][j];
      px[2] = o[2][j];
    }
  }
}

#endif

}  // namespace

template <typename T>
void inverse_depth_fit(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                       int radius, int num_threads, float* out) {
  const int R = radius;
  const std::int64_t stride = cols + 2 * R;
  // w = 1/z in a zero frame of R pixels (0 = no depth); per window centre
  // and radius (R, and 1 where R > 1) the unit normal (unoriented) and
  // rho^2 (NaN = no fit). Every element that pass 2 reads is written before
  // (the fits of windows that no pixel with depth looks at are not). The
  // buffers of images up to kKeepBytes stay with the calling thread: a
  // fresh allocation costs more in page faults than the whole estimate.
  const std::size_t nw = static_cast<std::size_t>((rows + 2 * R) * stride);
  const std::size_t np = static_cast<std::size_t>(rows * cols);
  const std::int64_t planes = rows * cols;  // plane stride of the image-sized fits (nx, ny, nz, len)
  constexpr std::size_t kKeepBytes = std::size_t(96) << 20;
  thread_local FitBuffers kept;
  FitBuffers local;
  FitBuffers& buf = (nw * 8 + np * 52 <= kKeepBytes) ? kept : local;
  buf.w.resize(nw);
  buf.lo.resize(static_cast<std::size_t>(rows));
  buf.hi.resize(static_cast<std::size_t>(rows));
  buf.n.resize(4 * np);
  buf.r.resize(np);
  const bool two = R > 1;
  // About 14 ns per pixel at radius 1 and 24 above on one thread (AMD EPYC,
  // real depth, bench/real_normals.py), whatever the radius (sliding sums).
  num_threads = threads_for(num_threads, 1e-6 * (two ? 24.0 : 14.0) * static_cast<double>(np));
#if defined(SNEROADSEG_AVX2_PATHS)
  const bool avx2 = cpu_has_avx2();
#else
  const bool avx2 = false;
#endif
  // With AVX2 and R > 1, pass 2 first decides every pixel it can with the
  // windows of radius R, and the windows of radius 1 are computed only
  // around the pixels left, block by block (fit_r1_around).
  const bool r1_where = two && avx2;
  if (two) {
    if (!r1_where) {
      buf.n1.resize(4 * np);
      buf.r1.resize(np);
    }
    buf.m.resize(np);
    buf.tol.resize(np);
  }
  float* const hmin = two ? buf.m.data() : nullptr;
  const Inverse W{buf.w.data(), stride, R, rows, buf.lo.data(), buf.hi.data()};
  double* const tol = two ? buf.tol.data() : nullptr;
  float* const fitn = buf.n.data();
  float* const fitr = buf.r.data();
  float* const fitn1 = two ? buf.n1.data() : fitn;  // unused with r1_where
  float* const fitr1 = two ? buf.r1.data() : fitr;
  std::vector<double> rxs(static_cast<std::size_t>(cols));
  for (std::int64_t c = 0; c < cols; ++c) rxs[c] = (static_cast<double>(c) - K.u0) / K.fx;
  const double tau2 = kEdgeTolerance * kEdgeTolerance;
  const double floor2 = kNoiseFloor * kNoiseFloor;
  const double kappa2 = kNoiseFactor * kNoiseFactor;

  // Four passes, each a set of jobs of whole rows (or row-block tiles) that
  // reads only what the pass before it wrote.
  share_jobs(block_count(rows + 2 * R, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, rows + 2 * R, kJobRows);
    for (std::int64_t v = blk.begin - R; v < blk.end - R; ++v) {
      double* row = buf.w.data() + (v + R) * stride;
      if (v < 0 || v >= rows) {
        std::fill(row, row + stride, 0.0);
        continue;
      }
      std::fill(row, row + R, 0.0);
      std::fill(row + R + cols, row + stride, 0.0);
      inverse_row(depth + v * cols, cols, row + R);
      std::int64_t lo = 0;
      while (lo < cols && !(row[R + lo] > 0)) ++lo;
      std::int64_t hi = lo < cols ? cols - 1 : -1;  // none: lo > hi
      while (hi > lo && !(row[R + hi] > 0)) --hi;
      buf.lo[v] = lo;
      buf.hi[v] = hi;
    }
  });
  if (two) {
    fit_windows_wide(W, rows, cols, K, R, fitn, fitr, tol, num_threads);
    if (!r1_where) fit_windows_r1(W, rows, cols, K, fitn1, fitr1, num_threads);
    share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
      const Block blk = block(job, rows, kJobRows);
      for (std::int64_t v = blk.begin; v < blk.end; ++v) {
        // Read only for pixels with depth in rows v and v +- R.
        if (W.empty(v - R, 0, cols - 1) && W.empty(v, 0, cols - 1) && W.empty(v + R, 0, cols - 1))
          continue;
        min3_row(fitr + v * cols, cols, R, hmin + v * cols);
      }
    });
  } else {
    fit_windows_r1(W, rows, cols, K, fitn, fitr, num_threads);
  }

  // Pass 2, per pixel. With R > 1: a window of radius R that holds no
  // structure beyond the local noise (rho^2 <= kappa^2 min rho^2 of the
  // nine + floor^2, never above the edge tolerance) and whose plane the
  // pixel lies on, the centred one first. Else, as for R = 1: the centred
  // 3 x 3 window unless it straddles an edge (rho > tolerance), then the
  // best of the nine 3 x 3 windows that hold the pixel. With AVX2 the same
  // tests run for four neighbouring pixels at a time (the centred windows,
  // then the shifted ones, then radius 1), with choose() at the image border
  // and without AVX2; the same bits either way.
  //
  // finish() is choose() and orient() for the pixels of row v not yet marked
  // kDone in done[] (without AVX2: all of them); n1 / r1 hold the radius-1
  // windows of the rows from row0 on (plane stride ps1).
  auto finish = [&](std::int64_t v, const unsigned char* done, const float* n1, std::int64_t ps1,
                    const float* r1, std::int64_t row0) {
    (void)done;
    const double ry = (static_cast<double>(v) - K.v0) / K.fy;
    for (std::int64_t c = 0; c < cols; ++c) {
#if defined(SNEROADSEG_AVX2_PATHS)
      // Most pixels are done: skip them eight at a time.
      static_assert(kDone == 1, "eight kDone bytes are 0x0101010101010101");
      std::uint64_t eight;
      if (c + 8 <= cols && (std::memcpy(&eight, done + c, 8), eight == 0x0101010101010101ULL)) {
        c += 7;
        continue;
      }
      if (done[c] == kDone) continue;
#endif
      float* px = out + 3 * (v * cols + c);
      px[0] = px[1] = px[2] = 0.0f;
      const double wp = *W.at(v, c);
      if (!(wp > 0)) continue;
      const double rx = rxs[c];
      const float* fn = fitn;
      std::int64_t ps = planes, best = -1;
      if (two) {
        float m = hmin[v * cols + c];
        if (v - R >= 0 && hmin[(v - R) * cols + c] < m) m = hmin[(v - R) * cols + c];
        if (v + R < rows && hmin[(v + R) * cols + c] < m) m = hmin[(v + R) * cols + c];
        const double noise = static_cast<double>(m);
        const double thr = std::min(tau2, kappa2 * noise + floor2);
        best = choose(fitn, planes, fitr, tol, 0, rows, cols, v, c, R, thr, true, wp, rx, ry);
      }
      if (best < 0) {
        fn = n1;
        ps = ps1;
        best = choose(n1, ps1, r1, nullptr, row0, rows, cols, v, c, 1, tau2, false, wp, rx, ry);
      }
      if (best < 0) continue;
      double nx = fn[best], ny = fn[ps + best], nz = fn[2 * ps + best];
      orient(nx, ny, nz, rx, ry);
      px[0] = static_cast<float>(nx) + 0.0f;
      px[1] = static_cast<float>(ny) + 0.0f;
      px[2] = static_cast<float>(nz) + 0.0f;
    }
  };
#if defined(SNEROADSEG_AVX2_PATHS)
  if (r1_where) {
    buf.state.resize(np);
    unsigned char* const state = buf.state.data();
    share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
      const Block blk = block(job, rows, kJobRows);
      for (std::int64_t v = blk.begin; v < blk.end; ++v) {
        unsigned char* done = state + v * cols;
        if (W.empty(v, 0, cols - 1)) {
          std::fill(out + 3 * v * cols, out + 3 * (v + 1) * cols, 0.0f);
          std::fill(done, done + cols, kDone);
          continue;
        }
        const double ry = (static_cast<double>(v) - K.v0) / K.fy;
        thread_local std::vector<double> thr_row;
        thr_row.resize(static_cast<std::size_t>(cols));
        const float* hm = hmin + v * cols;
        centred_windows_avx2(W.at(v, 0), hm, v - R >= 0 ? hm - R * cols : hm,
                             v + R < rows ? hm + R * cols : hm, fitr + v * cols,
                             fitn + v * cols, planes, tol + v * cols, rxs.data(), ry, cols, tau2,
                             kappa2, floor2, out + 3 * v * cols, done, thr_row.data());
        if (v >= R && v + R < rows)
          shifted_windows_row_avx2(fitn, planes, fitr, tol, cols, v, R, R, cols - R, W.at(v, 0),
                                   thr_row.data(), rxs.data(), ry, out + 3 * v * cols, done);
      }
    });
    // The radius-1 windows around the pixels left and the fallback to them,
    // one block of rows at a time.
    share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
      const Block blk = block(job, rows, kJobRows);
      const std::int64_t row0 = blk.begin - 1;
      thread_local std::vector<float> n1, r1;
      const std::int64_t ps1 = (kJobRows + 2) * cols;  // the block's rows and their neighbours
      n1.resize(static_cast<std::size_t>(4 * ps1));
      r1.resize(static_cast<std::size_t>(ps1));
      fit_r1_around(W, rows, cols, K, state, kDone, blk.begin, blk.end, n1.data(), ps1, r1.data());
      for (std::int64_t v = blk.begin; v < blk.end; ++v) {
        if (W.empty(v, 0, cols - 1)) continue;
        unsigned char* done = state + v * cols;
        if (v >= R && v + R < rows)
          near_rest_row_avx2(n1.data(), ps1, r1.data(), cols, v - row0, R, cols - R, rxs.data(),
                             (static_cast<double>(v) - K.v0) / K.fy, tau2, out + 3 * v * cols, done);
        finish(v, done, n1.data(), ps1, r1.data(), row0);
      }
    });
    return;
  }
#endif
  share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, rows, kJobRows);
    for (std::int64_t v = blk.begin; v < blk.end; ++v) {
      if (W.empty(v, 0, cols - 1)) {
        std::fill(out + 3 * v * cols, out + 3 * (v + 1) * cols, 0.0f);
        continue;
      }
      thread_local std::vector<unsigned char> done;
      done.assign(static_cast<std::size_t>(cols), 0);
#if defined(SNEROADSEG_AVX2_PATHS)
      if (avx2 && !two && v >= 1 && v + 1 < rows)
        near_row_avx2(fitn1, planes, fitr1, cols, v, W.at(v, 0), rxs.data(),
                      (static_cast<double>(v) - K.v0) / K.fy, tau2, out + 3 * v * cols, done.data());
#endif
      finish(v, done.data(), fitn1, planes, fitr1, 0);
    }
  });
}

template void inverse_depth_fit(const float*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);
template void inverse_depth_fit(const double*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
