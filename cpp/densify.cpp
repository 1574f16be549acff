#include "densify.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <initializer_list>
#include <limits>
#include <numeric>
#include <thread>
#include <chrono>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "clones.hpp"
#include "parallel.hpp"
#include "workers.hpp"

namespace sneroadseg {
namespace depth {
namespace {

using i64 = std::int64_t;
using i128 = __int128;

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

// > 0 when d lies strictly inside the circle through the counter-clockwise
// a, b, c. Products reach 2^108, so 128-bit integers keep it exact.
inline bool in_circle(i64 ax, i64 ay, i64 bx, i64 by, i64 cx, i64 cy, i64 dx, i64 dy) {
  // Fast path in doubles: the differences, squares and 2x2 minors are exact
  // (below 2^53); only the three products and the sum round, so a margin of
  // 1e-12 of the permanent decides the sign safely. Otherwise: exact integers.
  const double fadx = double(ax - dx), fady = double(ay - dy), fbdx = double(bx - dx), fbdy = double(by - dy),
               fcdx = double(cx - dx), fcdy = double(cy - dy);
  const double fal = fadx * fadx + fady * fady, fbl = fbdx * fbdx + fbdy * fbdy, fcl = fcdx * fcdx + fcdy * fcdy;
  const double m1 = fbdx * fcdy - fcdx * fbdy, m2 = fcdx * fady - fadx * fcdy, m3 = fadx * fbdy - fbdx * fady;
  const double fdet = fal * m1 + fbl * m2 + fcl * m3;
  const double perm = fal * std::fabs(m1) + fbl * std::fabs(m2) + fcl * std::fabs(m3);
  if (fdet > 1e-12 * perm) return true;
  if (fdet < -1e-12 * perm) return false;
  const i128 adx = ax - dx, ady = ay - dy, bdx = bx - dx, bdy = by - dy, cdx = cx - dx, cdy = cy - dy;
  const i128 al = adx * adx + ady * ady, bl = bdx * bdx + bdy * bdy, cl = cdx * cdx + cdy * cdy;
  const i128 det = al * (bdx * cdy - cdx * bdy) + bl * (cdx * ady - adx * cdy) + cl * (adx * bdy - bdx * ady);
  return det > 0;
}


// floor(a / kSub): an arithmetic shift, as kSub is a power of two.
constexpr int kSubBits = 10;
static_assert(kSub == i64{1} << kSubBits);
inline i64 floor_sub(i64 a) { return a >> kSubBits; }

struct Pt {
  i64 x, y;
};

// Lexicographic order in a frame: axis 0 is (x, y); axis 1 is (y, -x), the
// points rotated by -90 degrees (a rotation keeps every predicate's sign).
inline bool before(const Pt& a, const Pt& b, int axis) {
  if (axis == 0) return a.x < b.x || (a.x == b.x && a.y < b.y);
  return a.y < b.y || (a.y == b.y && a.x > b.x);
}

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

// Divide-and-conquer Delaunay triangulation (Guibas & Stolfi 1985), each
// subproblem cut across the longer side of its bounding box (as Dwyer's
// alternating cuts, which keep subproblems square and avoid the long thin
// triangles that vertical cuts make and then delete). On projected LiDAR
// scans it needs about 30 % fewer operations than the sweep-hull method, and
// its two top halves are independent, so two threads run them side by side.
//
// Points stay sorted by x within every subproblem: a cut along y is a stable
// partition. One Builder per top half allocates from its own part of the
// edge store and recycles deleted edges.
class Builder {
 public:
  Builder(QuadEdges& m, Pt* pts, int* ids, int begin, int end)
      : m_(m), p_(pts), ids_(ids), cur_(begin), end_(end) {}

  bool overflow() const { return overflow_; }
  int used_end() const { return cur_; }  // quad-edges [begin, used_end()) were handed out
  void adopt_free(const Builder& other) {
    free_.insert(free_.end(), other.free_.begin(), other.free_.end());
  }

  // Cuts [lo, hi) across the longer side of its bounding box; returns the
  // axis and sets mid: the points of [lo, mid) then precede those of
  // [mid, hi) in that axis' order. Along x (the points are sorted by x) it
  // halves the range; along y it splits at the middle of the y extent with a
  // stable partition, so both parts stay sorted by x. The parts need not be
  // equal for the merge, only separated.
  int cut(int lo, int hi, int& mid) {
    i64 y0 = p_[lo].y, y1 = y0;
    for (int i = lo + 1; i < hi; ++i) {
      y0 = std::min(y0, p_[i].y);
      y1 = std::max(y1, p_[i].y);
    }
    mid = lo + (hi - lo) / 2;
    if (p_[hi - 1].x - p_[lo].x >= y1 - y0) return 0;
    const i64 ym = y0 + (y1 - y0 + 1) / 2;  // y0 < ym <= y1: both parts non-empty
    int below = 0;
    for (int i = lo; i < hi; ++i) below += p_[i].y < ym;
    // A part needs two points; otherwise halve along x after all.
    if (below < 2 || hi - lo - below < 2) return 0;
    tmp_.assign(p_ + lo, p_ + hi);
    tmp_ids_.assign(ids_ + lo, ids_ + hi);
    int a = lo, b = lo + below;
    for (int i = 0; i < hi - lo; ++i) {
      const int at = tmp_[i].y < ym ? a++ : b++;
      p_[at] = tmp_[i];
      ids_[at] = tmp_ids_[i];
    }
    mid = lo + below;
    return 1;
  }

