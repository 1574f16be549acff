#include "kitti_bev.hpp"

#include "clones.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "parallel.hpp"

namespace sneroadseg::kitti {

BevProjector::BevProjector(const Eigen::Matrix3d& tr33, int64_t width, int64_t height)
    : width_(width), height_(height) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) t_[3 * i + j] = tr33(i, j);
  // Centres in float64 (start + i * step), then rounded to float32: the
  // benchmark's grid is float32, and that rounding decides a few cells.
  for (int64_t c = 0; c < kBevWidth; ++c)
    xs_[c] = static_cast<double>(static_cast<float>((-10.0 + kBevRes / 2) + c * kBevRes));
  for (int64_t r = 0; r < kBevHeight; ++r)
    zs_[r] = static_cast<double>(static_cast<float>((46.0 - kBevRes / 2) + r * -kBevRes));
  for (int i = 0; i < 3; ++i)
    for (int64_t c = 0; c < kBevWidth; ++c) {
      tx_[i][c] = t_[3 * i] * xs_[c];
      txf_[i][c] = static_cast<float>(tx_[i][c]);
    }
}

namespace {

// The projection is the hot loop of a BEV evaluation (every frame has its own
// calibration), and two float64 divisions per cell were most of its cost. On
// CPUs with AVX2 a row is therefore first projected in float32, 8 cells at a
// time, with a per-row bound on how far that can be from the float64 result.
// Where a quotient lies within that bound of an integer (a pixel edge or the
// image border: well under 1 % of the cells) the cell is redone in float64
// exactly as the NumPy reference does it, so the lookup stays bit-identical.

// The reference rule, in float64: u = a / d, v = b / d with a = (t0 x + t1 z)
// + t2 and so on; valid when d > 0, 1 <= u <= width and 1 <= v <= height; the
// pixel is (floor(v) - 1, floor(u) - 1). Returns its flat index + 1, or 0.
inline int32_t exact_cell(double a, double b, double d, int32_t width, int32_t height) {
  const double u = a / d, v = b / d;
  // NaN or infinite u, v (d == 0) fail these comparisons: invalid.
  if (!((d > 0) & (u >= 1) & (u <= width) & (v >= 1) & (v <= height))) return 0;
  // 1 <= u <= width <= 2^20, so truncation is floor.
  return (static_cast<int32_t>(v) - 1) * width + static_cast<int32_t>(u);
}

#ifdef SNEROADSEG_AVX2_PATHS

// Cells [begin, end) of one row (multiples of 8): writes index + 1 (or 0)
// and sets the bit of each cell float32 could not decide in redo (zeroed by
// the caller).
__attribute__((target("avx2"))) void row_fast_avx2(const float (*txf)[kBevWidth], float ka,
                                                   float kb, float kd, float tol_u, float tol_v,
                                                   int32_t width, int32_t height, int64_t begin,
                                                   int64_t end, int32_t* out, uint64_t* redo) {
  const __m256 one = _mm256_set1_ps(1.0f);
  const __m256 tu = _mm256_set1_ps(tol_u), tv = _mm256_set1_ps(tol_v);
  const __m256 va = _mm256_set1_ps(ka), vb = _mm256_set1_ps(kb), vd = _mm256_set1_ps(kd);
  const __m256i ones = _mm256_set1_epi32(1), w = _mm256_set1_epi32(width);
  // Largest valid column and row (floor(u) - 1 <= width - 2 when undecided is false).
  const __m256i w2 = _mm256_set1_epi32(width - 2), h2 = _mm256_set1_epi32(height - 2);
  for (int64_t g = begin / 8; g < end / 8; ++g) {
    const int64_t c = 8 * g;
    const __m256 a = _mm256_add_ps(_mm256_loadu_ps(txf[0] + c), va);
    const __m256 b = _mm256_add_ps(_mm256_loadu_ps(txf[1] + c), vb);
    const __m256 d = _mm256_add_ps(_mm256_loadu_ps(txf[2] + c), vd);
    const __m256 inv = _mm256_div_ps(one, d);
    // Not clamped: where u < 0 truncation is not floor, but such a cell is
    // invalid either way (col < 0 below), and far outside the image the
    // conversion gives INT_MIN, invalid too; for 0 <= u < 2^31 truncation is
    // floor, and the two ends differ near an integer.
    const __m256 u = _mm256_mul_ps(a, inv);
    const __m256 v = _mm256_mul_ps(b, inv);
    const __m256i ul = _mm256_cvttps_epi32(_mm256_sub_ps(u, tu));
    const __m256i uh = _mm256_cvttps_epi32(_mm256_add_ps(u, tu));
    const __m256i vl = _mm256_cvttps_epi32(_mm256_sub_ps(v, tv));
    const __m256i vh = _mm256_cvttps_epi32(_mm256_add_ps(v, tv));
    const __m256i same = _mm256_and_si256(_mm256_cmpeq_epi32(ul, uh), _mm256_cmpeq_epi32(vl, vh));
    const uint64_t undecided = static_cast<uint8_t>(~_mm256_movemask_ps(_mm256_castsi256_ps(same)));
    redo[g / 8] |= undecided << (8 * (g % 8));
    // Decided: u >= 1 iff floor(u) >= 1, and u <= width iff floor(u) < width,
    // so the cell is valid iff floor(u) - 1 < width - 1 unsigned (and so for v).
    const __m256i col = _mm256_sub_epi32(ul, ones), row = _mm256_sub_epi32(vl, ones);
    const __m256i ok = _mm256_and_si256(_mm256_cmpeq_epi32(_mm256_min_epu32(col, w2), col),
                                        _mm256_cmpeq_epi32(_mm256_min_epu32(row, h2), row));
    const __m256i idx1 = _mm256_add_epi32(_mm256_mullo_epi32(row, w), ul);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + c), _mm256_and_si256(idx1, ok));
  }
}
#endif

