// SNEROADSEG_CLONES marks a hot loop that GCC also compiles for AVX2, picked
// at load time when the CPU has it; the default build stays plain x86-64.
// AVX2 brings no FMA (and the build uses -ffp-contract=off), so both copies
// give the same bits. Define SNEROADSEG_NO_CLONES to build the plain copy only
// (used to check that claim).
#pragma once

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && !defined(SNEROADSEG_NO_CLONES)
#define SNEROADSEG_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SNEROADSEG_CLONES
#endif

// Hand-written AVX2 paths (intrinsics in a target("avx2") function) check the
// CPU once with cpu_has_avx2(); SNEROADSEG_NO_CLONES leaves them out too.
#if defined(__GNUC__) && defined(__x86_64__) && !defined(SNEROADSEG_NO_CLONES)
#define SNEROADSEG_AVX2_PATHS 1
namespace sneroadseg {
inline bool cpu_has_avx2() {
  static const bool has = __builtin_cpu_supports("avx2");
  return has;
}
}  // namespace sneroadseg
#endif
