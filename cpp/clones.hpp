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
// CPU once with cpu_has_avx2(); SNEROADSEG_NO_CLONES leaves them out too, and
// the environment variable SNEROADSEG_NO_AVX2=1 turns them off at run time
// (the tests compare both).
#if defined(__GNUC__) && defined(__x86_64__) && !defined(SNEROADSEG_NO_CLONES)
#include <cstdlib>
#include <cstring>
#define SNEROADSEG_AVX2_PATHS 1
namespace sneroadseg {
inline bool cpu_has_avx2() {
  static const bool has = [] {
    const char* off = std::getenv("SNEROADSEG_NO_AVX2");
    if (off && *off && std::strcmp(off, "0") != 0) return false;
    return static_cast<bool>(__builtin_cpu_supports("avx2"));
  }();
  return has;
}

// The AVX-512F paths: where the CPU has it and cpu_has_avx2() holds (so
// SNEROADSEG_NO_AVX2=1 turns them off as well); SNEROADSEG_NO_AVX512=1 turns
// off just these (the tests compare all three paths where they can).
inline bool cpu_has_avx512() {
  static const bool has = [] {
    const char* off = std::getenv("SNEROADSEG_NO_AVX512");
    if (off && *off && std::strcmp(off, "0") != 0) return false;
    return cpu_has_avx2() && static_cast<bool>(__builtin_cpu_supports("avx512f"));
  }();
  return has;
}
}  // namespace sneroadseg
#endif
