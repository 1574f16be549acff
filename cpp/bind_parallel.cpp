#include <omp.h>

#include "bindings.hpp"

namespace sneroadseg {
void bind_parallel(pybind11::module_& m) {
  m.def("max_threads", &omp_get_max_threads,
        "Threads a kernel uses when called with num_threads=0 (OpenMP's default).");
}
}  // namespace sneroadseg
