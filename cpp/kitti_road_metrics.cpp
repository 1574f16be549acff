#include "kitti_road_metrics.hpp"

#include "clones.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>

#include "parallel.hpp"

namespace sneroadseg::kitti {

namespace {
// Magenta, red, black or blue: the only colours of a KITTI road ground truth.
inline bool kitti_colour(const uint8_t* px) {
  return px[1] == 0 && (px[0] == 0 || px[0] == 255) && (px[2] == 0 || px[2] == 255);
}
}  // namespace

int64_t decode_gt(const uint8_t* rgb, int64_t npix, uint8_t* road, uint8_t* valid,
                  int num_threads) {
  int64_t first_bad = std::numeric_limits<int64_t>::max();
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static) \
    reduction(min : first_bad)
  for (int64_t i = 0; i < npix; ++i) {
    road[i] = rgb[3 * i + 2] > 0;
    valid[i] = rgb[3 * i] > 0;
    if (!kitti_colour(rgb + 3 * i) && i < first_bad) first_bad = i;
  }
  return first_bad == std::numeric_limits<int64_t>::max() ? -1 : first_bad;
}

namespace {
// t_k = k / 255 in float64, exactly the benchmark's thresholds; a table keeps
// divisions out of the per-pixel loop.
struct ThresholdTable {
  double t[kThresholds + 1];
  ThresholdTable() {
    for (int k = 0; k < kThresholds; ++k) t[k] = k / 255.0;
    t[kThresholds] = 2.0;  // sentinel above any valid p
  }
};
const ThresholdTable kTable;
}  // namespace

int confidence_bin(double p) {
  // p * 255 is within one ulp of the exact product, so floor() is off by at
  // most one; the two checks against t_k make the bin exact.
  int k = static_cast<int>(p * 255.0);  // p >= 0: truncation is floor
  if (k > kThresholds - 1) k = kThresholds - 1;
  if (p >= kTable.t[k + 1]) ++k;
  if (p < kTable.t[k]) --k;
  return k;
}

namespace {

// Bin of element i of a confidence array, or -1 when it is not in [0, 1].
struct BinU8 {
  const uint8_t* c;
  int operator()(int64_t i) const { return c[i]; }
};
template <class T>
struct BinFloat {
  const T* c;
  int operator()(int64_t i) const {
    const double p = static_cast<double>(c[i]);
    if (!(p >= 0.0 && p <= 1.0)) return -1;  // NaN fails both comparisons, so it is rejected too
    return confidence_bin(p);
  }
};

constexpr int64_t kNone = std::numeric_limits<int64_t>::max();

// A thread's histogram, split in four interleaved copies: runs of equal
// confidence (0 and 255 dominate real maps) would otherwise chain every
// increment on the previous store to the same counter.
struct LocalHistogram {
  int64_t h[4][2 * kThresholds] = {};  // per copy: [other | road]
  // Branch-free: road samples go to the upper half, invalid ones add 0.
  void add(int64_t i, int k, int road, int valid) { h[i & 3][k + road * kThresholds] += valid; }
  void merge_into(Histogram& out) const {
    for (int c = 0; c < 4; ++c)
      for (int k = 0; k < kThresholds; ++k) {
        out.other[k] += h[c][k];
        out.road[k] += h[c][kThresholds + k];
      }
  }
};

// The shared loop: for sample i, sample_of(i) gives (bin, is_road, is_valid) or
// bin < 0 for a bad confidence. Each thread fills its own histogram; integer
// sums make the merge order irrelevant, so any thread count gives the same counts.
template <class Sample>
int64_t histogram_loop(Sample sample_of, int64_t n, Histogram& hist, int num_threads) {
  hist = Histogram{};
  int64_t first_bad = kNone;
#pragma omp parallel num_threads(resolve_threads(num_threads))
  {
    LocalHistogram local;
    int64_t bad = kNone;
#pragma omp for schedule(static) nowait
    for (int64_t i = 0; i < n; ++i) {
      int road = 0, valid = 0;
      const int k = sample_of(i, road, valid);
      if (k < 0) {
        if (i < bad) bad = i;
        continue;
      }
      local.add(i, k, road, valid);
    }
#pragma omp critical(sneroadseg_kitti_hist)
    {
      local.merge_into(hist);
      if (bad < first_bad) first_bad = bad;
    }
  }
  return first_bad == kNone ? -1 : first_bad;
}

template <class BinOf>
int64_t histogram_masks(BinOf bin_of, const uint8_t* road, const uint8_t* valid, int64_t n,
                        Histogram& hist, int num_threads) {
  return histogram_loop(
      [&](int64_t i, int& r, int& v) {
        r = road[i] != 0;
        v = valid ? valid[i] != 0 : 1;
        return bin_of(i);
      },
      n, hist, num_threads);
}

// Whether any pixel of blocks [b0, b1) (16 pixels each) is off-colour,
// checked byte-wise without branches (each byte must be 0 or 255, G must be
// 0) so that it vectorises; an AVX2 copy is chosen at load time on x86-64.
SNEROADSEG_CLONES
bool blocks_have_bad_colour(const uint8_t* rgb, int64_t b0, int64_t b1) {
  constexpr int kBytes = 48;
  uint8_t bad = 0;
  for (int64_t blk = b0; blk < b1; ++blk) {
    const uint8_t* p = rgb + kBytes * blk;
    for (int j = 0; j < kBytes; ++j) {
      const uint8_t x = p[j];
      const uint8_t g_mask = (j % 3) == 1 ? 0xFF : 0x00;
      // Bad: a non-zero G, or any byte other than 0 and 255 ((x + 1) mod 256 > 1).
      bad |= static_cast<uint8_t>((x & g_mask) | (static_cast<uint8_t>(x + 1) > 1));
    }
  }
  return bad != 0;
}

// First off-colour pixel of the image, or -1. Chunks of 64 blocks are scanned
// fast; only a chunk that fails is searched pixel by pixel.
int64_t first_bad_colour(const uint8_t* rgb, int64_t npix, int num_threads) {
  constexpr int64_t kBlock = 16, kChunk = 64;
  const int64_t nblocks = npix / kBlock;
  const int64_t nchunks = (nblocks + kChunk - 1) / kChunk;
  int64_t first = kNone;
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static) \
    reduction(min : first)
  for (int64_t ch = 0; ch < nchunks; ++ch) {
    const int64_t b0 = ch * kChunk, b1 = std::min(nblocks, b0 + kChunk);
    if (!blocks_have_bad_colour(rgb, b0, b1)) continue;
    for (int64_t i = b0 * kBlock; i < b1 * kBlock; ++i)
      if (!kitti_colour(rgb + 3 * i)) {
        if (i < first) first = i;
        break;
      }
  }
  if (first == kNone)
    for (int64_t i = nblocks * kBlock; i < npix; ++i)
      if (!kitti_colour(rgb + 3 * i)) {
        first = i;
        break;
      }
  return first == kNone ? -1 : first;
}

