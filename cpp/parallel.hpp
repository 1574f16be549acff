// Thread-count handling shared by every kernel. Each kernel takes an explicit
// `num_threads` (0 = OpenMP's default) and passes it to its parallel region,
// so concurrent calls from several Python threads never fight over a global
// setting.
#pragma once
#include <omp.h>

namespace sneroadseg {
inline int resolve_threads(int num_threads) {
  return num_threads > 0 ? num_threads : omp_get_max_threads();
}
}  // namespace sneroadseg
