#include "densify.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "parallel.hpp"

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

inline int nxt(int h) { return h % 3 == 2 ? h - 2 : h + 1; }
inline int prv(int h) { return h % 3 == 0 ? h + 2 : h - 1; }

// floor(a / b) for b > 0.
inline i64 floor_div(i64 a, i64 b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

// Incremental sweep-hull Delaunay: points enter in order of (exact) distance
// from a centre, so each new point lies strictly outside the convex hull of
// the earlier ones; it is joined to every hull edge it sees and the new
// triangles are made Delaunay by Lawson flips.
class Sweep {
 public:
  Sweep(const std::vector<i64>& x, const std::vector<i64>& y) : gx_(x), gy_(y) {}

  Triangulation run() {
    Triangulation out;
    const int n = static_cast<int>(gx_.size());
    if (n < 3) {
      out.skipped = n;
      return out;
    }
    // Work on a copy in insertion order: the sweep front then touches
    // neighbouring memory, which matters more than the arithmetic.
    std::vector<int> order = sorted_by_distance();
    p_.resize(n);
    for (int i = 0; i < n; ++i) p_[i] = {gx_[order[i]], gy_[order[i]]};
    // Seed: the two nearest points and the next point not collinear with them.
    int k = -1;
    for (int i = 2; i < n; ++i) {
      if (orient(p_[0].x, p_[0].y, p_[1].x, p_[1].y, p_[i].x, p_[i].y) != 0) {
        k = i;
        break;
      }
    }
    if (k < 0) {  // all collinear: no triangle
      out.skipped = n;
      return out;
    }
    start(0, 1, k, n);
    for (int i = 2; i < n; ++i) {
      if (i == k) continue;
      if (!insert(i)) ++out.skipped;
    }
    for (auto& v : tri_) v = order[v];
    out.tri = std::move(tri_);
    out.opp = std::move(opp_);
    return out;
  }

 private:
  const std::vector<i64>& gx_;
  const std::vector<i64>& gy_;
  struct Pt { i64 x, y; };
  std::vector<Pt> p_;  // coordinates in insertion order, packed: one cache line per point
  i64 cx_ = 0, cy_ = 0;
  std::vector<std::int32_t> tri_, opp_;
  std::vector<int> hnext_, hprev_, htri_, hash_;
  std::vector<char> on_hull_;
  std::vector<int> stack_;

  std::vector<int> sorted_by_distance() {
    const int n = static_cast<int>(gx_.size());
    i64 x0 = gx_[0], x1 = gx_[0], y0 = gy_[0], y1 = gy_[0];
    for (int i = 1; i < n; ++i) {
      x0 = std::min(x0, gx_[i]); x1 = std::max(x1, gx_[i]);
      y0 = std::min(y0, gy_[i]); y1 = std::max(y1, gy_[i]);
    }
    cx_ = (x0 + x1) / 2;
    cy_ = (y0 + y1) / 2;
    std::vector<std::pair<i64, int>> key(n);
    for (int i = 0; i < n; ++i) {
      const i64 dx = gx_[i] - cx_, dy = gy_[i] - cy_;
      key[i] = {dx * dx + dy * dy, i};
    }
    std::sort(key.begin(), key.end());
    std::vector<int> order(n);
    for (int i = 0; i < n; ++i) order[i] = key[i].second;
    return order;
  }

  int hash_key(int p) const {
    // Monotone pseudo-angle of p around the centre, in [0, 1).
    const double dx = static_cast<double>(p_[p].x - cx_), dy = static_cast<double>(p_[p].y - cy_);
    const double s = std::fabs(dx) + std::fabs(dy);
    double t = s > 0 ? dx / s : 0.0;
    t = (dy > 0 ? 3.0 - t : 1.0 + t) / 4.0;
    const int m = static_cast<int>(hash_.size());
    int key = static_cast<int>(std::floor(t * m));
    return std::min(std::max(key, 0), m - 1);
  }

  int add_tri(int a, int b, int c) {
    const int t = static_cast<int>(tri_.size());
    tri_.push_back(a); tri_.push_back(b); tri_.push_back(c);
    opp_.push_back(-1); opp_.push_back(-1); opp_.push_back(-1);
    return t;
  }

  // Make half-edges h and g twins; a half-edge without a twin is a hull edge,
  // recorded under its start vertex (each hull vertex starts one hull edge).
  void link(int h, int g) {
    opp_[h] = g;
    if (g >= 0) opp_[g] = h;
    else htri_[tri_[h]] = h;
  }

  bool visible(int i, int j, int p) const {
    return orient(p_[i].x, p_[i].y, p_[j].x, p_[j].y, p_[p].x, p_[p].y) < 0;
  }

  void start(int a, int b, int c, int n) {
    if (orient(p_[a].x, p_[a].y, p_[b].x, p_[b].y, p_[c].x, p_[c].y) < 0) std::swap(b, c);
    tri_.reserve(6 * static_cast<std::size_t>(n));
    opp_.reserve(6 * static_cast<std::size_t>(n));
    hnext_.assign(n, -1); hprev_.assign(n, -1); htri_.assign(n, -1); on_hull_.assign(n, 0);
    hash_.assign(std::max(1, static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n))))), -1);
    const int t = add_tri(a, b, c);
    hnext_[a] = b; hnext_[b] = c; hnext_[c] = a;
    hprev_[b] = a; hprev_[c] = b; hprev_[a] = c;
    htri_[a] = t; htri_[b] = t + 1; htri_[c] = t + 2;
    for (int v : {a, b, c}) { on_hull_[v] = 1; hash_[hash_key(v)] = v; }
  }

  bool insert(int p) {
    // A hull vertex near p's direction from the centre, then the first hull
    // edge that p sees (the visible edges of a convex hull are contiguous).
    const int m = static_cast<int>(hash_.size());
    const int key = hash_key(p);
    int s = -1;
    for (int j = 0; j < m; ++j) {
      const int cand = hash_[(key + j) % m];
      if (cand >= 0 && on_hull_[cand]) { s = cand; break; }
    }
    if (s < 0) return false;
    const int e0 = hprev_[s];
    int e = e0;
    while (!visible(e, hnext_[e], p)) {
      e = hnext_[e];
      if (e == e0) return false;  // sees no edge: a duplicate point
    }
    for (int guard = 0; visible(hprev_[e], e, p) && guard < static_cast<int>(p_.size()) + 3; ++guard) e = hprev_[e];

    int i = e, j = hnext_[i];
    int t = add_tri(j, i, p);  // half-edges j->i, i->p, p->j
    link(t, htri_[i]);
    hnext_[i] = p; hprev_[p] = i; hnext_[p] = j; hprev_[j] = p; on_hull_[p] = 1;
    htri_[i] = t + 1; htri_[p] = t + 2;
    legalize(t);
    for (;;) {
      j = hnext_[p];
      const int k = hnext_[j];
      if (k == i || !visible(j, k, p)) break;
      t = add_tri(k, j, p);  // half-edges k->j, j->p, p->k
      link(t, htri_[j]);
      link(t + 1, htri_[p]);
      htri_[p] = t + 2;
      hnext_[p] = k; hprev_[k] = p; on_hull_[j] = 0;
      legalize(t);
    }
    hash_[hash_key(p)] = p;
    hash_[hash_key(i)] = i;
    return true;
  }

  // Lawson flips from half-edge h, whose triangle's third vertex is the new
  // point; only edges opposite the new point can become illegal.
  void legalize(int h0) {
    stack_.clear();
    stack_.push_back(h0);
    while (!stack_.empty()) {
      const int h = stack_.back();
      stack_.pop_back();
      const int g = opp_[h];
      if (g < 0) continue;
      const int hn = nxt(h), hp = prv(h), gn = nxt(g), gp = prv(g);
      const int a = tri_[h], b = tri_[hn], c = tri_[hp], d = tri_[gp];
      if (!in_circle(p_[a].x, p_[a].y, p_[b].x, p_[b].y, p_[c].x, p_[c].y, p_[d].x, p_[d].y)) continue;
      // Flip a-b to c-d: (a, b, c) + (b, a, d) -> (c, a, d) + (d, b, c).
      const int o_hn = opp_[hn], o_hp = opp_[hp], o_gn = opp_[gn], o_gp = opp_[gp];
      tri_[h] = c; tri_[hn] = a; tri_[hp] = d;
      tri_[g] = d; tri_[gn] = b; tri_[gp] = c;
      link(h, o_hp);
      link(hn, o_gn);
      link(hp, gp);
      link(g, o_gp);
      link(gn, o_hn);
      stack_.push_back(hn);
      stack_.push_back(g);
    }
  }
};

