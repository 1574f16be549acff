// Pass 1 of the inverse-depth fit (normals_fit.hpp) in AVX2: the window
// sums of normals_fit_windows.cpp four rows or four columns at a time, and
// the radius-1 windows summed and solved in one go. Every function is a
// target("avx2") region of its own (the rest of the module stays plain
// x86-64) and gives the same bits as the plain code it names.
#include "normals_fit.hpp"

#if defined(SNEROADSEG_AVX2_PATHS)
#include <immintrin.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

namespace sneroadseg {
namespace normals {
namespace detail {
namespace fit {

namespace {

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

}  // namespace

void horizontal_avx2(const double* x, std::int64_t c0, std::int64_t c1, int r, double* const* h,
                     bool full) {
  static_assert(kGroup == 8, "two quads of rows per group");
  auto quad = full ? horizontal_quad_avx2<false> : horizontal_quad_avx2<true>;
  quad(x, c0, c1, r, 0, h);
  quad(x, c0, c1, r, 4, h + 4 * kH);
}

namespace {

__attribute__((target("avx2"))) inline __m256d L(const double* p) { return _mm256_loadu_pd(p); }

// vertical_slide in AVX2, four columns at a time: the same operations in
// the same order (GCC does not vectorise the plain loop: 22 streams). kMasks
// false: every window of the tile is full, its six mask moments are the
// constants already in s (sliding would leave them unchanged), and only the
// four moments of w slide.
template <bool kMasks>
__attribute__((target("avx2"))) void slide4_avx2(double* const* in, double* const* out, int r,
                                                 std::int64_t n, double* const* s) {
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

}  // namespace

void vertical_slide_avx2(double* const* in, double* const* out, int r, std::int64_t n,
                         double* const* s, bool full) {
  (full ? slide4_avx2<false> : slide4_avx2<true>)(in, out, r, n, s);
}

namespace {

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

}  // namespace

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

// The tile of horizontal(): w of rows y0 .. y0 + kGroup - 1 (the first
// `valid` of them, zeros for the others), columns x0 .. x0 + m - 1, as
// tile[c * kGroup + j] (row j, column x0 + c). In AVX2, 4 x 4 blocks
// transposed in registers. Returns whether every sample of the `valid` rows
// has depth.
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

}  // namespace fit
}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
#endif
