// KITTI road metrics (docs/kitti.md): ground-truth decoding, per-frame
// counts at the 256 thresholds t_k = k / 255, their pooling, and MaxF / AP /
// PRE / REC / FPR / FNR / accuracy. Plain C++: no Python here.
#pragma once
#include <array>
#include <cstdint>
#include <vector>

#include "kitti_bev.hpp"

namespace sneroadseg::kitti {

constexpr int kThresholds = 256;

// road = B > 0, valid = R > 0 per pixel (as 0/1 bytes). Returns the flat index
// of the first pixel that is not magenta, red, black or blue, or -1.
int64_t decode_gt(const uint8_t* rgb, int64_t npix, uint8_t* road, uint8_t* valid, int num_threads);

struct Histogram {
  std::array<int64_t, kThresholds> road{};   // valid road pixels per bin
  std::array<int64_t, kThresholds> other{};  // valid non-road pixels per bin
};

// Bin of a confidence value: the largest k with p >= k / 255 (float64 thresholds).
// Assumes 0 <= p <= 1.
int confidence_bin(double p);

// Histograms over the n pixels with valid != 0 (valid may be null: all valid).
// For floating confidences, returns the index of the first value that is not
// finite or outside [0, 1] (the histogram is then meaningless), else -1.
int64_t histogram_u8(const uint8_t* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                     Histogram& hist, int num_threads);
template <class T>
int64_t histogram_float(const T* conf, const uint8_t* road, const uint8_t* valid, int64_t n,
                        Histogram& hist, int num_threads);

// Counts straight from a ground-truth RGB image, without intermediate masks:
// the fused path of an evaluation. With lookup == nullptr every pixel is a
// sample (perspective); otherwise each of the ncells lookup entries >= 0 is
// (BEV), and the confidence is indexed by the source pixel, or by the cell
// when conf_per_cell (a prediction already in BEV). Returns the first bad
// confidence index (the whole map is checked, sampled or not; *first_bad_colour
// is then not computed), else -1, and sets *first_bad_colour to the first
// pixel of the whole image that is not a KITTI colour (-1 if none).
template <class T>
int64_t histogram_gt(const T* conf, const uint8_t* rgb, int64_t npix, const int64_t* lookup,
                     int64_t ncells, bool conf_per_cell, Histogram& hist,
                     int64_t* first_bad_colour, int num_threads);

// As histogram_gt with a lookup, but projecting the BEV rows on the fly (no
// lookup array is stored): the path of an evaluation, where every frame has
// its own calibration.
template <class T>
int64_t histogram_gt_bev(const T* conf, const uint8_t* rgb, int64_t npix, const BevProjector& proj,
                         bool conf_per_cell, Histogram& hist, int64_t* first_bad_colour,
                         int num_threads);

struct Counts {
  std::array<int64_t, kThresholds> fn{};  // road with p < t_k
  std::array<int64_t, kThresholds> fp{};  // non-road with p >= t_k
  int64_t pos = 0, neg = 0;
};

Counts counts_from_histogram(const Histogram& hist);

struct Metrics {
  double maxf, ap, precision, recall, fpr, fnr, accuracy;
  int threshold_index;
  std::vector<double> precision_curve, recall_curve, f_curve;  // points with P = R = 0 dropped
};

// Requires pos > 0 and consistent counts (checked by the caller). fpr is NaN when neg == 0.
Metrics compute_metrics(const int64_t* fn, const int64_t* fp, int64_t pos, int64_t neg);

}  // namespace sneroadseg::kitti
