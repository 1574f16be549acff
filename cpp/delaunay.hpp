// Delaunay triangulation of points on a 1/1024-pixel integer grid, as the
// densifier (densify.cpp) needs it: exact predicates, a quad-edge store, and
// the divide and conquer that builds it. Internal to the C++ math; nothing
// here is bound to Python.
#pragma once
#include <cstdint>
#include <utility>
#include <vector>

namespace sneroadseg {
namespace depth {

using i64 = std::int64_t;

// Sub-pixel resolution of the snapped coordinates: 1/1024 pixel moves a
// point by less than 0.001 px, far below any depth gradient that matters, and
// buys exact predicates (see orient / incircle).
constexpr i64 kSub = 1024;
constexpr i64 kHalf = kSub / 2;

// Twice the signed area of (a, b, c); > 0 when counter-clockwise. Coordinates
// below 2^26 keep every product below 2^54: exact in 64-bit integers.
inline i64 orient(i64 ax, i64 ay, i64 bx, i64 by, i64 cx, i64 cy) {
  return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
}

// floor(a / kSub): an arithmetic shift, as kSub is a power of two.
constexpr int kSubBits = 10;
static_assert(kSub == i64{1} << kSubBits);
inline i64 floor_sub(i64 a) { return a >> kSubBits; }

struct Pt {
  i64 x, y;
};

// Quad-edge store (Guibas & Stolfi): edge e = 4 q + r, r = 0 and 2 the two
// directions of an undirected edge, 1 and 3 its duals. next[e] is Onext(e);
// org[e / 2] (e primal, r even) its origin vertex, or -1 once the edge is deleted.
struct QuadEdges {
  std::vector<int> next, org;
  static int rot(int e) { return (e & ~3) | ((e + 1) & 3); }
  static int sym(int e) { return e ^ 2; }
  static int irot(int e) { return (e & ~3) | ((e + 3) & 3); }
  int onext(int e) const { return next[e]; }
  int oprev(int e) const { return rot(next[rot(e)]); }
  int lnext(int e) const { return rot(next[irot(e)]); }
  int rprev(int e) const { return next[sym(e)]; }
  int o(int e) const { return org[e >> 1]; }
  int d(int e) const { return org[sym(e) >> 1]; }
  void splice(int a, int b) {
    const int al = rot(next[a]), be = rot(next[b]);
    std::swap(next[a], next[b]);
    std::swap(next[al], next[be]);
  }
};

// A finished triangulation, still as quad-edges: where the store's edges
// are, one hull edge (outer face on its left), and the point ids.
struct Mesh {
  const QuadEdges* m = nullptr;
  std::vector<int> ids;
  int hull = -1;
  std::pair<int, int> ranges[2] = {{0, 0}, {0, 0}};  // quad-edges handed out
};

// Delaunay triangulation of distinct points sorted by (x, y), coordinates in
// [0, 2^25); the two top halves run on two threads when num_threads allows,
// with the same result. The edge store is per thread and reused by the next
// call from that thread, so a Mesh is valid until then.
Mesh divide_and_conquer(std::vector<Pt> p, std::vector<int> ids, int num_threads);

// The triangles of a mesh: 3 point ids each, counter-clockwise, each face but
// the outer one listed once from the first of its edges met in store order
// (so the same list for any thread count).
std::vector<std::int32_t> triangle_list(const Mesh& mesh);

}  // namespace depth
}  // namespace sneroadseg