struct Snapped {
  std::vector<i64> x, y;   // snapped coordinates, (u + 0.5) * kSub
  std::vector<double> z;
  std::vector<int> row, col;
};

// One point per pixel (smallest z; ties: the first given), in row-major pixel order.
// The grid is the image grown by `margin` pixels on every side: points just
// outside the image still span triangles over its border pixels.
Snapped reduce_points(const double* u, const double* v, const double* z, std::size_t n, int height,
                      int width, int margin, DensifyStats& st) {
  const int gw = width + 2 * margin, gh = height + 2 * margin;
  std::vector<std::int32_t> best(static_cast<std::size_t>(gh) * gw, -1);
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
    const std::size_t pix = static_cast<std::size_t>(tv) * gw + static_cast<std::size_t>(tu);
    const std::int32_t cur = best[pix];
    if (cur < 0) ++st.points_unique;
    if (cur < 0 || z[i] < z[cur]) best[pix] = static_cast<std::int32_t>(i);
  }
  Snapped s;
  const std::size_t m = static_cast<std::size_t>(st.points_unique);
  s.x.reserve(m); s.y.reserve(m); s.z.reserve(m); s.row.reserve(m); s.col.reserve(m);
  for (std::size_t pix = 0; pix < best.size(); ++pix) {
    const std::int32_t i = best[pix];
    if (i < 0) continue;
    // floor of the same (u + 0.5) that chose the pixel: the snapped point
    // stays inside its pixel, so no two points coincide.
    s.x.push_back(static_cast<i64>((u[i] + (0.5 + margin)) * kSub));   // >= 0: truncation is floor
    s.y.push_back(static_cast<i64>((v[i] + (0.5 + margin)) * kSub));
    s.z.push_back(z[i]);
    s.row.push_back(static_cast<int>(pix / gw));   // grid rows/columns: image ones + margin
    s.col.push_back(static_cast<int>(pix % gw));
  }
  return s;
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

}  // namespace

