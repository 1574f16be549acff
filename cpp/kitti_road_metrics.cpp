#include "kitti_road_metrics.hpp"

#include "clones.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>
#include <vector>

#include "parallel.hpp"

namespace sneroadseg::kitti {

namespace {
// Magenta, red, black or blue: the only colours of a KITTI road ground truth.
inline bool kitti_colour(const uint8_t* px) {
  return px[1] == 0 && (px[0] == 0 || px[0] == 255) && (px[2] == 0 || px[2] == 255);
}

constexpr int64_t kNone = std::numeric_limits<int64_t>::max();

// Every kernel here is shared out in jobs of a fixed number of pixels (or
// BEV rows), whatever the thread count (workers.hpp). 65536 pixels are well
// under a millisecond of work for any of them.
constexpr int64_t kJobPixels = 65536;

// The smallest of first(begin, end) over jobs of `size` items of [0, n):
// each job's own first index (kNone if none), then the least of them.
// ns_per_item: one-thread cost, for threads_for().
template <class First>
int64_t first_over_jobs(int64_t n, int64_t size, double ns_per_item, int num_threads, First first) {
  num_threads = threads_for(num_threads, 1e-6 * ns_per_item * static_cast<double>(n));
  const int jobs = block_count(n, size);
  std::vector<int64_t> found(static_cast<size_t>(jobs), kNone);
  share_jobs(jobs, num_threads, [&](int k) {
    const Block b = block(k, n, size);
    found[k] = first(b.begin, b.end);
  });
  int64_t least = kNone;
  for (const int64_t f : found) least = std::min(least, f);
  return least;
}
}  // namespace

int64_t decode_gt(const uint8_t* rgb, int64_t npix, uint8_t* road, uint8_t* valid,
                  int num_threads) {
  const int64_t first_bad =
      first_over_jobs(npix, kJobPixels, 5.0, num_threads, [&](int64_t begin, int64_t end) {
        int64_t bad = kNone;
        for (int64_t i = begin; i < end; ++i) {
          road[i] = rgb[3 * i + 2] > 0;
          valid[i] = rgb[3 * i] > 0;
          if (!kitti_colour(rgb + 3 * i) && i < bad) bad = i;
        }
        return bad;
      });
  return first_bad == kNone ? -1 : first_bad;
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

// A sample's histogram slot: its bin plus 256 x its class, the class being
// 0 for a valid non-road pixel, 1 for valid road and 2 for a pixel the
// benchmark does not evaluate (R == 0), whose slots are dropped at the end.
// One slot number per pixel lets the ground truth be decoded once, in a
// vectorised pass, and then costs one load per BEV cell.
constexpr int kSlots = 3 * kThresholds;
constexpr uint16_t kNotEvaluated = 2 * kThresholds;

inline int slot_of(int bin, int road, int valid) {
  return valid ? bin + road * kThresholds : kNotEvaluated + bin;
}

// A thread's histogram, split in interleaved copies: runs of equal slots (0
// and 255 dominate real maps, and cells outside the image all share one)
// would otherwise chain every increment on the previous store to the same
// counter. The fused ground-truth paths count at most 2^31 samples a call
// (checked at the binding), so they can use 8 copies of uint32 counters,
// 24 KB that stay in L1; the mask path takes any n and keeps int64.
template <class Count, int kCopies>
struct LocalHistogram {
  Count h[kCopies][kSlots] = {};
  void add(int64_t i, int slot) { ++h[i % kCopies][slot]; }
  // slot[idx[0..n)] with n a multiple of kCopies, unrolled so that each copy
  // is a fixed address rather than an index computed per sample.
  template <class Idx>
  void add_gathered(const uint16_t* slot, const Idx* idx, int64_t n) {
    for (int64_t i = 0; i < n; i += kCopies) {
#pragma GCC unroll 8
      for (int j = 0; j < kCopies; ++j) ++h[j][slot[idx[i + j]]];
    }
  }
  void merge_into(Histogram& out) const {
    for (int c = 0; c < kCopies; ++c)
      for (int k = 0; k < kThresholds; ++k) {
        out.other[k] += static_cast<int64_t>(h[c][k]);
        out.road[k] += static_cast<int64_t>(h[c][kThresholds + k]);
      }
  }
};
using WideHistogram = LocalHistogram<int64_t, 4>;
using FastHistogram = LocalHistogram<uint32_t, 8>;

// Each thread of a call fills its own histogram (indexed by the thread's
// index in share_jobs); integer sums make the merge order irrelevant, so any
// thread count gives the same counts. Returns the merged histogram into hist
// and the least first-bad index of the jobs.
template <class Local, class Job>
int64_t histogram_jobs(int jobs, int num_threads, Histogram& hist, Job job) {
  hist = Histogram{};  // num_threads: already from threads_for()
  std::vector<Local> locals(static_cast<size_t>(share_width(jobs, num_threads)));
  std::vector<int64_t> found(static_cast<size_t>(jobs), kNone);
  share_jobs(jobs, num_threads, [&](int k, int worker) { found[k] = job(k, locals[worker]); });
  for (const Local& l : locals) l.merge_into(hist);
  int64_t least = kNone;
  for (const int64_t f : found) least = std::min(least, f);
  return least;
}

// The shared loop: slot_at(i) gives sample i's slot, or < 0 for a bad
// confidence.
template <class SlotAt>
int64_t histogram_loop(SlotAt slot_at, int64_t n, Histogram& hist, int num_threads) {
  // About 10 ns a sample on one thread.
  const int64_t first_bad = histogram_jobs<WideHistogram>(
      block_count(n, kJobPixels), threads_for(num_threads, 1e-5 * static_cast<double>(n)), hist, [&](int k, WideHistogram& local) {
        const Block b = block(k, n, kJobPixels);
        int64_t bad = kNone;
        for (int64_t i = b.begin; i < b.end; ++i) {
          const int s = slot_at(i);
          if (s < 0) {
            if (i < bad) bad = i;
            continue;
          }
          local.add(i, s);
        }
        return bad;
      });
  return first_bad == kNone ? -1 : first_bad;
}

template <class BinOf>
int64_t histogram_masks(BinOf bin_of, const uint8_t* road, const uint8_t* valid, int64_t n,
                        Histogram& hist, int num_threads) {
  return histogram_loop(
      [&](int64_t i) {
        const int k = bin_of(i);
        return k < 0 ? -1 : slot_of(k, road[i] != 0, valid ? valid[i] != 0 : 1);
      },
      n, hist, num_threads);
}

// Slots of n ground-truth pixels (with their uint8 confidence as the bin, or
// bin 0 when conf is null), and whether any of them is not a KITTI colour
// (each byte 0 or 255, G == 0). Branch-free so that both vectorise; an AVX2
// copy is chosen at load time on x86-64.
SNEROADSEG_CLONES
bool pixel_slots_u8(const uint8_t* rgb, const uint8_t* conf, int64_t n, uint16_t* slot) {
  uint8_t bad = 0;
  for (int64_t i = 0; i < n; ++i) {
    const uint8_t r = rgb[3 * i], g = rgb[3 * i + 1], b = rgb[3 * i + 2];
    // A byte other than 0 and 255 is the one with (x + 1) mod 256 > 1.
    bad |= g | (static_cast<uint8_t>(r + 1) > 1) | (static_cast<uint8_t>(b + 1) > 1);
    const uint16_t cls = r == 0 ? kNotEvaluated : static_cast<uint16_t>((b != 0) << 8);
    slot[i] = static_cast<uint16_t>(cls | conf[i]);
  }
  return bad != 0;
}

SNEROADSEG_CLONES
bool pixel_slots_class(const uint8_t* rgb, int64_t n, uint16_t* slot) {
  uint8_t bad = 0;
  for (int64_t i = 0; i < n; ++i) {
    const uint8_t r = rgb[3 * i], g = rgb[3 * i + 1], b = rgb[3 * i + 2];
    bad |= g | (static_cast<uint8_t>(r + 1) > 1) | (static_cast<uint8_t>(b + 1) > 1);
    slot[i] = r == 0 ? kNotEvaluated : static_cast<uint16_t>((b != 0) << 8);
  }
  return bad != 0;
}

constexpr int64_t kChunk = 4096;  // pixels per slot pass: a 8 KB buffer that stays in L1

// Slots of pixels [i0, i0 + n) into out (bins from conf_u8, or bin 0 when it
// is null); returns the first of those pixels that is not a KITTI colour, or
// kNone. Only a chunk that fails is searched pixel by pixel.
int64_t chunk_slots(const uint8_t* rgb, const uint8_t* conf_u8, int64_t i0, int64_t n,
                    uint16_t* out) {
  const bool off = conf_u8 ? pixel_slots_u8(rgb + 3 * i0, conf_u8 + i0, n, out)
                           : pixel_slots_class(rgb + 3 * i0, n, out);
  if (off)
    for (int64_t i = i0; i < i0 + n; ++i)
      if (!kitti_colour(rgb + 3 * i)) return i;
  return kNone;
}

// Fills slot[first, npix) in parallel chunks (pixels before first are only
// colour-checked: no cell reads them); returns the first pixel that is not a
// KITTI colour, or -1.
int64_t fill_slots(const uint8_t* rgb, const uint8_t* conf_u8, int64_t npix, int64_t first,
                   uint16_t* slot, int num_threads) {
  const int64_t nchunks = (npix + kChunk - 1) / kChunk;
  constexpr int64_t kJobChunks = kJobPixels / kChunk;
  const int64_t first_bad = first_over_jobs(nchunks, kJobChunks, 1.5 * kChunk, num_threads, [&](int64_t begin, int64_t end) {
   int64_t first_bad = kNone;
   for (int64_t ch = begin; ch < end; ++ch) {
    const int64_t i0 = ch * kChunk, n = std::min(kChunk, npix - i0);
    // The image is usually far from this core's caches (decoded by another
    // thread, or long ago); asking for the chunk after next early hides
    // much of the wait.
    if (const int64_t ahead = i0 + 2 * kChunk; ahead < npix) {
      const int64_t m = std::min(kChunk, npix - ahead);
      for (int64_t b = 0; b < 3 * m; b += 64) __builtin_prefetch(rgb + 3 * ahead + b, 0, 1);
      if (conf_u8 && ahead + m > first)
        for (int64_t b = 0; b < m; b += 64) __builtin_prefetch(conf_u8 + ahead + b, 0, 1);
    }
    uint16_t scratch[kChunk];
    const bool needed = i0 + n > first;
    first_bad = std::min(first_bad, chunk_slots(rgb, needed ? conf_u8 : nullptr, i0, n,
                                                needed ? slot + i0 : scratch));
   }
   return first_bad;
  });
  return first_bad == kNone ? -1 : first_bad;
}

// First element of a floating confidence map outside [0, 1] (or NaN), -1 if none.
// The BEV paths only sample some pixels; this keeps a broken map from passing
// unnoticed.
template <class T>
int64_t first_bad_confidence(const T* conf, int64_t n, int num_threads) {
  if constexpr (std::is_same_v<T, uint8_t>) {
    (void)conf, (void)n, (void)num_threads;
    return -1;
  } else {
    const int64_t first =
        first_over_jobs(n, kJobPixels, 1.0, num_threads, [&](int64_t begin, int64_t end) {
          int64_t bad = kNone;
          for (int64_t i = begin; i < end; ++i) {
            const double p = static_cast<double>(conf[i]);
            if (!(p >= 0.0 && p <= 1.0) && i < bad) bad = i;
          }
          return bad;
        });
    return first == kNone ? -1 : first;
  }
}

// Perspective: every pixel is a sample. Slots are made a chunk at a time into
// a small buffer and counted straight away.
template <class T>
int64_t histogram_gt_perspective(const T* conf, const uint8_t* rgb, int64_t npix,
                                 Histogram& hist, int64_t* bad_colour, int num_threads) {
  constexpr bool kU8 = std::is_same_v<T, uint8_t>;
  const int64_t nchunks = (npix + kChunk - 1) / kChunk;
  constexpr int64_t kJobChunks = kJobPixels / kChunk;
  const int jobs = block_count(nchunks, kJobChunks);
  std::vector<int64_t> colours(static_cast<size_t>(jobs), kNone);
  // About 3 ns a pixel on one thread.
  const int64_t first_bad = histogram_jobs<FastHistogram>(jobs, threads_for(num_threads, 3e-6 * static_cast<double>(npix)), hist, [&](int job, FastHistogram& local) {
    uint16_t slot[kChunk];
    int64_t bad = kNone, colour = kNone;
    const Block blk = block(job, nchunks, kJobChunks);
    for (int64_t ch = blk.begin; ch < blk.end; ++ch) {
      const int64_t i0 = ch * kChunk, n = std::min(kChunk, npix - i0);
      const uint8_t* conf_u8 = nullptr;
      if constexpr (kU8) conf_u8 = conf;
      colour = std::min(colour, chunk_slots(rgb, conf_u8, i0, n, slot));
      for (int64_t j = 0; j < n; ++j) {
        int s = slot[j];
        if constexpr (!kU8) {
          const int k = BinFloat<T>{conf}(i0 + j);
          if (k < 0) {
            bad = std::min(bad, i0 + j);
            continue;
          }
          s += k;
        }
        local.add(j, s);
      }
    }
    colours[job] = colour;
    return bad;
  });
  int64_t first_colour = kNone;
  for (const int64_t c : colours) first_colour = std::min(first_colour, c);
  *bad_colour = first_colour == kNone ? -1 : first_colour;
  return first_bad == kNone ? -1 : first_bad;
}

// The slot image of a BEV evaluation, with a sentinel in front: entry 0 is
// "not evaluated", entry s + 1 is pixel s, so a cell's lookup + 1 (0 for no
// pixel) indexes it without a branch. Reused by the calling thread.
uint16_t* slot_image(int64_t npix) {
  thread_local std::vector<uint16_t> buf;
  buf.resize(static_cast<size_t>(npix) + 1);
  buf[0] = kNotEvaluated;
  return buf.data();
}

// BEV: the samples are the cells; src1(r, row) fills the lookup + 1 of row r
// and returns the span outside which it is 0. No cell reads a pixel before
// first_pixel. The confidence is taken per source pixel (a perspective map;
// for uint8 it is already inside the slot) or per cell (a map already in BEV).
template <class T, class Src1>
int64_t histogram_gt_cells(const T* conf, const uint8_t* rgb, int64_t npix, int64_t first_pixel,
                           Src1 src1, bool conf_per_cell, Histogram& hist, int64_t* bad_colour,
                           int num_threads) {
  constexpr bool kU8 = std::is_same_v<T, uint8_t>;
  const bool bin_in_slot = kU8 && !conf_per_cell;
  uint16_t* slot = slot_image(npix);
  *bad_colour = fill_slots(rgb, bin_in_slot ? reinterpret_cast<const uint8_t*>(conf) : nullptr,
                           npix, first_pixel, slot + 1, num_threads);
  // Jobs of 50 BEV rows (16 jobs).
  constexpr int64_t kJobRows = 50;
  const int64_t first_bad = histogram_jobs<FastHistogram>(
      block_count(kBevHeight, kJobRows), threads_for(num_threads, 3e-6 * kBevHeight * kBevWidth), hist,
      [&](int job, FastHistogram& local) {
    int64_t bad = kNone;
    int32_t idx1[kBevWidth];
    const Block blk = block(job, kBevHeight, kJobRows);
    for (int64_t r = blk.begin; r < blk.end; ++r) {
      // Cells outside the span have no pixel: they would only land in the
      // dropped slot.
      const auto [begin, end] = src1(r, idx1);
      if (bin_in_slot) {
        local.add_gathered(slot, idx1 + begin, end - begin);
        continue;
      }
      for (int64_t c = begin; c < end; ++c) {
        const int64_t cell = r * kBevWidth + c;
        // A cell with no pixel reads pixel 0's confidence, which is checked
        // like all others, and lands in a dropped slot.
        const int64_t at = conf_per_cell ? cell : std::max<int64_t>(idx1[c] - 1, 0);
        int k;
        if constexpr (kU8)
          k = conf[at];
        else
          k = BinFloat<T>{conf}(at);
        if (k < 0) {
          bad = std::min(bad, cell);
          continue;
        }
        local.add(c, slot[idx1[c]] + k);
      }
    }
    return bad;
  });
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
  const int64_t width = npix / proj.height();
  return histogram_gt_cells(
      conf, rgb, npix, proj.first_image_row() * width,
      [&](int64_t r, int32_t* idx1) { return proj.row(r, idx1); }, conf_per_cell, hist,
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
  if (!lookup) return histogram_gt_perspective(conf, rgb, npix, hist, bad_colour, num_threads);
  // ncells == kBevHeight * kBevWidth: the binding checks the lookup's shape.
  (void)ncells;
  return histogram_gt_cells(
      conf, rgb, npix, 0,
      [&](int64_t r, int32_t* idx1) {
        const int64_t* row = lookup + r * kBevWidth;
        for (int64_t c = 0; c < kBevWidth; ++c) idx1[c] = static_cast<int32_t>(row[c] + 1);
        return BevProjector::Span{0, kBevWidth};
      },
      conf_per_cell, hist, bad_colour, num_threads);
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
