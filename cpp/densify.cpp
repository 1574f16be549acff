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

// Triangles kept by the max_edge filter, given as their three vertex ids
// (counter-clockwise): every edge at most max_edge pixels long.
struct EdgeFilter {
  const i64* X;
  const i64* Y;
  bool on;
  double max_e2;  // (max_edge * kSub)^2, in snapped units
  bool operator()(const std::int32_t* v) const {
    if (!on) return true;
    for (int k = 0; k < 3; ++k) {
      const int a = v[k], b = v[(k + 1) % 3];
      const double dx = static_cast<double>(X[a] - X[b]), dy = static_cast<double>(Y[a] - Y[b]);
      if (dx * dx + dy * dy > max_e2) return false;
    }
    return true;
  }
};

// The hand-off between the jobs of one share_jobs call: each of the first
// `count` jobs calls done() when its work is finished, and a later job calls
// wait() before work that needs theirs. The wait ends because share_jobs
// claims jobs in order (workers.hpp): when a later job runs, every one of
// the first `count` has been claimed by a running thread. It spins a few
// pauses (those jobs are short), then sleeps 20 us at a time, so that a
// waiting thread does not slow the one it waits for when the two share a core.
class JobGate {
 public:
  explicit JobGate(int count) : count_(count) {}
  void done() { finished_.fetch_add(1, std::memory_order_acq_rel); }
  void wait() const {
    for (int tries = 0; finished_.load(std::memory_order_acquire) < count_;) {
      if (++tries < 64) {
#if defined(__x86_64__)
        __builtin_ia32_pause();
#endif
      } else {
        std::this_thread::sleep_for(std::chrono::microseconds(20));
      }
    }
  }

 private:
  const int count_;
  std::atomic<int> finished_{0};
};

// Per directed primal edge (e / 2) of the mesh, for the linear draw: 2 on the
// outer face, else 0 (a draw job sets 1 once it has walked the edge's face).
std::vector<char> outer_face_marks(const Mesh& mesh) {
  const QuadEdges& m = *mesh.m;
  std::vector<char> met(m.next.size() / 2, 0);
  int e = mesh.hull;
  do {
    met[e / 2] = 2;
    e = m.lnext(e);
  } while (e != mesh.hull);
  return met;
}

// What a draw job counts: triangles drawn (kept by the filter) and, for the
// linear draw, triangles met.
struct DrawCounts {
  i64 kept = 0, listed = 0;
};

// Linear draw job `part` (0 or 1: the two top halves of the edge store):
// walks the faces met from its own edges and draws those whose lowest edge
// is its own, so no triangle array is built and no two jobs draw one face.
DrawCounts draw_part(const Mesh& mesh, int part, const EdgeFilter& keep,
                     const TriangleRaster& raster, std::vector<char>& met, float* out) {
  const QuadEdges& m = *mesh.m;
  const auto [q0, q1] = mesh.ranges[part];
  auto mine_edge = [q0 = q0, q1 = q1](int e) { return e >= 4 * q0 && e < 4 * q1; };
  DrawCounts n;
  for (int f = 4 * q0; f < 4 * q1; f += 2) {
    if (m.o(f) < 0 || met[f / 2]) continue;
    const int f1 = m.lnext(f), f2 = m.lnext(f1);
    for (const int g : {f, f1, f2})
      if (mine_edge(g)) met[g / 2] = 1;  // only this job's edges: no two jobs write one mark
    if (!mine_edge(std::min({f, f1, f2}))) continue;  // the other job draws it
    const std::int32_t v[3] = {mesh.ids[m.o(f)], mesh.ids[m.o(f1)], mesh.ids[m.o(f2)]};
    ++n.listed;
    if (!keep(v)) continue;
    ++n.kept;
    raster.draw(v, -1, out);
  }
  return n;
}

