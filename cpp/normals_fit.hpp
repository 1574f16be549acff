// Internals of the inverse-depth plane fit (inverse_depth_fit), shared by its
// files. Not public API. The fit runs in passes, each a named function:
//
//   pass 0  invert_depth (normals_fit.cpp): w = 1/z in a zero frame, and the
//           columns with depth of each row;
//   pass 1  fit_windows_r1, fit_windows_wide (normals_fit_windows.cpp): the
//           window sums and the plane of every window, radius 1 and R;
//   pass 2  choose_rows (normals_fit.cpp), choose_wide_avx2 and
//           choose_near_avx2 (normals_fit_choose_avx2.cpp): per pixel, the
//           window that does not straddle a depth edge, and its normal.
//
// The plain code is in normals_fit.cpp and normals_fit_windows.cpp; the
// hand-written AVX2 code (target("avx2") functions, used where
// cpu_has_avx2() holds) in normals_fit_windows_avx2.cpp and
// normals_fit_choose_avx2.cpp. Each AVX2 function performs the same IEEE
// operations in the same order as the plain code it replaces, so the bits
// are the same (tests/test_avx2_paths.py compares them).
#pragma once
#include <cmath>
#include <cstdint>
#include <limits>

#include "clones.hpp"
#include "normals_common.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {
namespace fit {

constexpr std::int64_t kRowBlock = 64;   // vertical restarts; the parallel unit
constexpr std::int64_t kColBlock = 64;   // horizontal restarts
constexpr std::int64_t kTileCols = 64;   // a multiple of kColBlock; keeps a tile in L2

// The six horizontal window sums of one row and the ten 2-D moments.
enum H { HbM, HrM, HqM, HbW, HrW, HbWW, kH };
enum M { N, SU, SUU, SV, SUV, SVV, SW, SWU, SWV, SWW, kM };

// Rows of the tile that horizontal() sums at once (the vector lanes).
constexpr int kGroup = 8;

// Rows per job of the row-wise passes: 32 rows of a 1242-pixel image are
// about 0.2 ms of work.
constexpr std::int64_t kJobRows = 32;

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

// A window without depth has no fit, and no pass reads it: every window
// that pass 2 looks at for a pixel (centred on it or shifted by the radius)
// holds that pixel, so it has depth. Such windows are neither computed nor
// written; their entries in the buffers keep whatever an earlier call left.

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

// Pass 2's progress per pixel on its AVX2 paths: 0 untested, kDone written,
// kCentreTested (R > 1) its centred window of radius R is not good,
// kNear (R > 1) no window of radius R is good: radius 1 decides.
constexpr unsigned char kDone = 1, kCentreTested = 2, kNear = 3;

// What pass 2 reads and writes, shared by its plain and AVX2 paths.
struct Fits {
  Inverse W;
  const Intrinsics& K;
  std::int64_t rows, cols;
  std::int64_t planes;         // plane stride of the image-sized fits (nx, ny, nz, len)
  int R;
  const float *fitn, *fitr;    // the windows of radius R (fit_row_body's nrm and rho2)
  const double* tol;           // R > 1: their pixel-on-plane tolerance
  const float* hmin;           // R > 1: per row, min3_row of fitr
  const float *fitn1, *fitr1;  // the windows of radius 1 over the image (R = 1, or R > 1
                               // without AVX2; with AVX2 fit_r1_around computes them)
  const double* rxs;           // (c - u0) / fx per column
  double tau2, floor2, kappa2;  // squares of kEdgeTolerance, kNoiseFloor, kNoiseFactor
  float* out;                   // rows x cols x 3
  double ry(std::int64_t v) const { return (static_cast<double>(v) - K.v0) / K.fy; }
};

// Pass 1 (normals_fit_windows.cpp): the plane of every window of radius 1
// (fit_windows_r1) or of radius r > 1 with its pixel-on-plane tolerance
// (fit_windows_wide), into image-sized planes (fit_row_body's layout).
void fit_windows_r1(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                    float* fitn, float* fitr, int num_threads);
void fit_windows_wide(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                      int r, float* fitn, float* fitr, double* tol, int num_threads);
// The moments s of a row of windows of radius r slid one row down: rows
// `in` enter, rows `out` leave (horizontal sums, planes H). Also the tail of
// vertical_slide_avx2.
void vertical_slide(double* const* in, double* const* out, int r, std::int64_t n,
                    double* const* s);

// Pass 2, plain (normals_fit.cpp): choose() and orient() for the pixels of
// row v not marked kDone in done[] (without AVX2: all of them); n1 / r1 hold
// the radius-1 windows of the rows from row0 on (plane stride ps1).
void choose_row(const Fits& f, std::int64_t v, const unsigned char* done, const float* n1,
                std::int64_t ps1, const float* r1, std::int64_t row0);

#if defined(SNEROADSEG_AVX2_PATHS)
// Pass 1 in AVX2 (normals_fit_windows_avx2.cpp), each the same bits as the
// plain function named.
// horizontal_group for one group of tile rows; full: every sample of the
// tile has depth (the mask sums are then written as constants).
void horizontal_avx2(const double* x, std::int64_t c0, std::int64_t c1, int r, double* const* h,
                     bool full);
// vertical_slide; full: every window of the tile is full (only the sums of w slide).
void vertical_slide_avx2(double* const* in, double* const* out, int r, std::int64_t n,
                         double* const* s, bool full);
// transpose_group.
bool transpose_group_avx2(const Inverse& W, std::int64_t y0, int valid, std::int64_t x0,
                          std::int64_t m, double* tile);
// The radius-1 windows centred at (v, c0 .. c1 - 1): fit_windows_r1's bits.
void fit_run_r1_avx2(const Inverse& W, const double* cu, double rv, double fx, double fy,
                     std::int64_t v, std::int64_t c0, std::int64_t c1, float* fitn,
                     std::int64_t ps, float* fitr);
// The radius-1 windows that pass 2 reads for the undecided pixels of rows b0 .. b1 - 1.
void fit_r1_around(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                   const unsigned char* state, unsigned char done_mark, std::int64_t b0,
                   std::int64_t b1, float* fitn, std::int64_t ps, float* fitr);

// Pass 2 in AVX2 (normals_fit_choose_avx2.cpp), the same bits as choose_row.
// R = 1, row v (1 <= v < rows - 1): the pixels decided four at a time.
void near_row_avx2(const float* fitn1, std::int64_t ps, const float* fitr1, std::int64_t cols,
                   std::int64_t v, const double* wrow, const double* rxs, double ry, double tau2,
                   float* out, unsigned char* done);
// R > 1: every pixel that the windows of radius R decide, then (choose_near_avx2)
// the radius-1 windows around the others and the fallback to them; state[]
// holds each pixel's progress between the two.
void choose_wide_avx2(const Fits& f, unsigned char* state, int num_threads);
void choose_near_avx2(const Fits& f, unsigned char* state, int num_threads);
#endif

}  // namespace fit
}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
