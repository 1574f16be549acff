#include "kitti_bev.hpp"

#include <cmath>

#include "parallel.hpp"

namespace sneroadseg::kitti {

std::vector<int64_t> bev_lookup(const Eigen::Matrix3d& t, int64_t width, int64_t height,
                                int num_threads) {
  // Centres in float64 (start + i * step), then rounded to float32: the
  // benchmark's grid is float32, and that rounding decides a few cells.
  std::vector<double> xs(kBevWidth), zs(kBevHeight);
  for (int64_t c = 0; c < kBevWidth; ++c)
    xs[c] = static_cast<double>(static_cast<float>((-10.0 + kBevRes / 2) + c * kBevRes));
  for (int64_t r = 0; r < kBevHeight; ++r)
    zs[r] = static_cast<double>(static_cast<float>((46.0 - kBevRes / 2) + r * -kBevRes));

  std::vector<int64_t> out(kBevWidth * kBevHeight);
  const double w = static_cast<double>(width), h = static_cast<double>(height);
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static)
  for (int64_t r = 0; r < kBevHeight; ++r) {
    const double z = zs[r];
    // Row constants first, then a branch-free loop the compiler vectorises.
    // The association matches the NumPy reference: (t0 * x + t1 * z) + t2.
    double us[kBevWidth], vs[kBevWidth], ds[kBevWidth];
    for (int64_t c = 0; c < kBevWidth; ++c) {
      const double x = xs[c];
      const double a = t(0, 0) * x + t(0, 1) * z + t(0, 2);
      const double b = t(1, 0) * x + t(1, 1) * z + t(1, 2);
      const double d = t(2, 0) * x + t(2, 1) * z + t(2, 2);
      ds[c] = d;
      us[c] = a / d;
      vs[c] = b / d;
    }
    int64_t* row_out = out.data() + r * kBevWidth;
    for (int64_t c = 0; c < kBevWidth; ++c) {
      const double u = us[c], v = vs[c];
      // NaN or infinite u, v (d == 0) fail these comparisons: invalid.
      const bool ok = ds[c] > 0 && u >= 1 && u <= w && v >= 1 && v <= h;
      // u, v >= 1 when ok, so truncation is floor (and avoids a libm call).
      const int64_t col = ok ? static_cast<int64_t>(u) - 1 : 0;
      const int64_t row = ok ? static_cast<int64_t>(v) - 1 : 0;
      row_out[c] = ok ? row * width + col : -1;
    }
  }
  return out;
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
