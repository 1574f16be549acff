// Declarations of the per-area binding functions. Each lives in its own
// bind_<area>.cpp; module.cpp calls them in order. The math they expose lives
// in plain C++ files that do not include pybind11.
//
// Integer arguments are taken as IntArg (the Python object as given) and
// converted by int_arg / threads_arg, so an integer that does not fit the C++
// type (2**63, 2**40 threads) or a value that is not an integer gives a
// ValueError naming the argument, never pybind11's TypeError (which lists
// every argument, whole arrays included).
#pragma once
#include <pybind11/pybind11.h>

#include <cstdint>
#include <string>

namespace sneroadseg {
void bind_parallel(pybind11::module_& m);
void bind_normals(pybind11::module_& m);
void bind_kitti(pybind11::module_& m);
void bind_depth(pybind11::module_& m);

// An integer argument exactly as Python passed it; see int_arg. Hidden like
// pybind11's own types (it holds one), so the compiler does not warn.
#if defined(__GNUC__)
#define SNEROADSEG_HIDDEN __attribute__((visibility("hidden")))
#else
#define SNEROADSEG_HIDDEN
#endif
struct SNEROADSEG_HIDDEN IntArg {
  pybind11::object obj;
};

// A real-number argument exactly as Python passed it; see float_arg.
struct SNEROADSEG_HIDDEN FloatArg {
  pybind11::object obj;
};

// Most threads any kernel accepts (sneroadseg._checks.MAX_THREADS).
constexpr std::int64_t kMaxThreadsArg = 1024;

namespace detail {
inline std::string short_repr(const pybind11::handle& h) {
  std::string s = pybind11::repr(h).cast<std::string>();
  return s.size() > 60 ? s.substr(0, 57) + "..." : s;
}
}  // namespace detail

// The value of an integer argument (a Python int or anything with __index__,
// not a bool or a float) as int64; ValueError "NAME must be an integer ..."
// otherwise. Range checks of the binding follow on the int64.
inline std::int64_t int_arg(const IntArg& arg, const char* name) {
  namespace py = pybind11;
  PyObject* o = arg.obj.ptr();
  if (o == nullptr || PyBool_Check(o) || PyFloat_Check(o) || !PyIndex_Check(o))
    throw py::value_error(std::string(name) + " must be an integer, got " +
                          (o ? detail::short_repr(arg.obj) : std::string("nothing")));
  py::object idx = py::reinterpret_steal<py::object>(PyNumber_Index(o));
  if (!idx) throw py::error_already_set();
  int overflow = 0;
  const long long v = PyLong_AsLongLongAndOverflow(idx.ptr(), &overflow);
  if (v == -1 && PyErr_Occurred()) throw py::error_already_set();
  if (overflow != 0)
    throw py::value_error(std::string(name) + (overflow > 0 ? " must be at most 2^63 - 1" : " must be at least -2^63") +
                          ", got " + detail::short_repr(idx));
  return static_cast<std::int64_t>(v);
}

// The value of a real-number argument (an int or a float, not a bool) as a
// double; ValueError naming it otherwise, or when an int is too large for one.
inline double float_arg(const FloatArg& arg, const char* name) {
  namespace py = pybind11;
  PyObject* o = arg.obj.ptr();
  if (o == nullptr || PyBool_Check(o) || !(PyFloat_Check(o) || PyLong_Check(o) || PyIndex_Check(o) ||
                                           PyObject_HasAttrString(o, "__float__")))
    throw py::value_error(std::string(name) + " must be a number, got " +
                          (o ? detail::short_repr(arg.obj) : std::string("nothing")));
  const double v = PyFloat_AsDouble(o);
  if (v == -1.0 && PyErr_Occurred()) {
    PyErr_Clear();
    throw py::value_error(std::string(name) + " is too large for a float, got " + detail::short_repr(arg.obj));
  }
  return v;
}

// A thread count: 0 (the default) to kMaxThreadsArg, else ValueError naming it.
inline int threads_arg(const IntArg& arg, const char* name = "num_threads") {
  const std::int64_t n = int_arg(arg, name);
  if (n < 0 || n > kMaxThreadsArg)
    throw pybind11::value_error(std::string(name) + " must be between 0 (default) and " +
                                std::to_string(kMaxThreadsArg) + ", got " + std::to_string(n));
  return static_cast<int>(n);
}
}  // namespace sneroadseg

namespace pybind11 {
namespace detail {
// IntArg and FloatArg accept any object (named "int" and "float" in
// signatures); int_arg and float_arg judge it.
template <class Arg>
struct any_object_caster {
  bool load(handle src, bool) {
    if (!src) return false;
    value.obj = reinterpret_borrow<object>(src);
    return true;
  }
  static handle cast(const Arg& v, return_value_policy, handle) { return v.obj.inc_ref(); }
  Arg value;
  operator Arg*() { return &value; }
  operator Arg&() { return value; }
  template <typename T>
  using cast_op_type = movable_cast_op_type<T>;
};
template <>
struct type_caster<sneroadseg::IntArg> : any_object_caster<sneroadseg::IntArg> {
  static constexpr auto name = const_name("int");
};
template <>
struct type_caster<sneroadseg::FloatArg> : any_object_caster<sneroadseg::FloatArg> {
  static constexpr auto name = const_name("float");
};
}  // namespace detail
}  // namespace pybind11
