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
//
// This file holds the driver (inverse_depth_fit), pass 0 and the plain code
// of pass 2; normals_fit.hpp lists the passes and the other files.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "normals_fit.hpp"
#include "parallel.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {
namespace fit {

namespace {

// Whether the hand-written AVX2 paths run: built in, and the CPU has AVX2.
bool avx2_paths() {
#if defined(SNEROADSEG_AVX2_PATHS)
  return cpu_has_avx2();
#else
  return false;
#endif
}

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

// The buffers of one call, sized for the passes that run (r1_where: the
// radius-1 fits are not computed over the whole image, see
// inverse_depth_fit). Per window centre and radius (R, and 1 where R > 1)
// the unit normal (unoriented) and rho^2 (NaN = no fit); every element that
// pass 2 reads is written before (the fits of windows that no pixel with
// depth looks at are not). The buffers of images up to kKeepBytes stay with
// the calling thread (a fresh allocation costs more in page faults than
// the whole estimate); larger ones are `local`, the caller's.
FitBuffers& fit_buffers(std::int64_t rows, std::int64_t cols, int R, bool r1_where,
                        FitBuffers& local) {
  const std::int64_t stride = cols + 2 * R;
  const std::size_t nw = static_cast<std::size_t>((rows + 2 * R) * stride);
  const std::size_t np = static_cast<std::size_t>(rows * cols);
  constexpr std::size_t kKeepBytes = std::size_t(96) << 20;
  thread_local FitBuffers kept;
  FitBuffers& buf = (nw * 8 + np * 52 <= kKeepBytes) ? kept : local;
  buf.w.resize(nw);
  buf.lo.resize(static_cast<std::size_t>(rows));
  buf.hi.resize(static_cast<std::size_t>(rows));
  buf.n.resize(4 * np);
  buf.r.resize(np);
  if (R > 1) {
    if (!r1_where) {
      buf.n1.resize(4 * np);
      buf.r1.resize(np);
    }
    buf.m.resize(np);
    buf.tol.resize(np);
  }
  if (r1_where) buf.state.resize(np);
  return buf;
}

// Pass 0, jobs of kJobRows rows of the framed image: w = 1/z of every row
// into buf.w (zeros in the frame of R pixels) and each row's first and
// last column with depth into buf.lo, buf.hi.
template <typename T>
Inverse invert_depth(const T* depth, std::int64_t rows, std::int64_t cols, int R, FitBuffers& buf,
                     int num_threads) {
  const std::int64_t stride = cols + 2 * R;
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
  return Inverse{buf.w.data(), stride, R, rows, buf.lo.data(), buf.hi.data()};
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

// Pass 1: the planes of the windows of radius R into buf.n / buf.r (and
// buf.tol), of radius 1 into buf.n1 / buf.r1 where R > 1 and not r1_where;
// then, for R > 1, min3_row of every row that a pixel with depth reads.
void fit_windows(const Inverse& W, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                 int R, bool r1_where, FitBuffers& buf, int num_threads) {
  if (R == 1) {
    fit_windows_r1(W, rows, cols, K, buf.n.data(), buf.r.data(), num_threads);
    return;
  }
  const float* const fitr = buf.r.data();
  float* const hmin = buf.m.data();
  fit_windows_wide(W, rows, cols, K, R, buf.n.data(), buf.r.data(), buf.tol.data(), num_threads);
  if (!r1_where) fit_windows_r1(W, rows, cols, K, buf.n1.data(), buf.r1.data(), num_threads);
  share_jobs(block_count(rows, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, rows, kJobRows);
    for (std::int64_t v = blk.begin; v < blk.end; ++v) {
      // Read only for pixels with depth in rows v and v +- R.
      if (W.empty(v - R, 0, cols - 1) && W.empty(v, 0, cols - 1) && W.empty(v + R, 0, cols - 1))
        continue;
      min3_row(fitr + v * cols, cols, R, hmin + v * cols);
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

// Pass 2 without the AVX2 paths of R > 1, jobs of kJobRows rows: choose_row
// for every pixel of each row with depth; at R = 1 with AVX2,
// near_row_avx2 decides most of them first.
void choose_rows(const Fits& f, bool avx2, int num_threads) {
  (void)avx2;
  share_jobs(block_count(f.rows, kJobRows), num_threads, [&](int job) {
    const Block blk = block(job, f.rows, kJobRows);
    for (std::int64_t v = blk.begin; v < blk.end; ++v) {
      float* const out = f.out + 3 * v * f.cols;
      if (f.W.empty(v, 0, f.cols - 1)) {
        std::fill(out, out + 3 * f.cols, 0.0f);
        continue;
      }
      thread_local std::vector<unsigned char> done;
      done.assign(static_cast<std::size_t>(f.cols), 0);
#if defined(SNEROADSEG_AVX2_PATHS)
      if (avx2 && f.R == 1 && v >= 1 && v + 1 < f.rows)
        near_row_avx2(f.fitn1, f.planes, f.fitr1, f.cols, v, f.W.at(v, 0), f.rxs, f.ry(v), f.tau2,
                      out, done.data());
#endif
      choose_row(f, v, done.data(), f.fitn1, f.planes, f.fitr1, 0);
    }
  });
}

}  // namespace

// Pass 2, per pixel. With R > 1: a window of radius R that holds no
// structure beyond the local noise (rho^2 <= kappa^2 min rho^2 of the
// nine + floor^2, never above the edge tolerance) and whose plane the
// pixel lies on, the centred one first. Else, as for R = 1: the centred
// 3 x 3 window unless it straddles an edge (rho > tolerance), then the
// best of the nine 3 x 3 windows that hold the pixel. With AVX2 the same
// tests run for four neighbouring pixels at a time (the centred windows,
// then the shifted ones, then radius 1), with choose_row at the image
// border and without AVX2; the same bits either way.
void choose_row(const Fits& f, std::int64_t v, const unsigned char* done, const float* n1,
                std::int64_t ps1, const float* r1, std::int64_t row0) {
  const std::int64_t rows = f.rows, cols = f.cols, ps = f.planes;
  const int R = f.R;
  const float* const fitn = f.fitn;
  const float* const hmin = f.hmin;
  const double tau2 = f.tau2;
  const double ry = f.ry(v);
  for (std::int64_t c = 0; c < cols; ++c) {
    // Most pixels are done (on the AVX2 paths): skip them eight at a time.
    static_assert(kDone == 1, "eight kDone bytes are 0x0101010101010101");
    std::uint64_t eight;
    if (c + 8 <= cols && (std::memcpy(&eight, done + c, 8), eight == 0x0101010101010101ULL)) {
      c += 7;
      continue;
    }
    if (done[c] == kDone) continue;
    float* px = f.out + 3 * (v * cols + c);
    px[0] = px[1] = px[2] = 0.0f;
    const double wp = *f.W.at(v, c);
    if (!(wp > 0)) continue;
    const double rx = f.rxs[c];
    std::int64_t best = -1;
    if (R > 1) {
      float m = hmin[v * cols + c];
      if (v - R >= 0 && hmin[(v - R) * cols + c] < m) m = hmin[(v - R) * cols + c];
      if (v + R < rows && hmin[(v + R) * cols + c] < m) m = hmin[(v + R) * cols + c];
      const double noise = static_cast<double>(m);
      const double thr = std::min(tau2, f.kappa2 * noise + f.floor2);
      best = choose(fitn, ps, f.fitr, f.tol, 0, rows, cols, v, c, R, thr, true, wp, rx, ry);
    }
    const float* fn = fitn;
    std::int64_t fps = ps;
    if (best < 0) {
      fn = n1;
      fps = ps1;
      best = choose(n1, ps1, r1, nullptr, row0, rows, cols, v, c, 1, tau2, false, wp, rx, ry);
    }
    if (best < 0) continue;
    double nx = fn[best], ny = fn[fps + best], nz = fn[2 * fps + best];
    orient(nx, ny, nz, rx, ry);
    px[0] = static_cast<float>(nx) + 0.0f;
    px[1] = static_cast<float>(ny) + 0.0f;
    px[2] = static_cast<float>(nz) + 0.0f;
  }
}

}  // namespace fit

// The driver: pass 0, pass 1, pass 2, each a set of jobs of whole rows (or
// row-block tiles) that reads only what the pass before it wrote.
template <typename T>
void inverse_depth_fit(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                       int radius, int num_threads, float* out) {
  using namespace fit;
  const int R = radius;
  const bool two = R > 1;
  // About 14 ns per pixel at radius 1 and 24 above on one thread (AMD EPYC,
  // real depth, bench/real_normals.py), whatever the radius (sliding sums).
  const double pixels = static_cast<double>(static_cast<std::size_t>(rows * cols));
  num_threads = threads_for(num_threads, 1e-6 * (two ? 24.0 : 14.0) * pixels);
  const bool avx2 = avx2_paths();
  // With AVX2 and R > 1, pass 2 first decides every pixel it can with the
  // windows of radius R, and the windows of radius 1 are computed only
  // around the pixels left, block by block (fit_r1_around).
  const bool r1_where = two && avx2;
  FitBuffers local;
  FitBuffers& buf = fit_buffers(rows, cols, R, r1_where, local);
  const Inverse W = invert_depth(depth, rows, cols, R, buf, num_threads);
  fit_windows(W, rows, cols, K, R, r1_where, buf, num_threads);
  std::vector<double> rxs(static_cast<std::size_t>(cols));
  for (std::int64_t c = 0; c < cols; ++c) rxs[c] = (static_cast<double>(c) - K.u0) / K.fx;
  const Fits f{W, K, rows, cols, rows * cols, R, buf.n.data(), buf.r.data(),
               two ? buf.tol.data() : nullptr, two ? buf.m.data() : nullptr,
               two ? buf.n1.data() : buf.n.data(), two ? buf.r1.data() : buf.r.data(),
               rxs.data(), kEdgeTolerance * kEdgeTolerance, kNoiseFloor * kNoiseFloor,
               kNoiseFactor * kNoiseFactor, out};
#if defined(SNEROADSEG_AVX2_PATHS)
  if (r1_where) {
    choose_wide_avx2(f, buf.state.data(), num_threads);
    choose_near_avx2(f, buf.state.data(), num_threads);
    return;
  }
#endif
  choose_rows(f, avx2, num_threads);
}

template void inverse_depth_fit(const float*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);
template void inverse_depth_fit(const double*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