// First element of a floating confidence map outside [0, 1] (or NaN), -1 if none.
// The fused BEV paths only sample some pixels; this keeps a broken map from
// passing unnoticed.
template <class T>
int64_t first_bad_confidence(const T* conf, int64_t n, int num_threads) {
  if constexpr (std::is_same_v<T, uint8_t>) {
    (void)conf, (void)n, (void)num_threads;
    return -1;
  } else {
    int64_t first = kNone;
#pragma omp parallel for num_threads(resolve_threads(num_threads)) schedule(static) \
    reduction(min : first)
    for (int64_t i = 0; i < n; ++i) {
      const double p = static_cast<double>(conf[i]);
      if (!(p >= 0.0 && p <= 1.0) && i < first) first = i;
    }
    return first == kNone ? -1 : first;
  }
}

template <class BinOf>
int64_t histogram_gt_impl(BinOf bin_of, const uint8_t* rgb, int64_t npix, const int64_t* lookup,
                          int64_t ncells, bool conf_per_cell, Histogram& hist,
                          int64_t* bad_colour, int num_threads) {
  // valid = R > 0, road = B > 0, as the benchmark reads its ground truth.
  *bad_colour = first_bad_colour(rgb, npix, num_threads);
  if (!lookup) {
    return histogram_loop(
        [&](int64_t i, int& r, int& v) {
          const uint8_t* px = rgb + 3 * i;
          r = px[2] > 0;
          v = px[0] > 0;
          return bin_of(i);
        },
        npix, hist, num_threads);
  }
  return histogram_loop(
      [&](int64_t i, int& r, int& v) {
        const int64_t s = lookup[i];
        if (s < 0) return 0;  // no image pixel: r = v = 0, counts nothing
        const uint8_t* px = rgb + 3 * s;
        r = px[2] > 0;
        v = px[0] > 0;
        return bin_of(conf_per_cell ? i : s);
      },
      ncells, hist, num_threads);
}

