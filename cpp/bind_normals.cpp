#include "bindings.hpp"

namespace sneroadseg {
void bind_normals(pybind11::module_& m) {
  (void)m;  // TODO(owner of this area): bind the normals kernels here.
}
}  // namespace sneroadseg
