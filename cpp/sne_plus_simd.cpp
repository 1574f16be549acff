// The SIMD SNE+ row (sne_plus_simd.hpp): one body (sne_plus_simd.inc)
// compiled for AVX2 and for AVX-512F, each inside its own target region so
// that the rest of the module stays plain x86-64.
#include "sne_plus_simd.hpp"

#include <algorithm>

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>

namespace sneroadseg {
namespace normals {
namespace detail {

#pragma GCC push_options
#pragma GCC target("avx2")
namespace avx2 {
using V = __m256;
using M = __m256;  // all-ones lanes where true
constexpr int kW = 8;
inline V ld(const float* p) { return _mm256_loadu_ps(p); }
inline void st(float* p, V x) { _mm256_storeu_ps(p, x); }
inline V set1(float x) { return _mm256_set1_ps(x); }
inline V add(V a, V b) { return _mm256_add_ps(a, b); }
inline V sub(V a, V b) { return _mm256_sub_ps(a, b); }
inline V mul(V a, V b) { return _mm256_mul_ps(a, b); }
inline V dvd(V a, V b) { return _mm256_div_ps(a, b); }
inline V sq(V a) { return _mm256_sqrt_ps(a); }
inline M gt(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_GT_OQ); }
inline M ge(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_GE_OQ); }
inline M eq(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_EQ_OQ); }
inline M neq(V a, V b) { return _mm256_cmp_ps(a, b, _CMP_NEQ_UQ); }  // C's !=
inline M mand(M a, M b) { return _mm256_and_ps(a, b); }
inline M mor(M a, M b) { return _mm256_or_ps(a, b); }
inline V one01(M m) { return _mm256_and_ps(m, _mm256_set1_ps(1.0f)); }
inline V keep(V x, M m) { return _mm256_and_ps(x, m); }
inline bool none(M m) { return _mm256_movemask_ps(m) == 0; }
// interleave3's shuffles in each 128-bit half (pixels 0-3 and 4-7), then the
// halves in pixel order: pure data movement.
inline void store_xyz(float* o, V X, V Y, V Z) {
  const V xy01 = _mm256_unpacklo_ps(X, Y), xy23 = _mm256_unpackhi_ps(X, Y);
  const V z0x1 = _mm256_shuffle_ps(Z, X, _MM_SHUFFLE(1, 1, 0, 0));
  const V y1z1 = _mm256_shuffle_ps(xy01, Z, _MM_SHUFFLE(1, 1, 3, 3));
  const V z2x3 = _mm256_shuffle_ps(Z, xy23, _MM_SHUFFLE(2, 2, 2, 2));
  const V y3z3 = _mm256_shuffle_ps(xy23, Z, _MM_SHUFFLE(3, 3, 3, 3));
  const V o0 = _mm256_shuffle_ps(xy01, z0x1, _MM_SHUFFLE(2, 0, 1, 0));
  const V o1 = _mm256_shuffle_ps(y1z1, xy23, _MM_SHUFFLE(1, 0, 2, 0));
  const V o2 = _mm256_shuffle_ps(z2x3, y3z3, _MM_SHUFFLE(2, 0, 2, 0));
  _mm256_storeu_ps(o + 0, _mm256_permute2f128_ps(o0, o1, 0x20));
  _mm256_storeu_ps(o + 8, _mm256_permute2f128_ps(o2, o0, 0x30));
  _mm256_storeu_ps(o + 16, _mm256_permute2f128_ps(o1, o2, 0x31));
}
#include "sne_plus_simd.inc"
}  // namespace avx2
#pragma GCC pop_options

