#include "bindings.hpp"

namespace sneroadseg {
void bind_depth(pybind11::module_& m) {
  (void)m;  // TODO(owner of this area): bind the depth kernels here.
}
}  // namespace sneroadseg
