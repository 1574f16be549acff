// Drawing the triangles of a Delaunay mesh (delaunay.hpp) onto a depth map:
// which pixel centres a triangle owns, and the depth it gives them (linear:
// barycentric interpolation; nearest: the depth of the nearest point).
#pragma once
#include <cstdint>
#include <vector>

#include "delaunay.hpp"

namespace sneroadseg {
namespace depth {

// Vertex adjacency (CSR) of a triangle list, for the nearest-point walk.
void adjacency(const std::vector<std::int32_t>& tri, int n, std::vector<int>& start, std::vector<int>& nb);

// Everything a triangle needs to be drawn: the snapped points (x, y on the
// 1/1024-pixel grid of the image grown by `margin` pixels on every side), their
// depths, the top clip (first row kept in each column, width + 4 entries for
// vector loads) and, for nearest, the vertex adjacency. Pixel (r, c) has its
// centre at ((c + margin) * kSub + kHalf, (r + margin) * kSub + kHalf).
struct RasterInput {
  const i64* x;
  const i64* y;
  const double* z;
  const int* top;
  int height, width, margin;
  bool nearest;
  const int* adj_start = nullptr;  // nearest only
  const int* adj = nullptr;
};

class TriangleRaster {
 public:
  explicit TriangleRaster(const RasterInput& in);

  // Draws triangle v (3 point ids, counter-clockwise) into out (height x width).
  // Inside = every edge function > 0, or == 0 on an edge the triangle owns:
  // the tie rule of a point pushed infinitesimally left and up, so a centre on
  // a shared edge or vertex belongs to exactly one triangle (exact integers
  // make this hold). Then no two triangles write one pixel, and any thread
  // order gives the same map. With hull_edge = k, only the centres on edge k
  // (a hull edge, which no other triangle can own) are written.
  void draw(const std::int32_t* v, int hull_edge, float* out) const;

 private:
  int nearest_point(int ia, int ib, int ic, int r, int c) const;

  RasterInput in_;
  bool vector_rows_ = false;  // the AVX2 pixel loop applies
};

}  // namespace depth
}  // namespace sneroadseg