  // Triangulates [lo, hi) (sorted by x); returns a hull edge with the outer
  // face on its left.
  int build(int lo, int hi) {
    const int n = hi - lo;
    if (n <= 3) return leaf(lo, n);
    int mid;
    const int axis = cut(lo, hi, mid);
    const int l = build(lo, mid);
    const int r = build(mid, hi);
    if (overflow_) return 0;
    return join(l, r, axis);
  }

  // Merges two triangulations, l before r along axis.
  int join(int l, int r, int axis) {
    const auto [ldo, ldi] = extremes(l, axis);
    const auto [rdi, rdo] = extremes(r, axis);
    return merge(ldo, ldi, rdi, rdo);
  }

 private:
  QuadEdges& m_;
  Pt* p_;
  int* ids_;
  int cur_, end_;  // unused quad-edges [cur_, end_)
  bool overflow_ = false;
  std::vector<int> free_;
  std::vector<Pt> tmp_;
  std::vector<int> tmp_ids_;

  i64 orient3(int a, int b, int c) const {
    return orient(p_[a].x, p_[a].y, p_[b].x, p_[b].y, p_[c].x, p_[c].y);
  }
  bool circle(int a, int b, int c, int d) const {
    return in_circle(p_[a].x, p_[a].y, p_[b].x, p_[b].y, p_[c].x, p_[c].y, p_[d].x, p_[d].y);
  }

  int make(int a, int b) {
    int q;
    if (!free_.empty()) {
      q = free_.back();
      free_.pop_back();
    } else if (cur_ < end_) {
      q = 4 * cur_++;
    } else {
      overflow_ = true;  // the caller retries with a larger store
      return 0;
    }
    m_.next[q] = q;
    m_.next[q + 1] = q + 3;
    m_.next[q + 2] = q + 2;
    m_.next[q + 3] = q + 1;
    m_.org[q >> 1] = a;
    m_.org[(q + 2) >> 1] = b;
    return q;
  }
  int connect(int a, int b) {
    const int e = make(m_.d(a), m_.o(b));
    if (overflow_) return 0;
    m_.splice(e, m_.lnext(a));
    m_.splice(QuadEdges::sym(e), b);
    return e;
  }
  void remove(int e) {
    m_.splice(e, m_.oprev(e));
    m_.splice(QuadEdges::sym(e), m_.oprev(QuadEdges::sym(e)));
    m_.org[e >> 1] = m_.org[QuadEdges::sym(e) >> 1] = -1;
    free_.push_back(e & ~3);
  }

  int leaf(int lo, int n) {
    if (n == 2) return make(lo, lo + 1);  // both sides of a lone edge are outside
    const int a = make(lo, lo + 1), b = make(lo + 1, lo + 2);
    if (overflow_) return 0;
    m_.splice(QuadEdges::sym(a), b);
    const i64 turn = orient3(lo, lo + 1, lo + 2);
    if (turn > 0) {
      connect(b, a);
      return QuadEdges::sym(a);
    }
    if (turn < 0) return connect(b, a);
    return a;  // collinear: a chain
  }

  // From a hull edge with the outer face on its left, walking the hull: the
  // hull edge out of the first vertex in axis order with the outer face on its
  // right, and the one out of the last vertex with the outer face on its left
  // (the edges the merge starts from).
  std::pair<int, int> extremes(int e0, int axis) const {
    int first = e0, last = e0, before_first = -1, prev = -1, e = e0;
    do {
      if (e != e0 && before(p_[m_.o(e)], p_[m_.o(first)], axis)) {
        first = e;
        before_first = prev;
      }
      if (before(p_[m_.o(last)], p_[m_.o(e)], axis)) last = e;
      prev = e;
      e = m_.lnext(e);
    } while (e != e0);
    if (before_first < 0) before_first = prev;
    return {QuadEdges::sym(before_first), last};
  }