constexpr double kEps32 = 1.0 / (1 << 24);  // float32 unit roundoff

// Where (p x + q) / (r x + s) lies in [lo, hi] along a row whose denominator
// is positive: each bound is a half-line in x, (p - U r) x >= or <= U s - q.
// Narrows [x0, x1]; a bound whose slope is too close to 0 to trust is skipped.
void narrow_x(double p, double q, double r, double s, double lo, double hi, double& x0,
              double& x1) {
  for (const double U : {lo, hi}) {
    const double slope = p - U * r, rhs = U * s - q;
    const bool upper = U == hi;  // f <= hi, or f >= lo
    if (!(std::abs(slope) > 1e-9 * (std::abs(p) + std::abs(U * r)))) continue;
    const double x = rhs / slope;
    if ((slope > 0) != upper)
      x0 = std::max(x0, x);  // x >= x
    else
      x1 = std::min(x1, x);
  }
}

}  // namespace

BevProjector::Span BevProjector::row(int64_t r, int32_t* out) const {
  const int32_t width = static_cast<int32_t>(width_), height = static_cast<int32_t>(height_);
  const double z = zs_[r];
  const double az = t_[1] * z, bz = t_[4] * z, dz = t_[7] * z;
  auto exact = [&](int64_t c) {
    const double a = (tx_[0][c] + az) + t_[2];
    const double b = (tx_[1][c] + bz) + t_[5];
    const double d = (tx_[2][c] + dz) + t_[8];
    return exact_cell(a, b, d, width, height);
  };
#ifdef SNEROADSEG_AVX2_PATHS
  if (cpu_has_avx2()) {
    // Error bound of the float32 pass (a = t0 x + ka with float32 terms, |x| <= 10):
    // each of a, b, d is off by at most 3 roundings of its largest terms; the
    // quotient adds two more. For cells that can be valid |u| <= width + 1.
    const double ma = 3 * kEps32 * (10 * std::abs(t_[0]) + std::abs(az) + std::abs(t_[2]));
    const double mb = 3 * kEps32 * (10 * std::abs(t_[3]) + std::abs(bz) + std::abs(t_[5]));
    const double md = 3 * kEps32 * (10 * std::abs(t_[6]) + std::abs(dz) + std::abs(t_[8]));
    const double d_mid = dz + t_[8], d_spread = 10 * std::abs(t_[6]) + md;
    const double d_min = d_mid - d_spread;  // d_f of every cell is at least this
    if (d_mid + d_spread < 0) {  // the whole row is behind the camera
      std::fill(out, out + kBevWidth, 0);
      return {0, 0};
    }
    const double wu = width + 1.0, wv = height + 1.0;
    const double tol_u = 2 * ((ma + wu * md) / d_min + 2.1 * kEps32 * wu);
    const double tol_v = 2 * ((mb + wv * md) / d_min + 2.1 * kEps32 * wv);
    // Also false for NaN or infinite terms: those rows go the exact way, and
    // so do images one pixel wide or high (where a valid u or v is an integer,
    // never decided in float32, and the unsigned range test below has no room).
    if (d_min > 0 && tol_u < 0.25 && tol_v < 0.25 && width >= 2 && height >= 2) {
      // Only the cells whose centre can land in the image (u, v within
      // [0.5, size + 0.5]), widened by a cell and rounded out to groups of 8;
      // the others are 0. Near the car most of a row falls outside.
      double x0 = xs_[0], x1 = xs_[kBevWidth - 1];
      narrow_x(t_[0], az + t_[2], t_[6], d_mid, 0.5, width + 0.5, x0, x1);
      narrow_x(t_[3], bz + t_[5], t_[6], d_mid, 0.5, height + 0.5, x0, x1);
      Span span{0, 0};
      if (x0 <= x1) {
        const double n = static_cast<double>(kBevWidth);
        const double c0 = std::clamp(std::floor((x0 - xs_[0]) / kBevRes) - 1, 0.0, n);
        const double c1 = std::clamp(std::ceil((x1 - xs_[0]) / kBevRes) + 2, 0.0, n);
        span.begin = static_cast<int64_t>(c0) / 8 * 8;
        span.end = std::max(span.begin, (static_cast<int64_t>(c1) + 7) / 8 * 8);
      }
      std::fill(out, out + span.begin, 0);
      std::fill(out + span.end, out + kBevWidth, 0);
      uint64_t redo[(kBevWidth + 63) / 64] = {};
      row_fast_avx2(txf_, static_cast<float>(az + t_[2]), static_cast<float>(bz + t_[5]),
                    static_cast<float>(d_mid), static_cast<float>(tol_u),
                    static_cast<float>(tol_v), width, height, span.begin, span.end, out, redo);
      for (int64_t wd = 0; wd < (kBevWidth + 63) / 64; ++wd)
        for (uint64_t m = redo[wd]; m; m &= m - 1) {
          const int64_t c = 64 * wd + __builtin_ctzll(m);
          out[c] = exact(c);
        }
      return span;
    }
  }
#endif
  for (int64_t c = 0; c < kBevWidth; ++c) out[c] = exact(c);
  return {0, kBevWidth};
}