#pragma GCC push_options
#pragma GCC target("avx512f")
// GCC 12 warns that _mm512_sqrt_ps's internal _mm512_undefined_ps() is
// uninitialised (a known false positive of the header).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
namespace avx512 {
using V = __m512;
using M = __mmask16;
constexpr int kW = 16;
inline V ld(const float* p) { return _mm512_loadu_ps(p); }
inline void st(float* p, V x) { _mm512_storeu_ps(p, x); }
inline V set1(float x) { return _mm512_set1_ps(x); }
inline V add(V a, V b) { return _mm512_add_ps(a, b); }
inline V sub(V a, V b) { return _mm512_sub_ps(a, b); }
inline V mul(V a, V b) { return _mm512_mul_ps(a, b); }
inline V dvd(V a, V b) { return _mm512_div_ps(a, b); }
inline V sq(V a) { return _mm512_sqrt_ps(a); }
inline M gt(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_GT_OQ); }
inline M ge(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_GE_OQ); }
inline M eq(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_EQ_OQ); }
inline M neq(V a, V b) { return _mm512_cmp_ps_mask(a, b, _CMP_NEQ_UQ); }
inline M mand(M a, M b) { return static_cast<M>(a & b); }
inline M mor(M a, M b) { return static_cast<M>(a | b); }
inline V one01(M m) { return _mm512_maskz_mov_ps(m, _mm512_set1_ps(1.0f)); }
inline V keep(V x, M m) { return _mm512_maskz_mov_ps(m, x); }
inline bool none(M m) { return m == 0; }
// interleave3's shuffles in each 128-bit quarter (pixels 4q .. 4q + 3),
// then the quarters stored in pixel order: pure data movement.
inline void store_xyz(float* o, V X, V Y, V Z) {
  const V xy01 = _mm512_unpacklo_ps(X, Y), xy23 = _mm512_unpackhi_ps(X, Y);
  const V z0x1 = _mm512_shuffle_ps(Z, X, _MM_SHUFFLE(1, 1, 0, 0));
  const V y1z1 = _mm512_shuffle_ps(xy01, Z, _MM_SHUFFLE(1, 1, 3, 3));
  const V z2x3 = _mm512_shuffle_ps(Z, xy23, _MM_SHUFFLE(2, 2, 2, 2));
  const V y3z3 = _mm512_shuffle_ps(xy23, Z, _MM_SHUFFLE(3, 3, 3, 3));
  const V o0 = _mm512_shuffle_ps(xy01, z0x1, _MM_SHUFFLE(2, 0, 1, 0));
  const V o1 = _mm512_shuffle_ps(y1z1, xy23, _MM_SHUFFLE(1, 0, 2, 0));
  const V o2 = _mm512_shuffle_ps(z2x3, y3z3, _MM_SHUFFLE(2, 0, 2, 0));
  _mm_storeu_ps(o + 0, _mm512_extractf32x4_ps(o0, 0));
  _mm_storeu_ps(o + 4, _mm512_extractf32x4_ps(o1, 0));
  _mm_storeu_ps(o + 8, _mm512_extractf32x4_ps(o2, 0));
  _mm_storeu_ps(o + 12, _mm512_extractf32x4_ps(o0, 1));
  _mm_storeu_ps(o + 16, _mm512_extractf32x4_ps(o1, 1));
  _mm_storeu_ps(o + 20, _mm512_extractf32x4_ps(o2, 1));
  _mm_storeu_ps(o + 24, _mm512_extractf32x4_ps(o0, 2));
  _mm_storeu_ps(o + 28, _mm512_extractf32x4_ps(o1, 2));
  _mm_storeu_ps(o + 32, _mm512_extractf32x4_ps(o2, 2));
  _mm_storeu_ps(o + 36, _mm512_extractf32x4_ps(o0, 3));
  _mm_storeu_ps(o + 40, _mm512_extractf32x4_ps(o1, 3));
  _mm_storeu_ps(o + 44, _mm512_extractf32x4_ps(o2, 3));
}
#include "sne_plus_simd.inc"
}  // namespace avx512
#pragma GCC diagnostic pop
#pragma GCC pop_options

void sne_plus_row_avx2(const SnePlusRow& r) { avx2::row(r); }
void sne_plus_row_avx512(const SnePlusRow& r) { avx512::row(r); }

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
#endif
