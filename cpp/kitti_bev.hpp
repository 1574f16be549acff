// Perspective -> bird's-eye view of the KITTI road benchmark (docs/kitti.md).
// Plain C++: no Python here. The lookup maps each BEV cell to one source pixel
// (nearest, no interpolation); the gathers copy through it for any dtype.
#pragma once
#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace sneroadseg::kitti {

constexpr int64_t kBevWidth = 400;   // columns: X in [-10, 10) m
constexpr int64_t kBevHeight = 800;  // rows: Z in [46, 6) m, row 0 far
constexpr double kBevRes = 0.05;

// Projects the BEV grid through a road-to-image homography, one row at a time,
// so callers can either store the lookup or consume rows on the fly.
class BevProjector {
 public:
  BevProjector(const Eigen::Matrix3d& tr33, int64_t width, int64_t height);
  // Flat source index + 1 (row * width + col + 1) of each of the kBevWidth
  // cells of BEV row r, or 0 where the cell centre does not project into the
  // image (so that 0 can index a sentinel). Needs sides of at most 2^20 and
  // fewer than 2^31 pixels (checked at the binding).
  // Returns the span of columns outside which every entry is 0 (a multiple
  // of 8 at both ends), so that callers can skip the rest.
  struct Span {
    int64_t begin, end;
  };
  Span row(int64_t r, int32_t* out) const;
  // An image row above which no cell lands (0 when that cannot be bounded).
  int64_t first_image_row() const;
  int64_t height() const { return height_; }

 private:
  double t_[9];  // row-major
  int64_t width_, height_;
  double xs_[kBevWidth], zs_[kBevHeight];
  double tx_[3][kBevWidth];  // t(i, 0) * x of every column: the same products for every row
  float txf_[3][kBevWidth];  // the same in float32, for the fast pass
};

// Flat source index (row * width + col) for each of the kBevHeight x kBevWidth
// cells, row-major, or -1 where the cell centre does not project into the image.
// out must hold kBevHeight * kBevWidth entries.
void bev_lookup(const Eigen::Matrix3d& tr33, int64_t width, int64_t height, int64_t* out,
                int num_threads);

// Index of the first lookup entry outside [-1, npix), or -1 when all are fine.
int64_t bev_check_lookup(const int64_t* lookup, int64_t ncells, int64_t npix);

// dst[cell, c] = src[lookup[cell], c], or 0 where lookup[cell] < 0.
template <class T>
void bev_gather(const T* src, int64_t channels, const int64_t* lookup, int64_t ncells, T* dst,
                int num_threads);

}  // namespace sneroadseg::kitti
