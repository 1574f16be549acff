// Python binding of the normal estimators: validation, conversion, GIL release.
// Every argument is checked before any data is touched; a bad one raises
// ValueError naming it.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cmath>
#include <sstream>
#include <string>

#include "bindings.hpp"
#include "normals.hpp"

namespace py = pybind11;

namespace sneroadseg {
namespace {

// Largest image side accepted: keeps every index computation far from overflow.
constexpr std::int64_t kMaxSide = 1 << 20;
constexpr std::int64_t kMaxPixels = std::int64_t(1) << 30;

[[noreturn]] void fail(const std::string& msg) { throw py::value_error(msg); }

// depth -> a float32 or float64 2-D array (made C-contiguous by the caller).
py::array check_depth(const py::object& obj) {
  if (!py::isinstance<py::array>(obj)) fail("depth must be a numpy array");
  py::array arr = py::reinterpret_borrow<py::array>(obj);
  if (arr.ndim() != 2) {
    fail("depth must be a 2-D array (H x W), got " + std::to_string(arr.ndim()) + " dimensions");
  }
  const py::dtype dt = arr.dtype();
  if (!dt.is(py::dtype::of<float>()) && !dt.is(py::dtype::of<double>())) {
    fail("depth must be float32 or float64, got " + std::string(py::str(dt)) +
         " (convert integer depth with an explicit scale first)");
  }
  const std::int64_t rows = arr.shape(0), cols = arr.shape(1);
  if (rows < 1 || cols < 1) fail("depth must not be empty, got shape (" + std::to_string(rows) +
                                 ", " + std::to_string(cols) + ")");
  if (rows > kMaxSide || cols > kMaxSide || rows * cols > kMaxPixels) {
    fail("depth is too large (" + std::to_string(rows) + " x " + std::to_string(cols) + ")");
  }
  return arr;
}

template <typename T>
py::array_t<float> run(const py::array& depth_any, const normals::Intrinsics& K,
                       normals::Method method, normals::Kernel kernel, int radius,
                       int num_threads) {
  auto depth = py::array_t<T, py::array::c_style | py::array::forcecast>::ensure(depth_any);
  if (!depth) throw py::error_already_set();
  const std::int64_t rows = depth.shape(0), cols = depth.shape(1);
  py::array_t<float> out({static_cast<py::ssize_t>(rows), static_cast<py::ssize_t>(cols),
                          static_cast<py::ssize_t>(3)});
  const T* src = depth.data();
  float* dst = out.mutable_data();
  {
    py::gil_scoped_release release;
    normals::estimate(src, rows, cols, K, method, kernel, radius, num_threads, dst);
  }
  return out;
}

// K -> intrinsics, from (fx, fy, u0, v0) or a 3x3 camera matrix without skew.
normals::Intrinsics check_K(const py::object& obj) {
  auto arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(obj);
  if (!arr) fail("K must be a 3x3 camera matrix or (fx, fy, u0, v0) numbers");
  normals::Intrinsics K{};
  const double* k = arr.data();
  if (arr.ndim() == 1 && arr.shape(0) == 4) {
    K = {k[0], k[1], k[2], k[3]};
  } else if (arr.ndim() == 2 && arr.shape(0) == 3 && arr.shape(1) == 3) {
    for (int i = 0; i < 9; ++i) {
      if (!std::isfinite(k[i])) fail("K must be finite");
    }
    if (k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0) {
      fail("K must be [[fx, 0, u0], [0, fy, v0], [0, 0, 1]] (no skew)");
    }
    K = {k[0], k[4], k[2], k[5]};
  } else {
    std::ostringstream s;
    s << "K must have shape (3, 3) or (4,), got (";
    for (py::ssize_t i = 0; i < arr.ndim(); ++i) s << (i ? ", " : "") << arr.shape(i);
    s << ")";
    fail(s.str());
  }
  if (!(std::isfinite(K.fx) && K.fx > 0.0)) fail("K: fx must be finite and > 0");
  if (!(std::isfinite(K.fy) && K.fy > 0.0)) fail("K: fy must be finite and > 0");
  if (!std::isfinite(K.u0) || !std::isfinite(K.v0)) fail("K: u0 and v0 must be finite");
  return K;
}

py::array_t<float> estimate_normals(const py::object& depth_obj, const py::object& K_obj,
                                    const std::string& method_name, const std::string& kernel_name,
                                    const IntArg& radius_arg, const IntArg& threads) {
  const std::int64_t radius = int_arg(radius_arg, "radius");
  const std::int64_t num_threads = int_arg(threads, "num_threads");
  normals::Method method;
  normals::Kernel kernel;
  if (!normals::parse_method(method_name, &method)) {
    fail("method must be one of " + normals::method_names() + "; got '" + method_name + "'");
  }
  if (!normals::parse_kernel(kernel_name, &kernel)) {
    fail("kernel must be one of " + normals::kernel_names() + "; got '" + kernel_name + "'");
  }
  if (radius < 1 || radius > normals::kMaxRadius) {
    fail("radius must be between 1 and " + std::to_string(normals::kMaxRadius) + ", got " +
         std::to_string(radius));
  }
  if (num_threads < 0 || num_threads > 1024) {
    fail("num_threads must be between 0 (default) and 1024, got " + std::to_string(num_threads));
  }
  const normals::Intrinsics K = check_K(K_obj);
  py::array depth = check_depth(depth_obj);
  if (depth.dtype().is(py::dtype::of<double>())) {
    return run<double>(depth, K, method, kernel, int(radius), int(num_threads));
  }
  return run<float>(depth, K, method, kernel, int(radius), int(num_threads));
}

}  // namespace

void bind_normals(py::module_& m) {
  m.def("estimate_normals", &estimate_normals, py::arg("depth"), py::arg("K"),
        py::arg("method") = "sne_plus", py::arg("kernel") = "central", py::arg("radius") = 1,
        py::arg("num_threads") = 0,
        "Surface normals (H x W x 3 float32, (0,0,0) where invalid) of a float32/float64 depth "
        "map in metres (computed in the input's precision). K: 3x3 or (fx, fy, u0, v0). Releases the GIL. See sneroadseg.normals.");
}

}  // namespace sneroadseg
