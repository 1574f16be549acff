// Dense depth from scattered image points (projected LiDAR returns).
//
// Points (u, v, z) in 0-based pixel coordinates (pixel (r, c) has its centre
// at u = c, v = r and covers [c - 0.5, c + 0.5) x [r - 0.5, r + 0.5)) are
// reduced to one per pixel (the nearest, i.e. smallest z) over the image
// grown by `margin` pixels on each side (so the border is covered),
// triangulated
// (Delaunay) and rasterised at every pixel centre:
//
//   linear   barycentric interpolation inside the triangle that holds the
//            pixel centre, as scipy.interpolate.griddata(method="linear");
//   nearest  the depth of the nearest point (Euclidean, in pixels).
//
// Both are invalid (0) outside the triangulation (the points' convex hull),
// inside dropped triangles (longest edge > max_edge pixels) and, with
// top_window >= 0, above the topmost point of the columns around a pixel
// (so hull chords never invent depth above the top beam).
//
// The Delaunay triangulation is Guibas and Stolfi's divide and conquer on
// coordinates snapped to 1/1024 pixel, with exact integer predicates: it
// cannot loop or produce overlapping triangles, whatever the input.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace sneroadseg {
namespace depth {

enum class DensifyMethod { Linear = 0, Nearest = 1 };

struct DensifyOptions {
  DensifyMethod method = DensifyMethod::Linear;
  double max_edge = 0.0;   // pixels; <= 0 or inf keeps every triangle
  int top_window = -1;     // half-width in columns of the top clip; < 0 = off
  int margin = 0;          // pixels outside the image whose points are triangulated too
  int num_threads = 0;     // 0 = the default (workers.hpp)
};

struct DensifyStats {
  std::int64_t points_in = 0;      // points given
  std::int64_t points_invalid = 0; // non-finite u, v or z, or z outside (1e-6, 1e6)
  std::int64_t points_outside = 0; // finite but outside the image (+ margin)
  std::int64_t points_unique = 0;  // after keeping the nearest point per pixel
  std::int64_t points_skipped = 0; // not triangulated (collinear seed set / duplicates)
  std::int64_t triangles = 0;      // Delaunay triangles
  std::int64_t triangles_kept = 0; // after the max_edge filter
};

// Dense depth (H x W floats, row-major, 0 = invalid) from n points.
DensifyStats densify(const double* u, const double* v, const double* z, std::size_t n,
                     int height, int width, const DensifyOptions& opt, float* out);

}  // namespace depth
}  // namespace sneroadseg
