// Bindings of the depth kernels (cpp/densify.hpp): validation, conversion to
// C-contiguous float64, GIL release. Errors name the argument.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cmath>
#include <string>

#include "bindings.hpp"
#include "densify.hpp"

namespace py = pybind11;

namespace sneroadseg {
namespace {

using Points = py::array_t<double, py::array::c_style | py::array::forcecast>;

// A 1-D real array (bool, complex and object arrays are refused) as float64.
Points as_points(const py::handle& obj, const char* name) {
  py::array a = py::array::ensure(obj);
  if (!a) throw py::value_error(std::string(name) + ": expected a numeric array");
  const char kind = a.dtype().kind();
  if (kind != 'f' && kind != 'i' && kind != 'u')
    throw py::value_error(std::string(name) + ": expected a real-valued (int or float) array, got dtype kind '" +
                          std::string(1, kind) + "'");
  if (a.ndim() != 1)
    throw py::value_error(std::string(name) + ": expected a 1-D array, got " + std::to_string(a.ndim()) + " dimensions");
  return Points::ensure(a);
}

py::tuple densify_points(const py::object& u_obj, const py::object& v_obj, const py::object& z_obj,
                         const IntArg& width_arg, const IntArg& height_arg, const std::string& method,
                         const FloatArg& max_edge_arg, const IntArg& top_window_arg, const IntArg& margin_arg,
                         const IntArg& threads) {
  const double max_edge = float_arg(max_edge_arg, "max_edge");
  const std::int64_t height = int_arg(height_arg, "height"), width = int_arg(width_arg, "width");
  const std::int64_t top_window = int_arg(top_window_arg, "top_window");
  const std::int64_t margin = int_arg(margin_arg, "margin");
  const std::int64_t num_threads = int_arg(threads, "num_threads");
  Points u = as_points(u_obj, "u"), v = as_points(v_obj, "v"), z = as_points(z_obj, "z");
  if (u.shape(0) != v.shape(0) || u.shape(0) != z.shape(0))
    throw py::value_error("u, v, z: lengths differ (" + std::to_string(u.shape(0)) + ", " +
                          std::to_string(v.shape(0)) + ", " + std::to_string(z.shape(0)) + ")");
  if (u.shape(0) > 2147483647L) throw py::value_error("u, v, z: more than 2^31 - 1 points");
  if (height < 1 || height > 32768) throw py::value_error("height: must be in [1, 32768], got " + std::to_string(height));
  if (width < 1 || width > 32768) throw py::value_error("width: must be in [1, 32768], got " + std::to_string(width));
  if (height * width > (1L << 27)) throw py::value_error("height * width: more than 2^27 pixels");
  depth::DensifyOptions opt;
  if (method == "linear") opt.method = depth::DensifyMethod::Linear;
  else if (method == "nearest") opt.method = depth::DensifyMethod::Nearest;
  else throw py::value_error("method: expected 'linear' or 'nearest', got '" + method + "'");
  if (std::isnan(max_edge) || max_edge <= 0)
    throw py::value_error("max_edge: must be > 0 pixels (inf keeps every triangle)");
  if (top_window < -1 || top_window > (1 << 20))
    throw py::value_error("top_window: must be in [0, 2^20] columns, or -1 for no top clip, got " +
                          std::to_string(top_window));
  if (margin < 0 || margin > 1024) throw py::value_error("margin: must be in [0, 1024] pixels");
  if (height + 2 * margin > 32768 || width + 2 * margin > 32768)
    throw py::value_error("margin: the image plus its margin must stay within 32768 pixels");
  if (num_threads < 0 || num_threads > kMaxThreadsArg)
    throw py::value_error("num_threads: must be between 0 (default) and " + std::to_string(kMaxThreadsArg) +
                          ", got " + std::to_string(num_threads));
  opt.max_edge = std::isinf(max_edge) ? 0.0 : max_edge;
  opt.top_window = static_cast<int>(top_window);
  opt.margin = static_cast<int>(margin);
  opt.num_threads = static_cast<int>(num_threads);

  py::array_t<float> out({static_cast<py::ssize_t>(height), static_cast<py::ssize_t>(width)});
  depth::DensifyStats st;
  {
    const double* pu = u.data();
    const double* pv = v.data();
    const double* pz = z.data();
    float* po = out.mutable_data();
    const std::size_t n = static_cast<std::size_t>(u.shape(0));
    py::gil_scoped_release release;
    st = depth::densify(pu, pv, pz, n, static_cast<int>(height), static_cast<int>(width), opt, po);
  }
  py::dict stats;
  stats["points_in"] = st.points_in;
  stats["points_invalid"] = st.points_invalid;
  stats["points_outside"] = st.points_outside;
  stats["points_unique"] = st.points_unique;
  stats["points_skipped"] = st.points_skipped;
  stats["triangles"] = st.triangles;
  stats["triangles_kept"] = st.triangles_kept;
  return py::make_tuple(out, stats);
}

}  // namespace

void bind_depth(py::module_& m) {
  // width and height by keyword only (a size is (W, H); positional numbers could be given either way round).
  m.def("densify_points", &densify_points, py::arg("u"), py::arg("v"), py::arg("z"), py::kw_only(), py::arg("width"),
        py::arg("height"), py::arg("method") = "linear", py::arg("max_edge") = INFINITY, py::arg("top_window") = -1,
        py::arg("margin") = 0, py::arg("num_threads") = 0,
        R"doc(Dense depth (height x width float32, 0 = invalid) from image points (u, v, z).

u, v: 0-based pixel coordinates (pixel centres at integers); z: depth in metres.
One point per pixel is kept (the smallest z); the rest are Delaunay-triangulated.
method 'linear' interpolates barycentrically (like scipy griddata linear), 'nearest'
takes the nearest point; both are 0 outside the convex hull, in triangles with an
edge longer than max_edge pixels, and (top_window >= 0) above the topmost point of
the columns within +-top_window. Points up to margin pixels outside the image are
triangulated too (they cover its border). Non-finite points and z outside (1e-6, 1e6) are
dropped and counted. Returns (depth, stats dict).)doc");
}

}  // namespace sneroadseg
