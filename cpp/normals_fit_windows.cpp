// Pass 1 of the inverse-depth fit (normals_fit.hpp), plain code: the window
// sums and the plane of every window, at radius 1 (direct sums) and at a
// radius r > 1 (sliding sums over tiles). The AVX2 twins of the hot loops
// are in normals_fit_windows_avx2.cpp.
//
// Sliding sums: box S = sum x, ramp R = sum i x and quad Q = sum i^2 x over
// i = -r..r of a window row; one step along gives
// S' = S + x_in - x_out, R' = R - S' + (r+1) x_in + r x_out and
// Q' = Q - 2 R' - S' + (r+1)^2 x_in - r^2 x_out. They restart (a direct sum)
// every kColBlock columns and kRowBlock rows (normals_fit.cpp).
#include <algorithm>
#include <cstdint>
#include <vector>

#include "normals_fit.hpp"
#include "parallel.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {
namespace fit {

namespace {

// Horizontal sums of kGroup rows at once, on a tile transposed to [column][row]
// so that the rows are the vector lanes (the sums along a row are a chain of
// dependent additions; independent rows hide its latency). x is the tile,
// x[c * kGroup + j] = w of row j at column c0 - r + c. Columns [c0, c1) of the
// image; h[j * kH + p][k] receives plane p of row j at column c0 + k.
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

// Horizontal sums of one group of tile rows: AVX2 where the CPU has it.
// full: every sample of the tile has depth (the AVX2 path then writes the
// mask sums as constants; the plain path sums them anyway).
void horizontal(const double* x, std::int64_t c0, std::int64_t c1, int r, double* const* h,
                bool full) {
#if defined(SNEROADSEG_AVX2_PATHS)
  if (cpu_has_avx2()) {
    horizontal_avx2(x, c0, c1, r, h, full);
    return;
  }
#endif
  (void)full;
  horizontal_group(x, c0, c1, r, h);
}

// Vertical sums of the horizontal sums: row j of plane p is hrow(j)[p]. The
// same box / ramp / quad updates as horizontal(), vectorised across columns.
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

}  // namespace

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

namespace {

// One row down: AVX2 where the CPU has it.
// full: every window of the tile is full (see vertical_slide_avx2).
void slide(double* const* in, double* const* out, int r, std::int64_t n, double* const* s,
           bool full) {
#if defined(SNEROADSEG_AVX2_PATHS)
  if (cpu_has_avx2()) {
    vertical_slide_avx2(in, out, r, n, s, full);
    return;
  }
#endif
  (void)full;
  vertical_slide(in, out, r, n, s);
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

}  // namespace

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
    // Windows without depth are not written (see normals_fit.hpp).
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

namespace {

// The tile of horizontal(): w of rows y0 .. y0 + kGroup - 1 (the first
// `valid` of them, zeros for the others), columns x0 .. x0 + m - 1, as
// tile[c * kGroup + j] (row j, column x0 + c). Returns whether every sample
// of the `valid` rows has depth.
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

// One job of fit_windows_wide: rows b0 .. b1 - 1 and columns c0 .. c1 - 1 of
// the image, and the rows with depth among b0 - r .. b1 + r - 1 in the
// tile's columns and their frame: first .. last (first > last: none).
struct Tile {
  std::int64_t b0, b1, c0, c1, first, last;
  std::int64_t n() const { return c1 - c0; }
};

Tile tile_of(const Inverse& W, std::int64_t rows, std::int64_t cols, int r, int unit) {
  const std::int64_t col_tiles = (cols + kTileCols - 1) / kTileCols;
  Tile t;
  t.b0 = (unit / col_tiles) * kRowBlock;
  t.b1 = std::min(rows, t.b0 + kRowBlock);
  t.c0 = (unit % col_tiles) * kTileCols;
  t.c1 = std::min(cols, t.c0 + kTileCols);
  t.first = t.b1 + r;
  t.last = t.b0 - r - 1;
  for (std::int64_t y = t.b0 - r; y < t.b1 + r; ++y) {
    if (W.empty(y, t.c0 - r, t.c1 + r - 1)) continue;
    t.first = std::min(t.first, y);
    t.last = y;
  }
  return t;
}

// Per-thread buffers of fit_windows_wide, kept between calls: the
// horizontal sums of the tile's rows (hptr[j * kH + p]: plane p of row
// b0 - r + j), the transposed tile, the ten moments of a row of windows
// (sp), the rows of the first window (vertical_direct) and c - u0.
struct WideScratch {
  std::vector<double> hbuf, tile, sbuf, cu;
  std::vector<double*> hptr;
  std::vector<double* const*> window;
  double* sp[kM];

