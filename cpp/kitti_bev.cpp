#include "kitti_bev.hpp"

#include "clones.hpp"

#include <cmath>

#include "parallel.hpp"

namespace sneroadseg::kitti {

BevProjector::BevProjector(const Eigen::Matrix3d& tr33, int64_t width, int64_t height)
    : t_(tr33), width_(width), height_(height) {
  // Centres in float64 (start + i * step), then rounded to float32: the
  // benchmark's grid is float32, and that rounding decides a few cells.
  for (int64_t c = 0; c < kBevWidth; ++c)
    xs_[c] = static_cast<double>(static_cast<float>((-10.0 + kBevRes / 2) + c * kBevRes));
  for (int64_t r = 0; r < kBevHeight; ++r)
    zs_[r] = static_cast<double>(static_cast<float>((46.0 - kBevRes / 2) + r * -kBevRes));
  for (int i = 0; i < 3; ++i)
    for (int64_t c = 0; c < kBevWidth; ++c) tx_[i][c] = t_(i, 0) * xs_[c];
}

namespace {

// The projection is the hot loop of a BEV evaluation (every frame has its own
// calibration), so it gets an AVX2 copy (clones.hpp).

SNEROADSEG_CLONES
void project_row(const double* t, const double (*tx)[kBevWidth], double z, int64_t width,
                 int64_t height, int64_t* out) {
  const double w = static_cast<double>(width), h = static_cast<double>(height);
  const double az = t[1] * z, bz = t[4] * z, dz = t[7] * z;
  // Branch-free so that it vectorises. The association matches the NumPy
  // reference, (t0 * x + t1 * z) + t2; the products are precomputed, the
  // sums are done here in that order, so the rounding is the same.
  for (int64_t c = 0; c < kBevWidth; ++c) {
    const double a = (tx[0][c] + az) + t[2];
    const double b = (tx[1][c] + bz) + t[5];
    const double d = (tx[2][c] + dz) + t[8];
    const double u = a / d, v = b / d;
    // NaN or infinite u, v (d == 0) fail these comparisons: invalid. Cells
    // behind the camera (d <= 0) are invalid too.
    const bool ok = (d > 0) & (u >= 1) & (u <= w) & (v >= 1) & (v <= h);
    // When ok, 1 <= u <= width < 2^21, so truncation is floor and fits int32.
    const int32_t col = static_cast<int32_t>(ok ? u : 1.0) - 1;
    const int32_t row = static_cast<int32_t>(ok ? v : 1.0) - 1;
    out[c] = ok ? static_cast<int64_t>(row) * width + col : -1;
  }
}

}  // namespace

void BevProjector::row(int64_t r, int64_t* out) const {
  // Row-major copy of the homography for the plain-pointer kernel.
  const double t[9] = {t_(0, 0), t_(0, 1), t_(0, 2), t_(1, 0), t_(1, 1),
                       t_(1, 2), t_(2, 0), t_(2, 1), t_(2, 2)};
  project_row(t, tx_, zs_[r], width_, height_, out);
}

void bev_lookup(const Eigen::Matrix3d& t, int64_t width, int64_t height, int64_t* out,
                int num_threads) {
  const BevProjector proj(t, width, height);
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static)
  for (int64_t r = 0; r < kBevHeight; ++r) proj.row(r, out + r * kBevWidth);
}

int64_t bev_check_lookup(const int64_t* lookup, int64_t ncells, int64_t npix) {
  for (int64_t i = 0; i < ncells; ++i)
    if (lookup[i] < -1 || lookup[i] >= npix) return i;
  return -1;
}

template <class T>
void bev_gather(const T* src, int64_t channels, const int64_t* lookup, int64_t ncells, T* dst,
                int num_threads) {
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static)
  for (int64_t i = 0; i < ncells; ++i) {
    const int64_t s = lookup[i];
    T* out = dst + i * channels;
    if (s < 0) {
      for (int64_t ch = 0; ch < channels; ++ch) out[ch] = T(0);
    } else {
      const T* in = src + s * channels;
      for (int64_t ch = 0; ch < channels; ++ch) out[ch] = in[ch];
    }
  }
}

template void bev_gather<uint8_t>(const uint8_t*, int64_t, const int64_t*, int64_t, uint8_t*, int);
template void bev_gather<float>(const float*, int64_t, const int64_t*, int64_t, float*, int);

}  // namespace sneroadseg::kitti
