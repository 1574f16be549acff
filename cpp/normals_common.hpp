// Internals shared by the normal estimators (normals.cpp, normals_baselines.cpp,
// normals_fit.cpp):
// the zero-padded depth image and the inverse-depth gradient. Not public API.
#pragma once
#include <cstdint>
#include <vector>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "normals.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {

// Depth copied into a frame of `pad` pixels on every side, with every invalid
// value (<= 0, NaN, inf) and everything outside the image replaced by 0. After
// this, "valid" is simply `z > 0` and no loop needs a bounds check.
// T is float or double: the estimators compute in the precision of the input.
// A PaddedDepth holds a band of rows only: image rows [top, top + held) (top
// and the band may reach `pad` rows outside the image), so that each job of
// a call pads just the rows it reads into memory it keeps between calls.
template <typename T>
struct PaddedDepth {
  std::int64_t rows = 0, cols = 0, pad = 0, stride = 0, top = 0, held = 0;
  std::vector<T> z;
  // Pointer to pixel (v, u) of the image; v and u may reach `pad` outside it
  // (v within the band).
  const T* at(std::int64_t v, std::int64_t u) const {
    return z.data() + (v - top) * stride + (u + pad);
  }
};

// Makes Z hold image rows [v0 - pad, v1 + pad) of the rows x cols depth
// image, padded as described above; reuses Z's memory.
template <typename T>
void fill_padded_band(PaddedDepth<T>& Z, const T* depth, std::int64_t rows, std::int64_t cols,
                      std::int64_t pad, std::int64_t v0, std::int64_t v1);

// The inverse-depth gradient of one image row: gu[u] = d(1/z)/du and
// gv[u] = d(1/z)/dv in units of 1/(metre pixel), and ok[u] = 1 (else 0) where the centre
// depth is valid and both derivatives are defined. Validity comes from
// comparisons of depths with 0 only, so it never depends on rounding.
// G is the precision of the arithmetic (the baselines use double on float depth).
// wsum_u, wsum_v: scratch of one row.
template <typename T, typename G>
void row_gradient(const PaddedDepth<T>& Z, std::int64_t v, Kernel kernel, G* gu, G* gv,
                  G* ok, G* wsum_u, G* wsum_v);

// The normal facing the camera: n . q <= 0, ties (n . q == 0) take nz <= 0.
// rx = (u - u0) / fx and ry = (v - v0) / fy are the pixel's ray slopes.
template <typename T>
inline void orient(T& nx, T& ny, T& nz, T rx, T ry) {
  const T s = nx * rx + ny * ry + nz;
  if (s > 0 || (s == 0 && nz > 0)) {
    nx = -nx;
    ny = -ny;
    nz = -nz;
  }
}

#if defined(__SSE2__)
// Four pixels' normals from component vectors (x0..x3, y0..y3, z0..z3) into
// the interleaved layout of the output: v[0] = x0 y0 z0 x1, v[1] = y1 z1 x2
// y2, v[2] = z2 x3 y3 z3. Pure data movement.
inline void interleave_xyz4(__m128 x, __m128 y, __m128 z, __m128* v) {
  const __m128 xy01 = _mm_unpacklo_ps(x, y);                           // x0 y0 x1 y1
  const __m128 xy23 = _mm_unpackhi_ps(x, y);                           // x2 y2 x3 y3
  const __m128 z0x1 = _mm_shuffle_ps(z, x, _MM_SHUFFLE(1, 1, 0, 0));     // z0 z0 x1 x1
  const __m128 y1z1 = _mm_shuffle_ps(xy01, z, _MM_SHUFFLE(1, 1, 3, 3));  // y1 y1 z1 z1
  const __m128 z2x3 = _mm_shuffle_ps(z, xy23, _MM_SHUFFLE(2, 2, 2, 2));  // z2 z2 x3 x3
  const __m128 y3z3 = _mm_shuffle_ps(xy23, z, _MM_SHUFFLE(3, 3, 3, 3));  // y3 y3 z3 z3
  v[0] = _mm_shuffle_ps(xy01, z0x1, _MM_SHUFFLE(2, 0, 1, 0));
  v[1] = _mm_shuffle_ps(y1z1, xy23, _MM_SHUFFLE(1, 0, 2, 0));
  v[2] = _mm_shuffle_ps(z2x3, y3z3, _MM_SHUFFLE(2, 0, 2, 0));
}
#endif

// Per-row estimators of the baselines (normals_baselines.cpp). They write
// rows x 3 floats of the row `v` into `out_row`; gu, gv, ok as above.
template <typename T>
void row_signed_arc(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, Method method,
                    int radius, const double* gu, const double* gv, const double* ok,
                    float* out_row);
template <typename T>
void row_plane_pca(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, int radius,
                   float* out_row);

// The inverse-depth plane fit over whole images (normals_fit.cpp; its passes
// and files in normals_fit.hpp): passes over the image instead of rows,
// always in double precision.
template <typename T>
void inverse_depth_fit(const T* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
                       int radius, int num_threads, float* out);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