  // The Guibas-Stolfi merge: the lower common tangent, then up the seam,
  // deleting the edges that fail the empty-circle test.
  int merge(int ldo, int ldi, int rdi, int rdo) {
    for (;;) {
      if (orient3(m_.o(rdi), m_.o(ldi), m_.d(ldi)) > 0)
        ldi = m_.lnext(ldi);
      else if (orient3(m_.o(ldi), m_.d(rdi), m_.o(rdi)) > 0)
        rdi = m_.rprev(rdi);
      else
        break;
    }
    int base = connect(QuadEdges::sym(rdi), ldi);
    if (overflow_) return 0;
    if (m_.o(ldi) == m_.o(ldo)) ldo = QuadEdges::sym(base);
    if (m_.o(rdi) == m_.o(rdo)) rdo = base;
    for (;;) {
      const int bo = m_.o(base), bd = m_.d(base);
      auto above = [&](int e) { return orient3(m_.d(e), bd, bo) > 0; };
      int lc = m_.onext(QuadEdges::sym(base));
      if (above(lc))
        while (circle(bd, bo, m_.d(lc), m_.d(m_.onext(lc)))) {
          const int t = m_.onext(lc);
          remove(lc);
          lc = t;
        }
      int rc = m_.oprev(base);
      if (above(rc))
        while (circle(bd, bo, m_.d(rc), m_.d(m_.oprev(rc)))) {
          const int t = m_.oprev(rc);
          remove(rc);
          rc = t;
        }
      const bool lv = above(lc), rv = above(rc);
      if (!lv && !rv) break;
      if (!lv || (rv && circle(m_.d(lc), m_.o(lc), m_.o(rc), m_.d(rc))))
        base = connect(rc, QuadEdges::sym(base));
      else
        base = connect(QuadEdges::sym(base), QuadEdges::sym(lc));
      if (overflow_) return 0;
    }
    return rdo;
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

// Triangles (counter-clockwise, original point ids) and twins from the edge
// store: each face but the outer one is a triangle, listed once from the
// first of its edges met in store order (so the same for any thread count).
void faces(const Mesh& mesh, Triangulation& out) {
  const QuadEdges& m = *mesh.m;
  // Half-edge of each directed edge e (primal) at e / 2: -2 = not met yet,
  // -1 = on the outer face. Only the quad-edges handed out are looked at:
  // the rest of the store is not initialised.
  std::vector<std::int32_t> slot(m.next.size() / 2, -2);
  out.tri.clear();
  out.opp.clear();
  out.tri.reserve(6 * mesh.ids.size() + 3);
  out.opp.reserve(6 * mesh.ids.size() + 3);
  if (mesh.hull < 0) return;
  int e = mesh.hull;
  do {
    slot[e / 2] = -1;
    e = m.lnext(e);
  } while (e != mesh.hull);
  for (const auto& [q0, q1] : mesh.ranges)
    for (int f = 4 * q0; f < 4 * q1; f += 2) {
      if (m.o(f) < 0 || slot[f / 2] != -2) continue;
      const int es[3] = {f, m.lnext(f), m.lnext(m.lnext(f))};
      const int t = static_cast<int>(out.tri.size());
      for (int j = 0; j < 3; ++j) {
        out.tri.push_back(mesh.ids[m.o(es[j])]);
        out.opp.push_back(-1);
        slot[es[j] / 2] = t + j;
      }
      // Twins met earlier are linked now, the others when their face comes.
      for (int j = 0; j < 3; ++j) {
        const int twin = slot[QuadEdges::sym(es[j]) / 2];
        if (twin >= 0) {
          out.opp[t + j] = twin;
          out.opp[twin] = t + j;
        }
      }
    }
}

// Delaunay triangulation of distinct points sorted by (x, y), as quad-edges;
// the two top halves run on two threads when num_threads allows, with the
// same result. The store is per thread and reused by the next call.
Mesh divide_and_conquer(std::vector<Pt> p, std::vector<int> ids, int num_threads) {
  const int n = static_cast<int>(p.size());
  thread_local QuadEdges m;
  Mesh mesh;
  mesh.m = &m;
  if (n < 3) {
    mesh.ids = std::move(ids);
    return mesh;
  }
  const std::vector<Pt> p0 = p;
  const std::vector<int> ids0 = ids;
  const bool two = resolve_threads(num_threads) >= 2 && n >= 4096;
  // Live edges never exceed 3 n; deleted ones are recycled. A store that
  // still runs out (it has not happened) is doubled and the work redone.
  for (int half = 3 * (n / 2) + 64;; half *= 2) {
    // Not initialised: fresh pages of this size cost more than the
    // triangulation's own writes to them.
    if (m.next.size() < 8 * static_cast<std::size_t>(half)) {
      m.next.resize(8 * static_cast<std::size_t>(half));
      m.org.resize(4 * static_cast<std::size_t>(half));
    }
    Builder left(m, p.data(), ids.data(), 0, half), right(m, p.data(), ids.data(), half, 2 * half);
    int mid;
    const int axis = left.cut(0, n, mid);
    int l = 0, r = 0;
    share_jobs(2, two ? 2 : 1, [&](int k) {
      if (k == 0)
        l = left.build(0, mid);
      else
        r = right.build(mid, n);
    });
    if (!left.overflow() && !right.overflow()) {
      left.adopt_free(right);
      const int hull = left.join(l, r, axis);
      if (!left.overflow()) {
        mesh.hull = hull;
        mesh.ranges[0] = {0, left.used_end()};
        mesh.ranges[1] = {half, right.used_end()};
        mesh.ids = std::move(ids);
        return mesh;
      }
    }
    p = p0;
    ids = ids0;
  }
}


struct Snapped {
  std::vector<i64> x, y;   // snapped coordinates, (u + 0.5) * kSub
  std::vector<double> z;
  std::vector<int> row, col;
};

// Stable radix sort of ids by key[id] (non-negative integers), 11 bits a pass.
template <class Key>
void radix_sort(std::vector<std::int32_t>& ids, const std::vector<Key>& key) {
  std::vector<std::int32_t> other(ids.size());
  Key kmax = 0;
  for (const Key k : key) kmax = std::max(kmax, k);
  constexpr int kBits = 11, kBuckets = 1 << kBits;
  for (int shift = 0; (kmax >> shift) > 0; shift += kBits) {
    std::vector<int> count(kBuckets + 1, 0);
    for (const std::int32_t i : ids) ++count[((key[i] >> shift) & (kBuckets - 1)) + 1];
    for (int b = 0; b < kBuckets; ++b) count[b + 1] += count[b];
    for (const std::int32_t i : ids) other[count[(key[i] >> shift) & (kBuckets - 1)]++] = i;
    ids.swap(other);
  }
}

// One point per pixel (smallest z; ties: the first given), in row-major pixel
// order. The grid is the image grown by `margin` pixels on every side: points
// just outside the image still span triangles over its border pixels. The
// points are radix-sorted by pixel rather than dropped into a per-pixel grid:
// the work and memory follow the number of points, not of pixels, and a
// call that finds its caches cold (the usual case in a pipeline) does not
// pay a cache miss per point.
Snapped reduce_points(const double* u, const double* v, const double* z, std::size_t n, int height,
                      int width, int margin, DensifyStats& st) {
  const int gw = width + 2 * margin, gh = height + 2 * margin;
  std::vector<std::int32_t> pix(n), ids;
  ids.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(u[i]) || !std::isfinite(v[i]) || !std::isfinite(z[i]) || !(z[i] > 1e-6) || !(z[i] < 1e6)) {
      ++st.points_invalid;
      continue;
    }
    const double tu = u[i] + (0.5 + margin), tv = v[i] + (0.5 + margin);
    if (!(tu >= 0.0) || !(tv >= 0.0) || !(tu < gw) || !(tv < gh)) {
      ++st.points_outside;
      continue;
    }
    // tu, tv >= 0 here, so truncation is floor.
    pix[i] = static_cast<std::int32_t>(tv) * gw + static_cast<std::int32_t>(tu);
    ids.push_back(static_cast<std::int32_t>(i));
  }
  radix_sort(ids, pix);
  Snapped s;
  s.x.reserve(ids.size()); s.y.reserve(ids.size()); s.z.reserve(ids.size());
  s.row.reserve(ids.size()); s.col.reserve(ids.size());
  for (std::size_t a = 0; a < ids.size();) {
    std::size_t b = a + 1;
    std::int32_t i = ids[a];
    for (; b < ids.size() && pix[ids[b]] == pix[ids[a]]; ++b)
      if (z[ids[b]] < z[i]) i = ids[b];  // stable sort: earlier points first, so ties keep the first
    // floor of the same (u + 0.5) that chose the pixel: the snapped point
    // stays inside its pixel, so no two points coincide.
    s.x.push_back(static_cast<i64>((u[i] + (0.5 + margin)) * kSub));   // >= 0: truncation is floor
    s.y.push_back(static_cast<i64>((v[i] + (0.5 + margin)) * kSub));
    s.z.push_back(z[i]);
    s.row.push_back(pix[i] / gw);   // grid rows/columns: image ones + margin
    s.col.push_back(pix[i] % gw);
    a = b;
  }
  st.points_unique = static_cast<i64>(s.x.size());
  return s;
}

// The Delaunay triangulation (as quad-edges) of the reduced points. They come
// in row-major pixel order, so points of equal x (one pixel column) are
// already in y order, and a stable radix sort on x alone gives the (x, y)
// order the divide and conquer needs.
Mesh delaunay_snapped(const Snapped& s, int num_threads) {
  const int n = static_cast<int>(s.x.size());
  std::vector<std::int32_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  radix_sort(order, s.x);
  std::vector<Pt> p(n);
  for (int k = 0; k < n; ++k) p[k] = {s.x[order[k]], s.y[order[k]]};
  return divide_and_conquer(std::move(p), std::move(order), num_threads);
}

// Vertex adjacency (CSR) of the triangulation, for the nearest-point walk.
void adjacency(const std::vector<std::int32_t>& tri, int n, std::vector<int>& start, std::vector<int>& nb) {
  start.assign(n + 1, 0);
  for (std::size_t h = 0; h < tri.size(); ++h) start[tri[h] + 1] += 2;
  for (int i = 0; i < n; ++i) start[i + 1] += start[i];
  nb.assign(start[n], 0);
  std::vector<int> fill(start.begin(), start.end() - 1);
  for (std::size_t t = 0; t < tri.size(); t += 3) {
    for (int k = 0; k < 3; ++k) {
      const int a = tri[t + k], b = tri[t + (k + 1) % 3];
      nb[fill[a]++] = b;
      nb[fill[b]++] = a;
    }
  }
}


#ifdef SNEROADSEG_AVX2_PATHS

// The pixel loop of one triangle, 4 columns at a time. The edge functions
// are integers below 2^53 (the caller checks the coordinate range), so they
// are exact in float64, and the interpolation is the scalar loop's, operation
// for operation: the same bits. A masked store writes only the centres inside
// (and at or below the top clip), so threads never touch each other's pixels.
//   w*0: unbiased edge functions at (c0, r0); s*x, s*y: their steps;
//   t*: 0, or 1 where the edge is not owned (inside is w >= t);
//   z*: vertex depth / area.
__attribute__((target("avx2"))) void raster_rows_avx2(
    float* out, int width, const int* top, int r0, int r1, int c0, int c1, double wa0, double wb0,
    double wc0, double sxa, double sxb, double sxc, double sya, double syb, double syc, double ta,
    double tb, double tc, double za, double zb, double zc) {
  const __m256d lane = _mm256_set_pd(3, 2, 1, 0);
  const __m256d dxa = _mm256_mul_pd(lane, _mm256_set1_pd(sxa));
  const __m256d dxb = _mm256_mul_pd(lane, _mm256_set1_pd(sxb));
  const __m256d dxc = _mm256_mul_pd(lane, _mm256_set1_pd(sxc));
  const __m256d vta = _mm256_set1_pd(ta), vtb = _mm256_set1_pd(tb), vtc = _mm256_set1_pd(tc);
  const __m256d vza = _mm256_set1_pd(za), vzb = _mm256_set1_pd(zb), vzc = _mm256_set1_pd(zc);
  const __m128i lane32 = _mm_set_epi32(3, 2, 1, 0);
  for (int c = c0; c <= c1; c += 4) {
    // Lanes past c1 are masked off.
    const __m128i in_box = _mm_cmpgt_epi32(_mm_set1_epi32(c1 - c + 1), lane32);
    const __m128i tops = _mm_loadu_si128(reinterpret_cast<const __m128i*>(top + c));
    const double k = c - c0;
    double wa = wa0 + k * sxa, wb = wb0 + k * sxb, wc = wc0 + k * sxc;  // exact: integers < 2^53
    for (int r = r0; r <= r1; ++r, wa += sya, wb += syb, wc += syc) {
      const __m256d va = _mm256_add_pd(_mm256_set1_pd(wa), dxa);
      const __m256d vb = _mm256_add_pd(_mm256_set1_pd(wb), dxb);
      const __m256d vc = _mm256_add_pd(_mm256_set1_pd(wc), dxc);
      const __m256d inside = _mm256_and_pd(
          _mm256_and_pd(_mm256_cmp_pd(va, vta, _CMP_GE_OQ), _mm256_cmp_pd(vb, vtb, _CMP_GE_OQ)),
          _mm256_cmp_pd(vc, vtc, _CMP_GE_OQ));
      // 64-bit lane masks to 32-bit ones.
      const __m128i in32 = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
          _mm256_castpd_si256(inside), _mm256_set_epi32(7, 5, 3, 1, 6, 4, 2, 0)));
      const __m128i below_top = _mm_cmpgt_epi32(_mm_set1_epi32(r + 1), tops);  // r >= top[c]
      const __m128i mask = _mm_and_si128(_mm_and_si128(in32, in_box), below_top);
      if (_mm_testz_si128(mask, mask)) continue;
      const __m256d value = _mm256_add_pd(
          _mm256_add_pd(_mm256_mul_pd(va, vza), _mm256_mul_pd(vb, vzb)), _mm256_mul_pd(vc, vzc));
      _mm_maskstore_ps(out + static_cast<std::size_t>(r) * width + c, mask, _mm256_cvtpd_ps(value));
    }
  }
}
#endif
}  // namespace