int64_t BevProjector::first_image_row() const {
  // v is a ratio of affine functions of (x, z): where the denominator is
  // positive over the grid (checked at its corners, as it is affine) the
  // extremes over the grid are at the corners. Two rows of margin cover the
  // rounding.
  const double xe[2] = {-10.0, 10.0}, ze[2] = {6.0, 46.0};
  double v_min = std::numeric_limits<double>::infinity();
  for (const double x : xe)
    for (const double z : ze) {
      const double d = t_[6] * x + t_[7] * z + t_[8];
      if (!(d > 0)) return 0;
      v_min = std::min(v_min, (t_[3] * x + t_[4] * z + t_[5]) / d);
    }
  if (!(v_min > 3)) return 0;  // also NaN
  return std::min<int64_t>(height_, static_cast<int64_t>(v_min) - 3);
}

void bev_lookup(const Eigen::Matrix3d& t, int64_t width, int64_t height, int64_t* out,
                int num_threads) {
  const BevProjector proj(t, width, height);
  // Jobs of 50 BEV rows (16 jobs).
  constexpr int64_t kRows = 50;
  // About 2 ns a cell on one thread.
  share_jobs(block_count(kBevHeight, kRows), threads_for(num_threads, 2e-6 * kBevHeight * kBevWidth),
             [&](int k) {
    const Block b = block(k, kBevHeight, kRows);
    for (int64_t r = b.begin; r < b.end; ++r) {
      int32_t row[kBevWidth];
      proj.row(r, row);  // zero outside the span
      for (int64_t c = 0; c < kBevWidth; ++c) out[r * kBevWidth + c] = int64_t{row[c]} - 1;
    }
  });
}

int64_t bev_check_lookup(const int64_t* lookup, int64_t ncells, int64_t npix) {
  for (int64_t i = 0; i < ncells; ++i)
    if (lookup[i] < -1 || lookup[i] >= npix) return i;
  return -1;
}

template <class T>
void bev_gather(const T* src, int64_t channels, const int64_t* lookup, int64_t ncells, T* dst,
                int num_threads) {
  // Jobs of 16384 cells (20 for a whole BEV image).
  constexpr int64_t kCells = 16384;
  // About 6 ns a cell on one thread (a random read each).
  share_jobs(block_count(ncells, kCells), threads_for(num_threads, 6e-6 * static_cast<double>(ncells)),
             [&](int k) {
    const Block b = block(k, ncells, kCells);
    for (int64_t i = b.begin; i < b.end; ++i) {
      const int64_t s = lookup[i];
      T* out = dst + i * channels;
      if (s < 0) {
        for (int64_t ch = 0; ch < channels; ++ch) out[ch] = T(0);
      } else {
        const T* in = src + s * channels;
        for (int64_t ch = 0; ch < channels; ++ch) out[ch] = in[ch];
      }
    }
  });
}

template void bev_gather<uint8_t>(const uint8_t*, int64_t, const int64_t*, int64_t, uint8_t*, int);
template void bev_gather<float>(const float*, int64_t, const int64_t*, int64_t, float*, int);

}  // namespace sneroadseg::kitti
