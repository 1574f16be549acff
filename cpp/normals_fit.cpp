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
#include <limits>
#include <vector>

#include "clones.hpp"
#include "normals_common.hpp"
#include "parallel.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {

namespace {

constexpr std::int64_t kRowBlock = 32;   // vertical restarts; the parallel unit
constexpr std::int64_t kColBlock = 64;   // horizontal restarts
constexpr std::int64_t kTileCols = 128;  // a multiple of kColBlock; keeps a tile in L2

// The six horizontal window sums of one row and the ten 2-D moments.
enum H { HbM, HrM, HqM, HbW, HrW, HbWW, kH };
enum M { N, SU, SUU, SV, SUV, SVV, SW, SWU, SWV, SWW, kM };

// Horizontal sums over columns [c0, c1) of one padded row (x[c] is column c,
// readable from c - r to c + r). Box S = sum x, ramp R = sum i x, quad
// Q = sum i^2 x over i = -r..r; the updates are R' = R - S' + (r+1) x_in + r x_out
// and Q' = Q - 2 R' - S' + (r+1)^2 x_in - r^2 x_out.
void horizontal(const double* w, std::int64_t c0, std::int64_t c1, int r, double* const* h) {
  const double r1 = r + 1, rr = r, r1sq = double(r + 1) * (r + 1), rsq = double(r) * r;
  double sm = 0, rm = 0, qm = 0, sw = 0, rw = 0, sww = 0;
  for (std::int64_t c = c0; c < c1; ++c) {
    if (c % kColBlock == 0) {
      sm = rm = qm = sw = rw = sww = 0.0;
      for (int i = -r; i <= r; ++i) {
        const double x = w[c + i];
        const double m = x > 0 ? 1.0 : 0.0;
        sm = sm + m;
        rm = rm + double(i) * m;
        qm = qm + double(i * i) * m;
        sw = sw + x;
        rw = rw + double(i) * x;
        sww = sww + x * x;
      }
    } else {
      const double xi = w[c + r], xo = w[c - r - 1];
      const double mi = xi > 0 ? 1.0 : 0.0, mo = xo > 0 ? 1.0 : 0.0;
      sm = (sm + mi) - mo;
      rm = ((rm - sm) + r1 * mi) + rr * mo;
      qm = (((qm - 2.0 * rm) - sm) + r1sq * mi) - rsq * mo;
      sw = (sw + xi) - xo;
      rw = ((rw - sw) + r1 * xi) + rr * xo;
      sww = (sww + xi * xi) - xo * xo;
    }
    const std::int64_t k = c - c0;
    h[HbM][k] = sm;
    h[HrM][k] = rm;
    h[HqM][k] = qm;
    h[HbW][k] = sw;
    h[HrW][k] = rw;
    h[HbWW][k] = sww;
  }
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

SNEROADSEG_CLONES
void vertical_direct(double* const* const* hrows, int r, std::int64_t n, double* const* s) {
  for (int p = 0; p < kM; ++p) std::fill(s[p], s[p] + n, 0.0);
  for (int i = -r; i <= r; ++i) {
    double* const* h = hrows[i + r];
    const double di = i, dii = double(i * i);
    for (std::int64_t k = 0; k < n; ++k) {
      s[N][k] = s[N][k] + h[HbM][k];
      s[SU][k] = s[SU][k] + h[HrM][k];
      s[SUU][k] = s[SUU][k] + h[HqM][k];
      s[SV][k] = s[SV][k] + di * h[HbM][k];
      s[SUV][k] = s[SUV][k] + di * h[HrM][k];
      s[SVV][k] = s[SVV][k] + dii * h[HbM][k];
      s[SW][k] = s[SW][k] + h[HbW][k];
      s[SWU][k] = s[SWU][k] + h[HrW][k];
      s[SWV][k] = s[SWV][k] + di * h[HbW][k];
      s[SWW][k] = s[SWW][k] + h[HbWW][k];
    }
  }
}

SNEROADSEG_CLONES
void vertical_slide(double* const* in, double* const* out, int r, std::int64_t n,
                    double* const* s) {
  const double r1 = r + 1, rr = r, r1sq = double(r + 1) * (r + 1), rsq = double(r) * r;
  for (std::int64_t k = 0; k < n; ++k) {
    const double bi = in[HbM][k], bo = out[HbM][k];
    s[N][k] = (s[N][k] + bi) - bo;
    s[SU][k] = (s[SU][k] + in[HrM][k]) - out[HrM][k];
    s[SUU][k] = (s[SUU][k] + in[HqM][k]) - out[HqM][k];
    s[SV][k] = ((s[SV][k] - s[N][k]) + r1 * bi) + rr * bo;
    s[SVV][k] = (((s[SVV][k] - 2.0 * s[SV][k]) - s[N][k]) + r1sq * bi) - rsq * bo;
    s[SUV][k] = ((s[SUV][k] - s[SU][k]) + r1 * in[HrM][k]) + rr * out[HrM][k];
    const double wi = in[HbW][k], wo = out[HbW][k];
    s[SW][k] = (s[SW][k] + wi) - wo;
    s[SWU][k] = (s[SWU][k] + in[HrW][k]) - out[HrW][k];
    s[SWV][k] = ((s[SWV][k] - s[SW][k]) + r1 * wi) + rr * wo;
    s[SWW][k] = (s[SWW][k] + in[HbWW][k]) - out[HbWW][k];
  }
}

// The plane of one window: its unit normal (not yet oriented) and the
// unbiased relative residual rho^2 = SSR / ((n - 3) wbar^2) (+inf for n = 3).
// cu = c - u0 and rv = v - v0 of the window's centre. Returns false where
// the valid pixels are collinear (or there are fewer than three).
inline bool fit_window(const double* m, double cu, double rv, double fx, double fy, float* nrm,
                       float* rho2) {
  const double n = m[N], su = m[SU], sv = m[SV], sw = m[SW];
  // The pixel moments are small integers: A, B, C and det are exact.
  const double A = n * m[SUU] - su * su;
  const double B = n * m[SUV] - su * sv;
  const double C = n * m[SVV] - sv * sv;
  const double det = A * C - B * B;
  if (!(det > 0)) return false;
  const double Fu = n * m[SWU] - su * sw;
  const double Fv = n * m[SWV] - sv * sw;
  const double a = (C * Fu - B * Fv) / det;
  const double b = (A * Fv - B * Fu) / det;
  const double nx = a * fx;
  const double ny = b * fy;
  const double nz = (sw / n - a * (cu + su / n)) - b * (rv + sv / n);
  const double len = std::sqrt(nx * nx + ny * ny + nz * nz);
  if (!(len > 0) || !(len <= std::numeric_limits<double>::max())) return false;
  double x = nx / len, y = ny / len, z = nz / len;
  // The sliding sums leave rounding residues of ~1e-16; a component below
  // kSnap is such a residue (an exact wall gives an exact axis).
  constexpr double kSnap = 1e-10;
  if (std::fabs(x) < kSnap) x = 0.0;
  if (std::fabs(y) < kSnap) y = 0.0;
  if (std::fabs(z) < kSnap) z = 0.0;
  nrm[0] = static_cast<float>(x);
  nrm[1] = static_cast<float>(y);
  nrm[2] = static_cast<float>(z);
  const double nssr = (n * m[SWW] - sw * sw) - (a * Fu + b * Fv);
  *rho2 = n > 3 ? static_cast<float>((nssr * n) / ((n - 3.0) * (sw * sw)))
                : std::numeric_limits<float>::infinity();
  if (std::isnan(*rho2)) *rho2 = std::numeric_limits<float>::infinity();
  return true;
}

}  // namespace

template <typename T>
void inverse_depth_fit(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                       int radius, int num_threads, float* out) {
  const int r = radius;
  const int threads = resolve_threads(num_threads);
  const std::int64_t stride = cols + 2 * r;
  // w = 1/z in a zero frame of r pixels; 0 = no depth.
  std::vector<double> wimg(static_cast<std::size_t>((rows + 2 * r) * stride), 0.0);
  auto wat = [&](std::int64_t v, std::int64_t c) { return wimg.data() + (v + r) * stride + (c + r); };
  // Per window centre: unit normal (unoriented) and rho^2; NaN rho = no fit.
  std::vector<float> fitn(static_cast<std::size_t>(rows * cols * 3), 0.0f);
  std::vector<float> fitr(static_cast<std::size_t>(rows * cols),
                          std::numeric_limits<float>::quiet_NaN());
  const std::int64_t row_blocks = (rows + kRowBlock - 1) / kRowBlock;
  const std::int64_t col_tiles = (cols + kTileCols - 1) / kTileCols;
  const double tau2 = kEdgeTolerance * kEdgeTolerance;

#pragma omp parallel num_threads(threads)
  {
#pragma omp for schedule(static)
    for (std::int64_t v = 0; v < rows; ++v) {
      for (std::int64_t c = 0; c < cols; ++c) {
        const double z = static_cast<double>(depth[v * cols + c]);
        // Valid depth spans 1e-150 .. 1e150 m, so that w^2 stays finite and normal.
        *wat(v, c) = (z >= 1e-150 && z <= 1e150) ? 1.0 / z : 0.0;
      }
    }

    // Pass 1: moments and plane fits, per (row block, column tile).
    const std::int64_t hrows = kRowBlock + 2 * r;
    std::vector<double> hbuf(static_cast<std::size_t>(hrows * kH * kTileCols));
    std::vector<double*> hptr(static_cast<std::size_t>(hrows * kH));
    for (std::int64_t j = 0; j < hrows; ++j)
      for (int p = 0; p < kH; ++p) hptr[j * kH + p] = hbuf.data() + (j * kH + p) * kTileCols;
    std::vector<double> sbuf(static_cast<std::size_t>(kM * kTileCols));
    double* sp[kM];
    for (int p = 0; p < kM; ++p) sp[p] = sbuf.data() + p * kTileCols;
    std::vector<double* const*> window(static_cast<std::size_t>(2 * r + 1));
    double mom[kM];

#pragma omp for schedule(static)
    for (std::int64_t unit = 0; unit < row_blocks * col_tiles; ++unit) {
      const std::int64_t b0 = (unit / col_tiles) * kRowBlock;
      const std::int64_t b1 = std::min(rows, b0 + kRowBlock);
      const std::int64_t c0 = (unit % col_tiles) * kTileCols;
      const std::int64_t c1 = std::min(cols, c0 + kTileCols);
      const std::int64_t n = c1 - c0;
      // Horizontal sums of rows b0 - r .. b1 + r - 1 (zero rows outside the image).
      for (std::int64_t j = 0; j < (b1 - b0) + 2 * r; ++j) {
        horizontal(wat(b0 - r + j, 0), c0, c1, r, hptr.data() + j * kH);
      }
      for (std::int64_t v = b0; v < b1; ++v) {
        const std::int64_t j = v - b0;  // hrow index of row v - r
        if (v == b0) {
          for (int i = 0; i <= 2 * r; ++i) window[i] = hptr.data() + (j + i) * kH;
          vertical_direct(window.data(), r, n, sp);
        } else {
          vertical_slide(hptr.data() + (j + 2 * r) * kH, hptr.data() + (j - 1) * kH, r, n, sp);
        }
        const double rv = static_cast<double>(v) - K.v0;
        for (std::int64_t k = 0; k < n; ++k) {
          for (int p = 0; p < kM; ++p) mom[p] = sp[p][k];
          const std::int64_t idx = v * cols + c0 + k;
          const double cu = static_cast<double>(c0 + k) - K.u0;
          float rho2;
          if (fit_window(mom, cu, rv, K.fx, K.fy, &fitn[3 * idx], &rho2)) fitr[idx] = rho2;
        }
      }
    }

    // Pass 2: per pixel, the centred window unless it straddles an edge
    // (rho > tolerance); then the best of the nine windows that hold the pixel.
#pragma omp for schedule(static)
    for (std::int64_t v = 0; v < rows; ++v) {
      const double ry = (static_cast<double>(v) - K.v0) / K.fy;
      for (std::int64_t c = 0; c < cols; ++c) {
        float* px = out + 3 * (v * cols + c);
        px[0] = px[1] = px[2] = 0.0f;
        if (!(*wat(v, c) > 0)) continue;
        std::int64_t best = -1;
        float best_rho = 0;
        const std::int64_t centre = v * cols + c;
        if (!std::isnan(fitr[centre])) {
          best = centre;
          best_rho = fitr[centre];
        }
        if (best < 0 || !(static_cast<double>(best_rho) <= tau2)) {
          for (int dv = -r; dv <= r; dv += r) {
            for (int du = -r; du <= r; du += r) {
              const std::int64_t vv = v + dv, cc = c + du;
              if ((dv == 0 && du == 0) || vv < 0 || vv >= rows || cc < 0 || cc >= cols) continue;
              const float rho = fitr[vv * cols + cc];
              if (std::isnan(rho)) continue;
              if (best < 0 || rho < best_rho) {
                best = vv * cols + cc;
                best_rho = rho;
              }
            }
          }
        }
        if (best < 0) continue;
        double nx = fitn[3 * best], ny = fitn[3 * best + 1], nz = fitn[3 * best + 2];
        orient(nx, ny, nz, (static_cast<double>(c) - K.u0) / K.fx, ry);
        px[0] = static_cast<float>(nx) + 0.0f;
        px[1] = static_cast<float>(ny) + 0.0f;
        px[2] = static_cast<float>(nz) + 0.0f;
      }
    }
  }
}

template void inverse_depth_fit(const float*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);
template void inverse_depth_fit(const double*, std::int64_t, std::int64_t, const Intrinsics&, int,
                                int, float*);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
