#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "sneroadseg C++ kernels (Eigen, std::thread helpers). Use the Python API in sneroadseg.*";
  sneroadseg::bind_parallel(m);
  sneroadseg::bind_normals(m);
  sneroadseg::bind_kitti(m);
  sneroadseg::bind_depth(m);
}
