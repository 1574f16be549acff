// Pass 2 of the inverse-depth fit (normals_fit.hpp) in AVX2: the tests of
// choose() and orient() (normals_fit.cpp) for four neighbouring pixels at a
// time; choose_row finishes the pixels these leave. Every function is a
// target("avx2") region of its own and gives the same bits as choose_row.
#include "normals_fit.hpp"

#if defined(SNEROADSEG_AVX2_PATHS)
#include <immintrin.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "parallel.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {
namespace fit {

namespace {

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
}  // namespace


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
namespace {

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

// Row v of choose_wide_avx2.
void choose_wide_row_avx2(const Fits& f, std::int64_t v, unsigned char* done) {
  const std::int64_t rows = f.rows, cols = f.cols;
  const int R = f.R;
  float* const out = f.out + 3 * v * cols;
  if (f.W.empty(v, 0, cols - 1)) {
    std::fill(out, out + 3 * cols, 0.0f);
    std::fill(done, done + cols, kDone);
    return;
  }
  const double ry = f.ry(v);
  thread_local std::vector<double> thr_row;
  thr_row.resize(static_cast<std::size_t>(cols));
  const float* hm = f.hmin + v * cols;
  centred_windows_avx2(f.W.at(v, 0), hm, v - R >= 0 ? hm - R * cols : hm,
                       v + R < rows ? hm + R * cols : hm, f.fitr + v * cols, f.fitn + v * cols,
                       f.planes, f.tol + v * cols, f.rxs, ry, cols, f.tau2, f.kappa2, f.floor2,
                       out, done, thr_row.data());
  if (v >= R && v + R < rows)
    shifted_windows_row_avx2(f.fitn, f.planes, f.fitr, f.tol, cols, v, R, R, cols - R,
                             f.W.at(v, 0), thr_row.data(), f.rxs, ry, out, done);
}

// Rows b0 .. b1 - 1 of choose_near_avx2.
void choose_near_block_avx2(const Fits& f, unsigned char* state, std::int64_t b0,
                            std::int64_t b1) {
  const std::int64_t cols = f.cols, row0 = b0 - 1;
  thread_local std::vector<float> n1, r1;
  const std::int64_t ps1 = (kJobRows + 2) * cols;  // the block's rows and their neighbours
  n1.resize(static_cast<std::size_t>(4 * ps1));
  r1.resize(static_cast<std::size_t>(ps1));
  fit_r1_around(f.W, f.rows, cols, f.K, state, kDone, b0, b1, n1.data(), ps1, r1.data());
  for (std::int64_t v = b0; v < b1; ++v) {
    if (f.W.empty(v, 0, cols - 1)) continue;
    unsigned char* done = state + v * cols;
    if (v >= f.R && v + f.R < f.rows)
      near_rest_row_avx2(n1.data(), ps1, r1.data(), cols, v - row0, f.R, cols - f.R, f.rxs,
                         f.ry(v), f.tau2, f.out + 3 * v * cols, done);
    choose_row(f, v, done, n1.data(), ps1, r1.data(), row0);
  }
}

}  // namespace

// Pass 2 with R > 1, first part, rows in jobs of kJobRows: every pixel
// without depth or with a good window of radius R (the centred one, then
// the shifted ones) is written and marked kDone in state[]; the others are
// marked kNear (or left kCentreTested or 0 at the image border).
void choose_wide_avx2(const Fits& f, unsigned char* state, int num_threads) {
  share_jobs(block_count(f.rows, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, f.rows, kJobRows);
    for (std::int64_t v = blk.begin; v < blk.end; ++v)
      choose_wide_row_avx2(f, v, state + v * f.cols);
  });
}

// Pass 2 with R > 1, second part: the radius-1 windows around the pixels
// left and the fallback to them (near_rest_row_avx2, then choose_row for
// what it leaves), one block of rows at a time.
void choose_near_avx2(const Fits& f, unsigned char* state, int num_threads) {
  share_jobs(block_count(f.rows, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, f.rows, kJobRows);
    choose_near_block_avx2(f, state, blk.begin, blk.end);
  });
}

}  // namespace fit
}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
#endif