// Nearest draw job: triangles [t0, t1) of the triangle list.
DrawCounts draw_chunk(const std::vector<std::int32_t>& tri, int t0, int t1,
                      const EdgeFilter& keep, const TriangleRaster& raster, float* out) {
  DrawCounts n;
  for (int t = t0; t < t1; ++t) {
    if (!keep(&tri[3 * t])) continue;
    ++n.kept;
    raster.draw(&tri[3 * t], -1, out);
  }
  return n;
}

// Centres exactly on the hull belong to the hull's triangles (as in
// griddata); serial, along the hull, so shared hull vertices are written in
// a fixed order. The triangle left of Sym(e), for e on the outer face, has
// the hull edge as its edge 0.
void draw_hull(const Mesh& mesh, const EdgeFilter& keep, const TriangleRaster& raster,
               float* out) {
  const QuadEdges& m = *mesh.m;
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
  // front; linear draws straight from the edge store (draw_part).
  std::vector<std::int32_t> tri;
  std::vector<int> adj_start, adj;
  if (nearest) {
    tri = triangle_list(mesh);
    adjacency(tri, np, adj_start, adj);
  }
  const std::vector<int> top = top_clip(s, height, width, M, opt.top_window);
  const bool edge_filter = opt.max_edge > 0 && std::isfinite(opt.max_edge);
  const EdgeFilter keep{s.x.data(), s.y.data(), edge_filter,
                        edge_filter ? (opt.max_edge * kSub) * (opt.max_edge * kSub) : 0.0};
  RasterInput raster_in{s.x.data(), s.y.data(), s.z.data(), top.data(), height, width, M, nearest};
  if (nearest) {
    raster_in.adj_start = adj_start.data();
    raster_in.adj = adj.data();
  }
  const TriangleRaster raster(raster_in);

  // Jobs, claimed in this order by this thread and any helper that is
  // running (workers.hpp): clearing bands of the map (a fresh array: page
  // faults), then drawing, once every band is clear (JobGate). Each pixel
  // centre belongs to one triangle, so which thread draws which triangle
  // does not change the map. linear: one job per part of the edge store
  // (draw_part), so listing and drawing both run on two threads; nearest:
  // chunks of the triangle list made above.
  constexpr int kBands = 8, kChunk = 256;
  std::vector<char> met;
  if (!nearest && mesh.hull >= 0) met = outer_face_marks(mesh);
  const int ntri_list = static_cast<int>(tri.size() / 3);
  const int draw_jobs = nearest ? (ntri_list + kChunk - 1) / kChunk : (mesh.hull >= 0 ? 2 : 0);
  JobGate cleared(kBands);
  std::atomic<i64> kept{0}, listed{0};
  share_jobs(kBands + draw_jobs, threads, [&](int k) {
    if (k < kBands) {
      const std::size_t r0 = static_cast<std::size_t>(height) * k / kBands;
      const std::size_t r1 = static_cast<std::size_t>(height) * (k + 1) / kBands;
      std::fill(out + r0 * width, out + r1 * width, 0.0f);
      cleared.done();
      return;
    }
    cleared.wait();
    const int t0 = (k - kBands) * kChunk;
    const DrawCounts c =
        nearest ? draw_chunk(tri, t0, std::min(t0 + kChunk, ntri_list), keep, raster, out)
                : draw_part(mesh, k - kBands, keep, raster, met, out);
    kept.fetch_add(c.kept, std::memory_order_relaxed);
    listed.fetch_add(c.listed, std::memory_order_relaxed);
  });
  const int ntri = static_cast<int>(nearest ? ntri_list : listed.load());
  st.triangles = ntri;
  st.points_skipped = ntri == 0 ? np : 0;  // no triangle: fewer than 3 points, or all collinear
  st.triangles_kept = kept.load();
  if (mesh.hull >= 0 && ntri > 0) draw_hull(mesh, keep, raster, out);
  return st;
}

}  // namespace depth
}  // namespace sneroadseg
