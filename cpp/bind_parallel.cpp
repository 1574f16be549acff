#include "bindings.hpp"
#include "workers.hpp"

namespace sneroadseg {
void bind_parallel(pybind11::module_& m) {
  m.def("max_threads", &default_threads,
        "Threads a kernel uses when called with num_threads=0: SNEROADSEG_NUM_THREADS or "
        "OMP_NUM_THREADS if set, else the CPUs this process may run on (at most 8); 1 in a "
        "process forked after the module was loaded.");
}
}  // namespace sneroadseg
