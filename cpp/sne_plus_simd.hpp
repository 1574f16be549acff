// SNE+ for one row of float32 depth in AVX2 (8 pixels a step) and AVX-512
// (16), picked at run time (normals.cpp). Not public API.
//
// Where the time went (callgrind, 1242 x 375, radius 1, one thread): the
// portable row code makes one pass over the row per neighbour offset
// (accumulate_neighbour, 32 % of the instructions) and one pass per step
// of the normal (the row loop, half_angle_normal, normalise_and_orient,
// sqrt_row: 38 %), each pass loading and storing whole rows of C, S, g, p,
// gu, gv, and the passes outside the AVX2 clones ran 4 pixels a step (SSE2).
// Here one register-resident pass does it all for a run of pixels: every
// neighbour is added to C and S held in registers (one load per neighbour
// instead of nine memory operations), and the normal is finished before
// the next run. Every pixel goes through the very same IEEE operations in
// the same order as the portable code (products by 0/1 weights included;
// no FMA: the build passes -ffp-contract=off), so the bits are the same.
#pragma once
#include <cstdint>

namespace sneroadseg {
namespace normals {
namespace detail {

struct SnePlusRow {
  const float* zc;             // the row's cleaned depth, column 0 (padded band)
  std::int64_t stride;         // of the band: zc + dv * stride + du is neighbour (du, dv)
  int radius;
  bool central;                // central kernel: the gradient is computed here, else
  const float *gu, *gv, *ok;   // the row's inverse-depth gradient and its validity
  const float *cu, *rx;        // u - u0 and (u - u0) / fx per column
  float cv, ry, fx, fy;        // v - v0, (v - v0) / fy, focal lengths
  float* out;                  // n x 3 unit normals (the image row)
  std::int64_t n;              // pixels; every input array (and the band) readable to n + 15
};

// Defined only where the compiler can target the ISA (x86-64 GCC/Clang).
void sne_plus_row_avx2(const SnePlusRow& r);
void sne_plus_row_avx512(const SnePlusRow& r);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
