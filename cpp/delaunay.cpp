#include "delaunay.hpp"

#include <algorithm>
#include <cmath>
#include <initializer_list>

#include "parallel.hpp"
#include "workers.hpp"

namespace sneroadseg {
namespace depth {
namespace {

using i128 = __int128;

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

// Lexicographic order in a frame: axis 0 is (x, y); axis 1 is (y, -x), the
// points rotated by -90 degrees (a rotation keeps every predicate's sign).
inline bool before(const Pt& a, const Pt& b, int axis) {
  if (axis == 0) return a.x < b.x || (a.x == b.x && a.y < b.y);
  return a.y < b.y || (a.y == b.y && a.x > b.x);
}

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
}  // namespace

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

std::vector<std::int32_t> triangle_list(const Mesh& mesh) {
  const QuadEdges& m = *mesh.m;
  // Per directed primal edge (e / 2): 1 once its face is listed, or on the
  // outer face. Only the quad-edges handed out are looked at: the rest of the
  // store is not initialised.
  std::vector<char> met(m.next.size() / 2, 0);
  std::vector<std::int32_t> tri;
  if (mesh.hull < 0) return tri;
  tri.reserve(6 * mesh.ids.size() + 3);
  int e = mesh.hull;
  do {
    met[e / 2] = 1;
    e = m.lnext(e);
  } while (e != mesh.hull);
  for (const auto& [q0, q1] : mesh.ranges)
    for (int f = 4 * q0; f < 4 * q1; f += 2) {
      if (m.o(f) < 0 || met[f / 2]) continue;
      for (const int g : {f, m.lnext(f), m.lnext(m.lnext(f))}) {
        tri.push_back(mesh.ids[m.o(g)]);
        met[g / 2] = 1;
      }
    }
  return tri;
}

}  // namespace depth
}  // namespace sneroadseg