template <class BinOf>
int64_t histogram_gt_bev_impl(BinOf bin_of, const uint8_t* rgb, int64_t npix,
                              const BevProjector& proj, bool conf_per_cell, Histogram& hist,
                              int64_t* bad_colour, int num_threads) {
  *bad_colour = first_bad_colour(rgb, npix, num_threads);
  hist = Histogram{};
  int64_t first_bad = kNone;
#pragma omp parallel num_threads(resolve_threads(num_threads))
  {
    LocalHistogram local;
    int64_t bad = kNone;
    int64_t src[kBevWidth];
#pragma omp for schedule(static) nowait
    for (int64_t r = 0; r < kBevHeight; ++r) {
      proj.row(r, src);
      for (int64_t c = 0; c < kBevWidth; ++c) {
        const int64_t s = src[c];
        if (s < 0) continue;  // no image pixel: not valid, counts nothing
        const int64_t cell = r * kBevWidth + c;
        const int k = bin_of(conf_per_cell ? cell : s);
        if (k < 0) {
          if (cell < bad) bad = cell;
          continue;
        }
        const uint8_t* px = rgb + 3 * s;
        local.add(c, k, px[2] > 0, px[0] > 0);
      }
    }
#pragma omp critical(sneroadseg_kitti_hist)
    {
      local.merge_into(hist);
      if (bad < first_bad) first_bad = bad;
    }
  }
  return first_bad == kNone ? -1 : first_bad;
}

}  // namespace

template <class T>
int64_t histogram_gt_bev(const T* conf, const uint8_t* rgb, int64_t npix, const BevProjector& proj,
                         bool conf_per_cell, Histogram& hist, int64_t* bad_colour,
                         int num_threads) {
  const int64_t bad =
      first_bad_confidence(conf, conf_per_cell ? kBevHeight * kBevWidth : npix, num_threads);
  if (bad >= 0) return bad;
  if constexpr (std::is_same_v<T, uint8_t>)
    return histogram_gt_bev_impl(BinU8{conf}, rgb, npix, proj, conf_per_cell, hist, bad_colour,
                                 num_threads);
  else
    return histogram_gt_bev_impl(BinFloat<T>{conf}, rgb, npix, proj, conf_per_cell, hist,
                                 bad_colour, num_threads);
}

template int64_t histogram_gt_bev<uint8_t>(const uint8_t*, const uint8_t*, int64_t,
                                           const BevProjector&, bool, Histogram&, int64_t*, int);
template int64_t histogram_gt_bev<float>(const float*, const uint8_t*, int64_t,
                                         const BevProjector&, bool, Histogram&, int64_t*, int);
template int64_t histogram_gt_bev<double>(const double*, const uint8_t*, int64_t,
                                          const BevProjector&, bool, Histogram&, int64_t*, int);

int64_t histogram_u8(const uint8_t* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                     Histogram& hist, int num_threads) {
  return histogram_masks(BinU8{conf}, road, valid, n, hist, num_threads);
}

template <class T>
int64_t histogram_float(const T* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                        Histogram& hist, int num_threads) {
  return histogram_masks(BinFloat<T>{conf}, road, valid, n, hist, num_threads);
}

template int64_t histogram_float<float>(const float*, const uint8_t*, const uint8_t*, int64_t,
                                        Histogram&, int);
template int64_t histogram_float<double>(const double*, const uint8_t*, const uint8_t*, int64_t,
                                         Histogram&, int);

template <class T>
int64_t histogram_gt(const T* conf, const uint8_t* rgb, int64_t npix, const int64_t* lookup,
                     int64_t ncells, bool conf_per_cell, Histogram& hist,
                     int64_t* bad_colour, int num_threads) {
  const int64_t bad = first_bad_confidence(conf, conf_per_cell ? ncells : npix, num_threads);
  if (bad >= 0) return bad;
  if constexpr (std::is_same_v<T, uint8_t>)
    return histogram_gt_impl(BinU8{conf}, rgb, npix, lookup, ncells, conf_per_cell, hist,
                             bad_colour, num_threads);
  else
    return histogram_gt_impl(BinFloat<T>{conf}, rgb, npix, lookup, ncells, conf_per_cell, hist,
                             bad_colour, num_threads);
}

template int64_t histogram_gt<uint8_t>(const uint8_t*, const uint8_t*, int64_t, const int64_t*,
                                       int64_t, bool, Histogram&, int64_t*, int);
template int64_t histogram_gt<float>(const float*, const uint8_t*, int64_t, const int64_t*,
                                     int64_t, bool, Histogram&, int64_t*, int);
template int64_t histogram_gt<double>(const double*, const uint8_t*, int64_t, const int64_t*,
                                      int64_t, bool, Histogram&, int64_t*, int);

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