Triangulation delaunay(const std::vector<std::int64_t>& x, const std::vector<std::int64_t>& y) {
  Sweep sweep(x, y);
  return sweep.run();
}

DensifyStats densify(const double* u, const double* v, const double* z, std::size_t n, int height,
                     int width, const DensifyOptions& opt, float* out) {
  DensifyStats st;
  st.points_in = static_cast<i64>(n);
  const std::size_t npix = static_cast<std::size_t>(height) * width;
  std::fill(out, out + npix, 0.0f);
  const int M = opt.margin;
  Snapped s = reduce_points(u, v, z, n, height, width, M, st);
  const int np = static_cast<int>(s.z.size());
  Triangulation tr = delaunay(s.x, s.y);
  st.points_skipped = tr.skipped;
  const int ntri = static_cast<int>(tr.tri.size() / 3);
  st.triangles = ntri;

  std::vector<int> adj_start, adj;
  const bool nearest = opt.method == DensifyMethod::Nearest;
  if (nearest) adjacency(tr.tri, np, adj_start, adj);

  // Top clip: the highest (smallest) row holding a point in each column,
  // then its minimum over +-top_window columns.
  std::vector<int> top(width, 0);   // first image row kept in each column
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
  const std::int32_t* T = tr.tri.data();
  const std::int32_t* O = tr.opp.data();
  const int* TOP = top.data();

  auto keep = [&](int t) {
    if (!edge_filter) return true;
    for (int k = 0; k < 3; ++k) {
      const int a = T[3 * t + k], b = T[3 * t + (k + 1) % 3];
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
  auto raster = [&](int t, int hull_edge) {
    const int ia = T[3 * t], ib = T[3 * t + 1], ic = T[3 * t + 2];
    const i64 ax = X[ia], ay = Y[ia], bx = X[ib], by = Y[ib], cx = X[ic], cy = Y[ic];
    const i64 area = orient(ax, ay, bx, by, cx, cy);
    if (area <= 0) return;  // cannot happen for a Delaunay triangle; be safe
    i64 x0 = std::min({ax, bx, cx}), x1 = std::max({ax, bx, cx});
    i64 y0 = std::min({ay, by, cy}), y1 = std::max({ay, by, cy});
    if (hull_edge >= 0) {  // the bounding box of the edge only
      const int e0 = T[3 * t + hull_edge], e1 = T[3 * t + (hull_edge + 1) % 3];
      x0 = std::min(X[e0], X[e1]); x1 = std::max(X[e0], X[e1]);
      y0 = std::min(Y[e0], Y[e1]); y1 = std::max(Y[e0], Y[e1]);
    }
    // Image pixel (r, c) has its centre at ((c + M) * kSub + kHalf, (r + M) * kSub + kHalf).
    const int r0 = static_cast<int>(std::max<i64>(0, -floor_div(-(y0 - kHalf), kSub) - M));
    const int r1 = static_cast<int>(std::min<i64>(height - 1, floor_div(y1 - kHalf, kSub) - M));
    const int c0 = static_cast<int>(std::max<i64>(0, -floor_div(-(x0 - kHalf), kSub) - M));
    const int c1 = static_cast<int>(std::min<i64>(width - 1, floor_div(x1 - kHalf, kSub) - M));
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

  i64 kept = 0;
#pragma omp parallel for schedule(dynamic, 256) reduction(+ : kept) num_threads(resolve_threads(opt.num_threads))
  for (int t = 0; t < ntri; ++t) {
    if (!keep(t)) continue;
    ++kept;
    raster(t, -1);
  }
  st.triangles_kept = kept;
  // Centres exactly on the hull belong to the hull's triangles (as in
  // griddata); serial, so shared hull vertices are written in a fixed order.
  for (int t = 0; t < ntri; ++t) {
    if (!keep(t)) continue;
    for (int k = 0; k < 3; ++k)
      if (O[3 * t + k] < 0) raster(t, k);
  }
  return st;
}

}  // namespace depth
}  // namespace sneroadseg
