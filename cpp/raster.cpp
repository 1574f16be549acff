#include "raster.hpp"

#include <algorithm>
#include <cstddef>
#include <initializer_list>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "clones.hpp"

namespace sneroadseg {
namespace depth {
namespace {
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

TriangleRaster::TriangleRaster(const RasterInput& in) : in_(in) {
  // The vector pixel loop needs edge functions exact in float64: products of
  // coordinate differences below 2^26 are below 2^52.
#ifdef SNEROADSEG_AVX2_PATHS
  const int M = in.margin;
  vector_rows_ = !in.nearest && cpu_has_avx2() &&
                 (static_cast<i64>(in.width) + 2 * M + 2) * kSub < (i64{1} << 25) &&
                 (static_cast<i64>(in.height) + 2 * M + 2) * kSub < (i64{1} << 25);
#endif
}

// The nearest point to image pixel (r, c), from a vertex of its triangle:
// a greedy walk on the Delaunay graph ends at the nearest point (ties: the
// smallest index among the nearest reached).
int TriangleRaster::nearest_point(int ia, int ib, int ic, int r, int c) const {
  const i64* X = in_.x;
  const i64* Y = in_.y;
  const i64 px = (c + in_.margin) * kSub + kHalf, py = (r + in_.margin) * kSub + kHalf;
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
    for (int k = in_.adj_start[cur]; k < in_.adj_start[cur + 1]; ++k) {
      const int cand = in_.adj[k];
      const i64 d = dist(cand);
      if (d < dbest || (d == dbest && cand < best)) { best = cand; dbest = d; }
    }
    if (best == cur) return cur;
    cur = best;
    dcur = dbest;
  }
}

void TriangleRaster::draw(const std::int32_t* v, int hull_edge, float* out) const {
  const i64* X = in_.x;
  const i64* Y = in_.y;
  const double* Z = in_.z;
  const int* TOP = in_.top;
  const int M = in_.margin, height = in_.height, width = in_.width;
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
  if (vector_rows_ && hull_edge < 0) {
    raster_rows_avx2(out, width, TOP, r0, r1, c0, c1, static_cast<double>(ra),
                     static_cast<double>(rb), static_cast<double>(rc), static_cast<double>(sxa),
                     static_cast<double>(sxb), static_cast<double>(sxc), static_cast<double>(sya),
                     static_cast<double>(syb), static_cast<double>(syc), static_cast<double>(-ba),
                     static_cast<double>(-bb), static_cast<double>(-bc), za, zb, zc);
    return;
  }
#endif
  const bool nearest = in_.nearest;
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
}

}  // namespace depth
}  // namespace sneroadseg
