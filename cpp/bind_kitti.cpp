// Python bindings of the KITTI road kernels (kitti_bev.*, kitti_road_metrics.*).
// Every argument is validated here, before any data is touched; the kernels
// then run with the GIL released.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cmath>
#include <memory>
#include <string>
#include <tuple>

#include "bindings.hpp"
#include "kitti_bev.hpp"
#include "kitti_road_metrics.hpp"

namespace py = pybind11;

namespace sneroadseg {
namespace {

using namespace sneroadseg::kitti;

[[noreturn]] void fail(const std::string& msg) { throw py::value_error(msg); }

std::string shape_str(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

py::array as_array(const py::object& obj, const char* name) {
  if (obj.is_none()) fail(std::string(name) + " must be an array, got None");
  py::array a = py::array::ensure(obj);
  if (!a) fail(std::string(name) + " must be an array");
  return a;
}

// A mask of bool or uint8 (nonzero = true), C-contiguous, with the given shape.
py::array_t<uint8_t> as_mask(const py::object& obj, const char* name, const py::array& like) {
  py::array a = as_array(obj, name);
  const char kind = a.dtype().kind();
  if (!(kind == 'b' || (kind == 'u' && a.itemsize() == 1)))
    fail(std::string(name) + " must be bool or uint8, got " + std::string(py::str(a.dtype())));
  if (a.ndim() != like.ndim() || !std::equal(a.shape(), a.shape() + a.ndim(), like.shape()))
    fail(std::string(name) + " must have the confidence's shape " + shape_str(like) + ", got " +
         shape_str(a));
  // bool and uint8 share the layout; view as uint8 without copying.
  py::array c = py::array::ensure(a, py::array::c_style);
  return py::array_t<uint8_t>(py::buffer_info(const_cast<void*>(c.data()), 1,
                                              py::format_descriptor<uint8_t>::format(), 1,
                                              {c.size()}, {py::ssize_t(1)}),
                              c);
}

Eigen::Matrix3d as_tr33(const py::object& obj) {
  auto tr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(obj);
  if (!tr || tr.ndim() != 2 || tr.shape(0) != 3 || tr.shape(1) != 3)
    fail("tr33 must be a 3x3 float array");
  Eigen::Matrix3d t;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      t(i, j) = tr.at(i, j);
      if (!std::isfinite(t(i, j))) fail("tr33 must be finite");
    }
  return t;
}

py::array_t<int64_t> lookup_binding(const py::object& tr33_obj, const IntArg& width_arg,
                                    const IntArg& height_arg, const IntArg& threads) {
  const int64_t width = int_arg(width_arg, "width"), height = int_arg(height_arg, "height");
  const int num_threads = threads_arg(threads);
  const Eigen::Matrix3d t = as_tr33(tr33_obj);
  if (width < 1 || height < 1 || width > (1 << 20) || height > (1 << 20) ||
      width * height >= (int64_t{1} << 31))
    fail("width and height must be in [1, 2^20] with fewer than 2^31 pixels, got " +
         std::to_string(width) + " x " + std::to_string(height));
  py::array_t<int64_t> res({kBevHeight, kBevWidth});
  int64_t* out = res.mutable_data();
  {
    py::gil_scoped_release release;
    bev_lookup(t, width, height, out, num_threads);
  }
  return res;
}

template <class T>
py::array gather_typed(const py::array& img, const py::array_t<int64_t>& lookup, int num_threads) {
  auto src = py::array_t<T, py::array::c_style>::ensure(img);
  const int64_t h = img.shape(0), w = img.shape(1);
  const int64_t ch = img.ndim() == 3 ? img.shape(2) : 1;
  std::vector<py::ssize_t> shape = {kBevHeight, kBevWidth};
  if (img.ndim() == 3) shape.push_back(ch);
  py::array_t<T> out(shape);
  const int64_t* lk = lookup.data();
  const T* s = src.data();
  T* d = out.mutable_data();
  int64_t bad;
  {
    py::gil_scoped_release release;
    bad = bev_check_lookup(lk, kBevHeight * kBevWidth, h * w);
    if (bad < 0) bev_gather<T>(s, ch, lk, kBevHeight * kBevWidth, d, num_threads);
  }
  if (bad >= 0)
    fail("lookup entry " + std::to_string(bad) + " = " + std::to_string(lk[bad]) +
         " is outside an image of " + std::to_string(w) + " x " + std::to_string(h) +
         " pixels (lookup made for another image size?)");
  return out;
}

py::array gather_binding(const py::object& image_obj, const py::object& lookup_obj,
                         const IntArg& threads) {
  const int num_threads = threads_arg(threads);
  py::array img = as_array(image_obj, "image");
  auto lookup = py::array_t<int64_t, py::array::c_style>::ensure(lookup_obj);
  if (!lookup || py::array(lookup_obj).dtype().kind() != 'i')
    fail("lookup must be an int64 array from bev_lookup");
  if (lookup.ndim() != 2 || lookup.shape(0) != kBevHeight || lookup.shape(1) != kBevWidth)
    fail("lookup must have shape (800, 400), got " + shape_str(lookup));
  if (img.ndim() != 2 && img.ndim() != 3)
    fail("image must be H x W or H x W x C, got shape " + shape_str(img));
  if (img.shape(0) < 1 || img.shape(1) < 1 || (img.ndim() == 3 && img.shape(2) < 1))
    fail("image must not be empty, got shape " + shape_str(img));
  const auto dt = img.dtype();
  if (dt.is(py::dtype::of<uint8_t>())) return gather_typed<uint8_t>(img, lookup, num_threads);
  if (dt.is(py::dtype::of<float>())) return gather_typed<float>(img, lookup, num_threads);
  if (dt.kind() == 'b') {
    py::array as_u8 = img.attr("view")(py::dtype::of<uint8_t>());
    return gather_typed<uint8_t>(as_u8, lookup, num_threads).attr("view")(dt);
  }
  fail("image must be uint8, bool or float32, got " + std::string(py::str(dt)));
}

py::tuple decode_gt_binding(const py::object& rgb_obj, const IntArg& threads) {
  const int num_threads = threads_arg(threads);
  py::array a = as_array(rgb_obj, "rgb");
  if (!a.dtype().is(py::dtype::of<uint8_t>()))
    fail("rgb must be uint8, got " + std::string(py::str(a.dtype())));
  if (a.ndim() != 3 || a.shape(2) != 3) fail("rgb must be H x W x 3, got shape " + shape_str(a));
  auto c = py::array_t<uint8_t, py::array::c_style>::ensure(a);
  const int64_t h = a.shape(0), w = a.shape(1);
  py::array_t<bool> road({h, w}), valid({h, w});
  const uint8_t* src = c.data();
  auto* r = reinterpret_cast<uint8_t*>(road.mutable_data());
  auto* v = reinterpret_cast<uint8_t*>(valid.mutable_data());
  int64_t bad;
  {
    py::gil_scoped_release release;
    bad = decode_gt(src, h * w, r, v, num_threads);
  }
  return py::make_tuple(road, valid, bad);
}

// The 256-threshold counts of a histogram as NumPy arrays; `bad` is the
// first out-of-range confidence element (or -1) reported by the counting loop.
std::tuple<py::array_t<int64_t>, py::array_t<int64_t>, int64_t, int64_t> counts_result(
    const Histogram& hist, int64_t bad) {
  if (bad >= 0)
    fail("confidence must be finite and in [0, 1]; element " + std::to_string(bad) + " is not");
  const Counts c = counts_from_histogram(hist);
  py::array_t<int64_t> fn(kThresholds), fp(kThresholds);
  std::copy(c.fn.begin(), c.fn.end(), fn.mutable_data());
  std::copy(c.fp.begin(), c.fp.end(), fp.mutable_data());
  return {fn, fp, c.pos, c.neg};
}

py::tuple counts_binding(const py::object& conf_obj, const py::object& road_obj,
                         const py::object& valid_obj, const IntArg& threads) {
  const int num_threads = threads_arg(threads);
  py::array conf = as_array(conf_obj, "confidence");
  auto road = as_mask(road_obj, "road", conf);
  py::array_t<uint8_t> valid;
  const uint8_t* vp = nullptr;
  if (!valid_obj.is_none()) {
    valid = as_mask(valid_obj, "valid", conf);
    vp = valid.data();
  }
  const int64_t n = conf.size();
  const uint8_t* rp = road.data();
  Histogram hist;
  int64_t bad = -1;
  const auto dt = conf.dtype();
  if (dt.is(py::dtype::of<uint8_t>())) {
    auto c = py::array_t<uint8_t, py::array::c_style>::ensure(conf);
    const uint8_t* cp = c.data();
    py::gil_scoped_release release;
    histogram_u8(cp, rp, vp, n, hist, num_threads);
  } else if (dt.is(py::dtype::of<float>())) {
    auto c = py::array_t<float, py::array::c_style>::ensure(conf);
    const float* cp = c.data();
    py::gil_scoped_release release;
    bad = histogram_float<float>(cp, rp, vp, n, hist, num_threads);
  } else if (dt.is(py::dtype::of<double>())) {
    auto c = py::array_t<double, py::array::c_style>::ensure(conf);
    const double* cp = c.data();
    py::gil_scoped_release release;
    bad = histogram_float<double>(cp, rp, vp, n, hist, num_threads);
  } else {
    fail("confidence must be uint8, float32 or float64, got " + std::string(py::str(dt)));
  }
  const auto [fn, fp, pos, neg] = counts_result(hist, bad);
  return py::make_tuple(fn, fp, pos, neg);
}

// The fused counting paths: by pixel (no BEV), through a stored lookup, or
// projecting the grid on the fly from tr33.
struct GtSampling {
  const int64_t* lookup = nullptr;
  const BevProjector* proj = nullptr;
  bool per_cell = false;
};

template <class T>
int64_t gt_hist_typed(const py::array& conf, const uint8_t* rgb, int64_t npix,
                      const GtSampling& how, Histogram& hist, int64_t* bad_colour,
                      int num_threads) {
  auto c = py::array_t<T, py::array::c_style>::ensure(conf);
  const T* cp = c.data();
  py::gil_scoped_release release;
  if (how.proj)
    return histogram_gt_bev<T>(cp, rgb, npix, *how.proj, how.per_cell, hist, bad_colour,
                               num_threads);
  return histogram_gt<T>(cp, rgb, npix, how.lookup, kBevHeight * kBevWidth, how.per_cell, hist,
                         bad_colour, num_threads);
}

py::tuple gt_counts_binding(const py::object& conf_obj, const py::object& rgb_obj,
                            const py::object& lookup_obj, const py::object& tr33_obj,
                            const IntArg& threads) {
  const int num_threads = threads_arg(threads);
  py::array conf = as_array(conf_obj, "confidence");
  py::array rgb_in = as_array(rgb_obj, "gt_rgb");
  if (!rgb_in.dtype().is(py::dtype::of<uint8_t>()) || rgb_in.ndim() != 3 || rgb_in.shape(2) != 3)
    fail("gt_rgb must be an H x W x 3 uint8 image, got " + std::string(py::str(rgb_in.dtype())) +
         " of shape " + shape_str(rgb_in));
  auto rgb = py::array_t<uint8_t, py::array::c_style>::ensure(rgb_in);
  const int64_t h = rgb.shape(0), w = rgb.shape(1);
  if (conf.ndim() != 2) fail("confidence must be H x W, got shape " + shape_str(conf));
  if (!lookup_obj.is_none() && !tr33_obj.is_none()) fail("give lookup or tr33, not both");
  if (h * w >= (int64_t{1} << 31)) fail("ground truth of 2^31 pixels or more");
  const bool bev = !lookup_obj.is_none() || !tr33_obj.is_none();
  const bool same = conf.shape(0) == h && conf.shape(1) == w;
  GtSampling how;
  how.per_cell = bev && !same && conf.shape(0) == kBevHeight && conf.shape(1) == kBevWidth;
  if (!same && !how.per_cell)
    fail("confidence is " + std::to_string(conf.shape(1)) + " x " + std::to_string(conf.shape(0)) +
         ", ground truth is " + std::to_string(w) + " x " + std::to_string(h) +
         (bev ? " (or 400 x 800 in BEV)" : ""));
  py::array_t<int64_t, py::array::c_style> lookup;
  std::unique_ptr<BevProjector> proj;
  if (!lookup_obj.is_none()) {
    lookup = py::array_t<int64_t, py::array::c_style>::ensure(lookup_obj);
    if (!lookup || py::array(lookup_obj).dtype().kind() != 'i' || lookup.ndim() != 2 ||
        lookup.shape(0) != kBevHeight || lookup.shape(1) != kBevWidth)
      fail("lookup must be the (800, 400) int64 array of bev_lookup");
    how.lookup = lookup.data();
    int64_t bad;
    {
      py::gil_scoped_release release;
      bad = bev_check_lookup(how.lookup, kBevHeight * kBevWidth, h * w);
    }
    if (bad >= 0) fail("lookup does not fit a ground truth of " + std::to_string(w) + " x " +
                       std::to_string(h) + " (made for another image size?)");
  } else if (!tr33_obj.is_none()) {
    if (w > (1 << 20) || h > (1 << 20) || w * h >= (int64_t{1} << 31))
      fail("ground truth larger than 2^20 pixels a side or 2^31 pixels in all");
    proj = std::make_unique<BevProjector>(as_tr33(tr33_obj), w, h);
    how.proj = proj.get();
  }
  Histogram hist;
  int64_t bad_colour = -1, bad = -1;
  const auto dt = conf.dtype();
  const uint8_t* rp = rgb.data();
  if (dt.is(py::dtype::of<uint8_t>()))
    bad = gt_hist_typed<uint8_t>(conf, rp, h * w, how, hist, &bad_colour, num_threads);
  else if (dt.is(py::dtype::of<float>()))
    bad = gt_hist_typed<float>(conf, rp, h * w, how, hist, &bad_colour, num_threads);
  else if (dt.is(py::dtype::of<double>()))
    bad = gt_hist_typed<double>(conf, rp, h * w, how, hist, &bad_colour, num_threads);
  else
    fail("confidence must be uint8, float32 or float64, got " + std::string(py::str(dt)));
  const auto [fn, fp, pos, neg] = counts_result(hist, bad);
  return py::make_tuple(fn, fp, pos, neg, bad_colour);
}

py::tuple reduce_binding(const py::object& fn_obj, const py::object& fp_obj,
                         const py::object& pos_obj, const py::object& neg_obj) {
  using I64 = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;
  auto fn = I64::ensure(fn_obj), fp = I64::ensure(fp_obj);
  auto pos = I64::ensure(pos_obj), neg = I64::ensure(neg_obj);
  if (!fn || !fp || !pos || !neg) fail("fn, fp, pos, neg must be integer arrays");
  if (fn.ndim() != 2 || fn.shape(1) != kThresholds)
    fail("fn must be F x 256, got shape " + shape_str(fn));
  const int64_t f = fn.shape(0);
  if (fp.ndim() != 2 || fp.shape(0) != f || fp.shape(1) != kThresholds)
    fail("fp must be F x 256 like fn, got shape " + shape_str(fp));
  if (pos.ndim() != 1 || pos.shape(0) != f) fail("pos must have shape (F,), got " + shape_str(pos));
  if (neg.ndim() != 1 || neg.shape(0) != f) fail("neg must have shape (F,), got " + shape_str(neg));
  py::array_t<int64_t> sfn(kThresholds), sfp(kThresholds);
  int64_t spos = 0, sneg = 0;
  const int64_t *a = fn.data(), *b = fp.data(), *p = pos.data(), *q = neg.data();
  int64_t* oa = sfn.mutable_data();
  int64_t* ob = sfp.mutable_data();
  const char* bad = nullptr;  // the first argument with a negative count or a sum past 2^63 - 1
  {
    py::gil_scoped_release release;
    auto add = [&bad](int64_t& sum, int64_t x, const char* name) {
      if (bad) return;
      if (x < 0 || __builtin_add_overflow(sum, x, &sum)) bad = name;
    };
    for (int k = 0; k < kThresholds; ++k) oa[k] = ob[k] = 0;
    for (int64_t i = 0; i < f && !bad; ++i) {
      for (int k = 0; k < kThresholds; ++k) {
        add(oa[k], a[i * kThresholds + k], "fn");
        add(ob[k], b[i * kThresholds + k], "fp");
      }
      add(spos, p[i], "pos");
      add(sneg, q[i], "neg");
    }
  }
  if (bad)
    fail(std::string(bad) + " must hold counts >= 0 whose sum over frames fits in 64 bits");
  return py::make_tuple(sfn, sfp, spos, sneg);
}

py::dict metrics_binding(const py::object& fn_obj, const py::object& fp_obj, const IntArg& pos_arg,
                         const IntArg& neg_arg) {
  const int64_t pos = int_arg(pos_arg, "pos"), neg = int_arg(neg_arg, "neg");
  using I64 = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;
  auto fn = I64::ensure(fn_obj), fp = I64::ensure(fp_obj);
  if (!fn || fn.ndim() != 1 || fn.shape(0) != kThresholds) fail("fn must have shape (256,)");
  if (!fp || fp.ndim() != 1 || fp.shape(0) != kThresholds) fail("fp must have shape (256,)");
  if (pos <= 0) fail("no road pixels in the valid area (pos = 0): recall and MaxF are undefined");
  if (neg < 0) fail("neg must be >= 0");
  const int64_t *a = fn.data(), *b = fp.data();
  for (int k = 0; k < kThresholds; ++k) {
    if (a[k] < 0 || a[k] > pos) fail("fn[" + std::to_string(k) + "] outside [0, pos]");
    if (b[k] < 0 || b[k] > neg) fail("fp[" + std::to_string(k) + "] outside [0, neg]");
    if (k > 0 && (a[k] < a[k - 1] || b[k] > b[k - 1]))
      fail("counts must be monotone: fn non-decreasing and fp non-increasing in k");
  }
  Metrics m;
  {
    py::gil_scoped_release release;
    m = compute_metrics(a, b, pos, neg);
  }
  auto vec = [](const std::vector<double>& v) {
    py::array_t<double> out(static_cast<py::ssize_t>(v.size()));
    std::copy(v.begin(), v.end(), out.mutable_data());
    return out;
  };
  py::dict d;
  d["maxf"] = m.maxf;
  d["ap"] = m.ap;
  d["precision"] = m.precision;
  d["recall"] = m.recall;
  d["fpr"] = m.fpr;
  d["fnr"] = m.fnr;
  d["accuracy"] = m.accuracy;
  d["threshold_index"] = m.threshold_index;
  d["precision_curve"] = vec(m.precision_curve);
  d["recall_curve"] = vec(m.recall_curve);
  d["f_curve"] = vec(m.f_curve);
  return d;
}

}  // namespace

void bind_kitti(py::module_& m) {
  m.def("kitti_bev_lookup", &lookup_binding, py::arg("tr33"), py::arg("width"), py::arg("height"),
        py::arg("num_threads") = 0,
        "800 x 400 int64: flat source pixel (row * width + col) of each BEV cell, -1 if none.");
  m.def("kitti_bev_gather", &gather_binding, py::arg("image"), py::arg("lookup"),
        py::arg("num_threads") = 0,
        "Copy image pixels (uint8/bool/float32, H x W or H x W x C) through a BEV lookup.");
  m.def("kitti_decode_gt", &decode_gt_binding, py::arg("rgb"), py::arg("num_threads") = 0,
        "(road, valid, first_bad): B > 0, R > 0, flat index of the first non-KITTI colour or -1.");
  m.def("kitti_frame_counts", &counts_binding, py::arg("confidence"), py::arg("road"),
        py::arg("valid") = py::none(), py::arg("num_threads") = 0,
        "(fn[256], fp[256], pos, neg) over valid pixels, thresholds k/255.");
  m.def("kitti_gt_counts", &gt_counts_binding, py::arg("confidence"), py::arg("gt_rgb"),
        py::arg("lookup") = py::none(), py::arg("tr33") = py::none(), py::arg("num_threads") = 0,
        "(fn, fp, pos, neg, first_bad_colour) straight from a KITTI ground-truth RGB image; "
        "with a BEV lookup (or tr33, projected on the fly) the samples are the BEV cells "
        "(confidence per source pixel, or per cell when it is 800 x 400).");
  m.def("kitti_reduce_counts", &reduce_binding, py::arg("fn"), py::arg("fp"), py::arg("pos"),
        py::arg("neg"), "Sum F x 256 per-frame counts over frames.");
  m.def("kitti_metrics", &metrics_binding, py::arg("fn"), py::arg("fp"), py::arg("pos"),
        py::arg("neg"), "MaxF, AP, PRE, REC, FPR, FNR, accuracy and curves from pooled counts.");
}

}  // namespace sneroadseg
