// Declarations of the per-area binding functions. Each lives in its own
// bind_<area>.cpp; module.cpp calls them in order. The math they expose lives
// in plain C++ files that do not include pybind11.
#pragma once
#include <pybind11/pybind11.h>

namespace sneroadseg {
void bind_parallel(pybind11::module_& m);
void bind_normals(pybind11::module_& m);
void bind_kitti(pybind11::module_& m);
void bind_depth(pybind11::module_& m);
}  // namespace sneroadseg
