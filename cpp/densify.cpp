// Dense depth from scattered image points: the points are reduced to one per
// pixel, triangulated (delaunay.cpp) and drawn (raster.cpp); this file holds
// the reduction and the job plan that spreads the work over threads.
#include "densify.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <numeric>
#include <thread>

#include "delaunay.hpp"
#include "parallel.hpp"
#include "raster.hpp"
#include "workers.hpp"

namespace sneroadseg {
namespace depth {
namespace {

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
// Top clip: the first image row kept in each column (+4 entries for vector
// loads), the highest (smallest) row holding a point within +-window columns;
// 0 everywhere when window < 0 (no clip).
std::vector<int> top_clip(const Snapped& s, int height, int width, int M, int window) {
  std::vector<int> top(width + 4, 0);
  if (window < 0) return top;
  const int gw = width + 2 * M;
  std::vector<int> col_top(gw, height + 2 * M);   // in grid rows
  for (std::size_t i = 0; i < s.row.size(); ++i) col_top[s.col[i]] = std::min(col_top[s.col[i]], s.row[i]);
  for (int c = 0; c < width; ++c) {
    int m = height + 2 * M;
    for (int d = std::max(0, c + M - window); d <= std::min(gw - 1, c + M + window); ++d) m = std::min(m, col_top[d]);
    top[c] = m - M;
  }
  return top;
}

}  // namespace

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
  std::vector<std::int32_t> tri;
  if (nearest) tri = triangle_list(mesh);

  std::vector<int> adj_start, adj;
  if (nearest) adjacency(tri, np, adj_start, adj);

  const std::vector<int> top = top_clip(s, height, width, M, opt.top_window);

  const bool edge_filter = opt.max_edge > 0 && std::isfinite(opt.max_edge);
  const double max_e2 = edge_filter ? (opt.max_edge * kSub) * (opt.max_edge * kSub) : 0.0;
  const i64* X = s.x.data();
  const i64* Y = s.y.data();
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

  RasterInput raster_in{X, Y, s.z.data(), top.data(), height, width, M, nearest};
  if (nearest) {
    raster_in.adj_start = adj_start.data();
    raster_in.adj = adj.data();
  }
  const TriangleRaster raster(raster_in);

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
      nearest ? (static_cast<int>(tri.size() / 3) + kChunk - 1) / kChunk : (mesh.hull >= 0 ? 2 : 0);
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
      const int ntri = static_cast<int>(tri.size() / 3);
      for (int t = (k - kBands) * kChunk, end = std::min(t + kChunk, ntri); t < end; ++t) {
        if (!keep(&tri[3 * t])) continue;
        ++mine;
        raster.draw(&tri[3 * t], -1, out);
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
        raster.draw(v, -1, out);
      }
    }
    kept.fetch_add(mine, std::memory_order_relaxed);
    listed.fetch_add(seen_here, std::memory_order_relaxed);
  });
  const int ntri = static_cast<int>(nearest ? tri.size() / 3 : listed.load());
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
        if (keep(v)) raster.draw(v, 0, out);
      }
      e = m.lnext(e);
    } while (e != mesh.hull);
  }
  return st;
}

}  // namespace depth
}  // namespace sneroadseg
