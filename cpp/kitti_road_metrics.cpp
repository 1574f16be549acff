#include "kitti_road_metrics.hpp"

#include <cmath>
#include <limits>

#include "parallel.hpp"

namespace sneroadseg::kitti {

int64_t decode_gt(const uint8_t* rgb, int64_t npix, uint8_t* road, uint8_t* valid,
                  int num_threads) {
  int64_t first_bad = std::numeric_limits<int64_t>::max();
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static) \
    reduction(min : first_bad)
  for (int64_t i = 0; i < npix; ++i) {
    const uint8_t r = rgb[3 * i], g = rgb[3 * i + 1], b = rgb[3 * i + 2];
    road[i] = b > 0;
    valid[i] = r > 0;
    const bool known = g == 0 && (r == 0 || r == 255) && (b == 0 || b == 255);
    if (!known && i < first_bad) first_bad = i;
  }
  return first_bad == std::numeric_limits<int64_t>::max() ? -1 : first_bad;
}

int confidence_bin(double p) {
  // p * 255 is within one ulp of the exact product, so floor() is off by at
  // most one; the two checks against k / 255 make the bin exact.
  int k = static_cast<int>(std::floor(p * 255.0));
  if (k < 0) k = 0;
  if (k > kThresholds - 1) k = kThresholds - 1;
  if (k < kThresholds - 1 && p >= (k + 1) / 255.0) ++k;
  if (k > 0 && p < k / 255.0) --k;
  return k;
}

namespace {
// Each thread fills its own histogram; integer sums make the merge order irrelevant.
template <class BinOf>
int64_t histogram_impl(BinOf bin_of, const uint8_t* road, const uint8_t* valid, int64_t n,
                       Histogram& hist, int num_threads) {
  hist = Histogram{};
  int64_t first_bad = std::numeric_limits<int64_t>::max();
#pragma omp parallel num_threads(resolve_threads(num_threads))
  {
    Histogram local;
    int64_t bad = std::numeric_limits<int64_t>::max();
#pragma omp for schedule(static) nowait
    for (int64_t i = 0; i < n; ++i) {
      const int k = bin_of(i);
      if (k < 0) {
        if (i < bad) bad = i;
        continue;
      }
      if (valid && !valid[i]) continue;
      if (road[i])
        ++local.road[k];
      else
        ++local.other[k];
    }
#pragma omp critical(sneroadseg_kitti_hist)
    {
      for (int k = 0; k < kThresholds; ++k) {
        hist.road[k] += local.road[k];
        hist.other[k] += local.other[k];
      }
      if (bad < first_bad) first_bad = bad;
    }
  }
  return first_bad == std::numeric_limits<int64_t>::max() ? -1 : first_bad;
}
}  // namespace

int64_t histogram_u8(const uint8_t* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                     Histogram& hist, int num_threads) {
  return histogram_impl([conf](int64_t i) { return static_cast<int>(conf[i]); }, road, valid, n,
                        hist, num_threads);
}

template <class T>
int64_t histogram_float(const T* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                        Histogram& hist, int num_threads) {
  return histogram_impl(
      [conf](int64_t i) {
        const double p = static_cast<double>(conf[i]);
        // NaN fails both comparisons, so it is rejected too.
        if (!(p >= 0.0 && p <= 1.0)) return -1;
        return confidence_bin(p);
      },
      road, valid, n, hist, num_threads);
}

template int64_t histogram_float<float>(const float*, const uint8_t*, const uint8_t*, int64_t,
                                        Histogram&, int);
template int64_t histogram_float<double>(const double*, const uint8_t*, const uint8_t*, int64_t,
                                         Histogram&, int);

Counts counts_from_histogram(const Histogram& hist) {
  Counts c;
  int64_t below = 0;  // road pixels in bins < k
  for (int k = 0; k < kThresholds; ++k) {
    c.fn[k] = below;
    below += hist.road[k];
  }
  c.pos = below;
  int64_t above = 0;  // non-road pixels in bins >= k
  for (int k = kThresholds - 1; k >= 0; --k) {
    above += hist.other[k];
    c.fp[k] = above;
  }
  c.neg = above;
  return c;
}

Metrics compute_metrics(const int64_t* fn, const int64_t* fp, int64_t pos, int64_t neg) {
  Metrics m{};
  // Same formulas and association as the benchmark (and the NumPy reference).
  for (int k = 0; k < kThresholds; ++k) {
    const double tp = static_cast<double>(pos - fn[k]);
    const double r = tp / static_cast<double>(pos);
    const double p = tp / (tp + static_cast<double>(fp[k]) + 1e-10);
    if (r == 0 && p == 0) continue;  // recall only falls with k: these form a suffix
    m.recall_curve.push_back(r);
    m.precision_curve.push_back(p);
    m.f_curve.push_back(2.0 * (p * r) / (p + r + 1e-10));
  }
  const size_t npts = m.f_curve.size();
  double ap = 0.0;
  for (int j = 0; j <= 10; ++j) {
    const double level = j * 0.1;
    double best = -std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < npts; ++i)
      if (m.recall_curve[i] >= level && m.precision_curve[i] > best) best = m.precision_curve[i];
    ap += best;
  }
  m.ap = ap / 11;
  size_t kbest = 0;
  for (size_t i = 1; i < npts; ++i)
    if (m.f_curve[i] > m.f_curve[kbest]) kbest = i;  // first index reaching the max
  m.threshold_index = static_cast<int>(kbest);
  m.maxf = m.f_curve[kbest];
  const double TP = static_cast<double>(pos - fn[kbest]);
  const double FP = static_cast<double>(fp[kbest]);
  const double FN = static_cast<double>(fn[kbest]);
  const double TN = static_cast<double>(neg - fp[kbest]);
  m.precision = TP / (TP + FP);
  m.recall = TP / (TP + FN);
  m.fpr = neg > 0 ? FP / (FP + TN) : std::numeric_limits<double>::quiet_NaN();
  m.fnr = FN / (TP + FN);
  m.accuracy = (TP + TN) / static_cast<double>(pos + neg);
  return m;
}

}  // namespace sneroadseg::kitti