  void size_for(int r) {
    const std::int64_t hrows_al = (kRowBlock + 2 * r + kGroup - 1) / kGroup * kGroup;
    hbuf.resize(static_cast<std::size_t>(hrows_al * kH * kTileCols));
    hptr.resize(static_cast<std::size_t>(hrows_al * kH));
    for (std::int64_t j = 0; j < hrows_al; ++j)
      for (int p = 0; p < kH; ++p) hptr[j * kH + p] = hbuf.data() + (j * kH + p) * kTileCols;
    tile.resize(static_cast<std::size_t>((kTileCols + 2 * r) * kGroup));
    sbuf.resize(static_cast<std::size_t>(kM * kTileCols));
    for (int p = 0; p < kM; ++p) sp[p] = sbuf.data() + p * kTileCols;
    window.resize(static_cast<std::size_t>(2 * r + 1));
    cu.resize(static_cast<std::size_t>(kTileCols));
  }
};

// The horizontal sums of the tile's rows b0 - r .. b1 + r - 1 (zero rows
// outside the image), kGroup rows at a time; the groups outside first ..
// last are zeros. Returns `full`: every sample the tile's windows hold has
// depth, so every window's six mask moments are those of a full window
// (the AVX2 paths write them as constants) and only the sums of w need
// computing.
bool horizontal_tile(const Inverse& W, const Tile& t, int r, WideScratch& s) {
  const std::int64_t n = t.n();
  const std::int64_t need = (t.b1 - t.b0) + 2 * r;
  bool full = true;
  for (std::int64_t g = 0; g < need; g += kGroup) {
    const std::int64_t y0 = t.b0 - r + g;  // the group's first row
    if (y0 + kGroup - 1 < t.first || y0 > t.last) {
      std::fill(s.hptr[g * kH], s.hptr[g * kH] + kGroup * kH * kTileCols, 0.0);
      full = false;
      continue;
    }
    const bool group_full = transpose_group(
        W, y0, static_cast<int>(std::min<std::int64_t>(kGroup, need - g)), t.c0 - r, n + 2 * r,
        s.tile.data());
    full = full && group_full;
    horizontal(s.tile.data(), t.c0, t.c1, r, s.hptr.data() + g * kH, group_full);
  }
  return full;
}

// The tile's windows row by row: their moments (a direct sum at row b0,
// then one slide per row) and their planes and tolerances.
void vertical_tile(const Tile& t, int r, bool full, WideScratch& s, std::int64_t rows,
                   std::int64_t cols, const Intrinsics& K, float* fitn, float* fitr,
                   double* tol) {
  const std::int64_t n = t.n();
  double* const* hptr = s.hptr.data();
  for (std::int64_t k = 0; k < n; ++k) s.cu[k] = static_cast<double>(t.c0 + k) - K.u0;
  bool started = false;
  for (std::int64_t v = t.b0; v < t.b1; ++v) {
    const std::int64_t j = v - t.b0;  // hrow index of row v - r
    if (v + r < t.first || v - r > t.last) continue;  // a window without depth: not written
    if (v == t.b0) {
      for (int i = 0; i <= 2 * r; ++i) s.window[i] = hptr + (j + i) * kH;
      vertical_direct(s.window.data(), r, n, s.sp);
    } else {
      if (!started) {
        for (double* p : s.sp) std::fill(p, p + n, 0.0);
      }
      slide(hptr + (j + 2 * r) * kH, hptr + (j - 1) * kH, r, n, s.sp, full);
    }
    started = true;
    const std::int64_t idx = v * cols + t.c0;
    fit_row_tol(s.sp, s.cu.data(), static_cast<double>(v) - K.v0, K.fx, K.fy, n, fitn + idx,
                rows * cols, fitr + idx, tol + idx);
  }
}

}  // namespace

// Pass 1 for a radius r > 1: the moments of every window of radius r, its
// plane and its pixel-on-plane tolerance, one job per (row block, column
// tile).
//
// Empty rows cost nothing and change no bit: the horizontal sums of an empty
// row are exact zeros (sums of +0), so they are written as zeros; while the
// window has seen only empty rows every vertical sum is still +0, so the
// sums start from zeros at the first row that brings depth, as the full
// computation would; and the windows that see no depth at all are neither
// computed nor written (nothing reads them, see normals_fit.hpp).
void fit_windows_wide(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                      int r, float* fitn, float* fitr, double* tol, int num_threads) {
  const std::int64_t row_blocks = (rows + kRowBlock - 1) / kRowBlock;
  const std::int64_t col_tiles = (cols + kTileCols - 1) / kTileCols;
  share_jobs(static_cast<int>(row_blocks * col_tiles), num_threads, [&](int unit) {
    thread_local WideScratch s;
    s.size_for(r);
    const Tile t = tile_of(W, rows, cols, r, unit);
    if (t.first > t.last) return;  // no window of the tile has depth: none is written
    const bool full = horizontal_tile(W, t, r, s);
    vertical_tile(t, r, full, s, rows, cols, K, fitn, fitr, tol);
  });
}

}  // namespace fit
}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