Triangulation delaunay(const std::vector<std::int64_t>& x, const std::vector<std::int64_t>& y,
                       int num_threads) {
  const int n = static_cast<int>(x.size());
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return x[a] < x[b] || (x[a] == x[b] && y[a] < y[b]);
  });
  std::vector<Pt> p;
  std::vector<int> ids;
  p.reserve(n);
  ids.reserve(n);
  for (int i : order) {
    if (!p.empty() && p.back().x == x[i] && p.back().y == y[i]) continue;  // a duplicate
    p.push_back({x[i], y[i]});
    ids.push_back(i);
  }
  const std::int64_t duplicates = n - static_cast<std::int64_t>(p.size());
  Triangulation t;
  faces(divide_and_conquer(std::move(p), std::move(ids), num_threads), t);
  t.skipped = t.tri.empty() ? n : duplicates;  // no triangle: all points collinear
  return t;
}

DensifyStats densify(const double* u, const double* v, const double* z, std::size_t n, int height,
                     int width, const DensifyOptions& opt, float* out) {
  DensifyStats st;
  st.points_in = static_cast<i64>(n);
  const int M = opt.margin;
  Snapped s = reduce_points(u, v, z, n, height, width, M, st);
  const int np = static_cast<int>(s.z.size());
  const Mesh mesh = delaunay_snapped(s, opt.num_threads);
  const bool nearest = opt.method == DensifyMethod::Nearest;
  const int threads = resolve_threads(opt.num_threads);
  // nearest walks the vertex adjacency, built from a triangle list made up
  // front; linear draws straight from the edge store (below).
  Triangulation tr;
  if (nearest) faces(mesh, tr);

  std::vector<int> adj_start, adj;
  if (nearest) adjacency(tr.tri, np, adj_start, adj);

  // Top clip: the highest (smallest) row holding a point in each column,
  // then its minimum over +-top_window columns.
  std::vector<int> top(width + 4, 0);   // first image row kept in each column (+4: vector loads)
  if (opt.top_window >= 0) {
    const int gw = width + 2 * M;
    std::vector<int> col_top(gw, height + 2 * M);   // in grid rows
    for (int i = 0; i < np; ++i) col_top[s.col[i]] = std::min(col_top[s.col[i]], s.row[i]);
    const int w = opt.top_window;
    for (int c = 0; c < width; ++c) {
      int m = height + 2 * M;
      for (int d = std::max(0, c + M - w); d <= std::min(gw - 1, c + M + w); ++d) m = std::min(m, col_top[d]);
      top[c] = m - M;
    }
  }

  const bool edge_filter = opt.max_edge > 0 && std::isfinite(opt.max_edge);
  const double max_e2 = edge_filter ? (opt.max_edge * kSub) * (opt.max_edge * kSub) : 0.0;
  const i64* X = s.x.data();
  const i64* Y = s.y.data();
  const double* Z = s.z.data();
  const int* TOP = top.data();
  // The vector pixel loop needs edge functions exact in float64: products of
  // coordinate differences below 2^26 are below 2^52.
#ifdef SNEROADSEG_AVX2_PATHS
  const bool vector_raster = !nearest && cpu_has_avx2() &&
                             (static_cast<i64>(width) + 2 * M + 2) * kSub < (i64{1} << 25) &&
                             (static_cast<i64>(height) + 2 * M + 2) * kSub < (i64{1} << 25);
#endif

  // Triangles are given as their three vertex ids (counter-clockwise).
  auto keep = [&](const std::int32_t* v) {
    if (!edge_filter) return true;
    for (int k = 0; k < 3; ++k) {
      const int a = v[k], b = v[(k + 1) % 3];
      const double dx = static_cast<double>(X[a] - X[b]), dy = static_cast<double>(Y[a] - Y[b]);
      if (dx * dx + dy * dy > max_e2) return false;
    }
    return true;
  };

  // The nearest point to image pixel (r, c), from a vertex of its triangle:
  // a greedy walk on the Delaunay graph ends at the nearest point (ties: the
  // smallest index among the nearest reached).
  auto nearest_point = [&](int ia, int ib, int ic, int r, int c) -> int {
    const i64 px = (c + M) * kSub + kHalf, py = (r + M) * kSub + kHalf;
    auto dist = [&](int i) { const i64 dx = X[i] - px, dy = Y[i] - py; return dx * dx + dy * dy; };
    int cur = ia;
    i64 dcur = dist(ia);
    for (int cand : {ib, ic}) {
      const i64 d = dist(cand);
      if (d < dcur || (d == dcur && cand < cur)) { cur = cand; dcur = d; }
    }
    for (;;) {
      int best = cur;
      i64 dbest = dcur;
      for (int k = adj_start[cur]; k < adj_start[cur + 1]; ++k) {
        const int cand = adj[k];
        const i64 d = dist(cand);
        if (d < dbest || (d == dbest && cand < best)) { best = cand; dbest = d; }
      }
      if (best == cur) return cur;
      cur = best;
      dcur = dbest;
    }
  };

  // Rasterise triangle t over its pixel centres. Inside = every edge function
  // > 0, or == 0 on an edge the triangle owns: the tie rule of a point pushed
  // infinitesimally left and up, so a centre on a shared edge or vertex
  // belongs to exactly one triangle (exact integers make this hold). Then no
  // two triangles write one pixel, and any thread order gives the same map.
  // With hull_edge = k, only the centres on edge k (a hull edge, which no
  // other triangle can own) are written.
  auto raster = [&](const std::int32_t* v, int hull_edge) {
    const int ia = v[0], ib = v[1], ic = v[2];
    const i64 ax = X[ia], ay = Y[ia], bx = X[ib], by = Y[ib], cx = X[ic], cy = Y[ic];
    const i64 area = orient(ax, ay, bx, by, cx, cy);
    if (area <= 0) return;  // cannot happen for a Delaunay triangle; be safe
    i64 x0 = std::min({ax, bx, cx}), x1 = std::max({ax, bx, cx});
    i64 y0 = std::min({ay, by, cy}), y1 = std::max({ay, by, cy});
    if (hull_edge >= 0) {  // the bounding box of the edge only
      const int e0 = v[hull_edge], e1 = v[(hull_edge + 1) % 3];
      x0 = std::min(X[e0], X[e1]); x1 = std::max(X[e0], X[e1]);
      y0 = std::min(Y[e0], Y[e1]); y1 = std::max(Y[e0], Y[e1]);
    }
    // Image pixel (r, c) has its centre at ((c + M) * kSub + kHalf, (r + M) * kSub + kHalf).
    const int r0 = static_cast<int>(std::max<i64>(0, -floor_sub(-(y0 - kHalf)) - M));
    const int r1 = static_cast<int>(std::min<i64>(height - 1, floor_sub(y1 - kHalf) - M));
    const int c0 = static_cast<int>(std::max<i64>(0, -floor_sub(-(x0 - kHalf)) - M));
    const int c1 = static_cast<int>(std::min<i64>(width - 1, floor_sub(x1 - kHalf) - M));
    if (r0 > r1 || c0 > c1) return;
    // Edge functions of the weights of a (edge b->c), b (c->a), c (a->b),
    // biased by -1 where the edge is not owned, so "inside" is ">= 0".
    auto bias = [hull_edge](i64 dx, i64 dy) -> i64 {
      return hull_edge >= 0 || dy > 0 || (dy == 0 && dx < 0) ? 0 : -1;
    };
    const i64 ba = bias(cx - bx, cy - by), bb = bias(ax - cx, ay - cy), bc = bias(bx - ax, by - ay);
    const i64 px0 = (c0 + M) * kSub + kHalf, py0 = (r0 + M) * kSub + kHalf;
    i64 ra = orient(bx, by, cx, cy, px0, py0), rb = orient(cx, cy, ax, ay, px0, py0),
        rc = orient(ax, ay, bx, by, px0, py0);
    const i64 sxa = -(cy - by) * kSub, sxb = -(ay - cy) * kSub, sxc = -(by - ay) * kSub;
    const i64 sya = (cx - bx) * kSub, syb = (ax - cx) * kSub, syc = (bx - ax) * kSub;
    const double inv = 1.0 / static_cast<double>(area);
    const double za = Z[ia] * inv, zb = Z[ib] * inv, zc = Z[ic] * inv;
#ifdef SNEROADSEG_AVX2_PATHS
    if (vector_raster && hull_edge < 0) {
      raster_rows_avx2(out, width, TOP, r0, r1, c0, c1, static_cast<double>(ra),
                       static_cast<double>(rb), static_cast<double>(rc), static_cast<double>(sxa),
                       static_cast<double>(sxb), static_cast<double>(sxc), static_cast<double>(sya),
                       static_cast<double>(syb), static_cast<double>(syc), static_cast<double>(-ba),
                       static_cast<double>(-bb), static_cast<double>(-bc), za, zb, zc);
      return;
    }
#endif
    for (int r = r0; r <= r1; ++r, ra += sya, rb += syb, rc += syc) {
      float* row = out + static_cast<std::size_t>(r) * width;
      i64 ea = ra + ba, eb = rb + bb, ec = rc + bc;
      for (int c = c0; c <= c1; ++c, ea += sxa, eb += sxb, ec += sxc) {
        if ((ea | eb | ec) < 0 || r < TOP[c]) continue;   // some weight negative, or above the top
        if (hull_edge >= 0 && (hull_edge == 0 ? ec : hull_edge == 1 ? ea : eb) != 0) continue;
        // The weights without the tie bias.
        const double wa = static_cast<double>(ea - ba), wb = static_cast<double>(eb - bb),
                     wc = static_cast<double>(ec - bc);
        row[c] = nearest ? static_cast<float>(Z[nearest_point(ia, ib, ic, r, c)])
                         : static_cast<float>(wa * za + wb * zb + wc * zc);
      }
    }
  };

  // Jobs, claimed in this order by this thread and any helper that is
  // running (workers.hpp): clearing bands of the map (a fresh array: page
  // faults), then drawing. Each pixel centre belongs to one triangle, so
  // which thread draws which triangle does not change the map.
  //   linear: one job per part of the edge store (the two top halves of the
  //   triangulation); each walks the faces met from its own edges and draws
  //   those whose lowest edge is its own, so listing and drawing both run
  //   on two threads, and no triangle array is built.
  //   nearest: chunks of the triangle list made above.
  constexpr int kBands = 8, kChunk = 256;
  const QuadEdges& m = *mesh.m;
  std::vector<char> met;  // per directed primal edge (e / 2): 1 = walked, 2 = outer face
  if (!nearest && mesh.hull >= 0) {
    met.assign(m.next.size() / 2, 0);
    int e = mesh.hull;
    do {
      met[e / 2] = 2;
      e = m.lnext(e);
    } while (e != mesh.hull);
  }
  std::atomic<int> cleared{0};
  std::atomic<i64> kept{0}, listed{0};
  const int draw_jobs =
      nearest ? (static_cast<int>(tr.tri.size() / 3) + kChunk - 1) / kChunk : (mesh.hull >= 0 ? 2 : 0);
  share_jobs(kBands + draw_jobs, threads, [&](int k) {
    if (k < kBands) {
      const std::size_t r0 = static_cast<std::size_t>(height) * k / kBands;
      const std::size_t r1 = static_cast<std::size_t>(height) * (k + 1) / kBands;
      std::fill(out + r0 * width, out + r1 * width, 0.0f);
      cleared.fetch_add(1, std::memory_order_acq_rel);
      return;
    }
    // Claimed after every band was, so the wait ends: a few pauses, then
    // short sleeps (a waiting thread should not slow the one it waits for
    // when the two share a core).
    for (int tries = 0; cleared.load(std::memory_order_acquire) < kBands;) {
      if (++tries < 64) {
#if defined(__x86_64__)
        __builtin_ia32_pause();
#endif
      } else {
        std::this_thread::sleep_for(std::chrono::microseconds(20));
      }
    }
    i64 mine = 0, seen_here = 0;
    if (nearest) {
      const int ntri = static_cast<int>(tr.tri.size() / 3);
      for (int t = (k - kBands) * kChunk, end = std::min(t + kChunk, ntri); t < end; ++t) {
        if (!keep(&tr.tri[3 * t])) continue;
        ++mine;
        raster(&tr.tri[3 * t], -1);
      }
    } else {
      const auto [q0, q1] = mesh.ranges[k - kBands];
      auto mine_edge = [&, q0 = q0, q1 = q1](int e) { return e >= 4 * q0 && e < 4 * q1; };
      for (int f = 4 * q0; f < 4 * q1; f += 2) {
        if (m.o(f) < 0 || met[f / 2]) continue;
        const int f1 = m.lnext(f), f2 = m.lnext(f1);
        for (const int g : {f, f1, f2})
          if (mine_edge(g)) met[g / 2] = 1;  // only this job's edges: no two jobs write one mark
        if (!mine_edge(std::min({f, f1, f2}))) continue;  // the other job draws it
        const std::int32_t v[3] = {mesh.ids[m.o(f)], mesh.ids[m.o(f1)], mesh.ids[m.o(f2)]};
        ++seen_here;
        if (!keep(v)) continue;
        ++mine;
        raster(v, -1);
      }
    }
    kept.fetch_add(mine, std::memory_order_relaxed);
    listed.fetch_add(seen_here, std::memory_order_relaxed);
  });
  const int ntri = static_cast<int>(nearest ? tr.tri.size() / 3 : listed.load());
  st.triangles = ntri;
  st.points_skipped = ntri == 0 ? np : 0;  // no triangle: fewer than 3 points, or all collinear
  st.triangles_kept = kept.load();
  // Centres exactly on the hull belong to the hull's triangles (as in
  // griddata); serial, along the hull, so shared hull vertices are written in
  // a fixed order. The triangle left of Sym(e), for e on the outer face, has
  // the hull edge as its edge 0.
  if (mesh.hull >= 0 && ntri > 0) {
    int e = mesh.hull;
    do {
      const int f = QuadEdges::sym(e), f1 = m.lnext(f), f2 = m.lnext(f1);
      if (m.lnext(f2) == f) {
        const std::int32_t v[3] = {mesh.ids[m.o(f)], mesh.ids[m.o(f1)], mesh.ids[m.o(f2)]};
        if (keep(v)) raster(v, 0);
      }
      e = m.lnext(e);
    } while (e != mesh.hull);
  }
  return st;
}

}  // namespace depth
}  // namespace sneroadseg
