#include "bindings.hpp"

namespace sneroadseg {
void bind_kitti(pybind11::module_& m) {
  (void)m;  // TODO(owner of this area): bind the kitti kernels here.
}
}  // namespace sneroadseg
