// Surface normals from a depth image: SNE+ and its baselines (SNE, 3F2N
// mean/median, PlanePCA). Plain C++ (Eigen, share_jobs), no Python here; the
// contract is docs/normals.md.
#pragma once
#include <cstdint>
#include <string>

namespace sneroadseg {
namespace normals {

enum class Method { SnePlus, Sne, ThreeF2NMean, ThreeF2NMedian, PlanePca, InverseDepthFit };
enum class Kernel { Central, Sobel, Scharr };

// Largest supported window radius: the 3F2N median keeps every candidate of
// a window on the stack, (2 * kMaxRadius + 1)^2 of them.
constexpr int kMaxRadius = 10;

// inverse_depth_fit: a window whose plane leaves a relative RMS residual of
// inverse depth above kEdgeTolerance (about 1 % of the depth) straddles a
// depth edge. A window of radius r > 1 is used where its residual is within
// kNoiseFactor of the smallest of the nine windows around the pixel (plus
// kNoiseFloor, for exact depth) and the pixel lies on its plane (within
// kInlierFactor of its residual, plus kNoiseFloor); elsewhere the 3 x 3 fit.
constexpr double kEdgeTolerance = 0.01;
constexpr double kNoiseFactor = 2.0;
constexpr double kNoiseFloor = 1e-4;
constexpr double kInlierFactor = 2.0;

struct Intrinsics {
  double fx, fy, u0, v0;  // pixels; u0, v0 zero-based
};

// Parses a method / kernel name; returns false for an unknown one.
bool parse_method(const std::string& name, Method* out);
bool parse_kernel(const std::string& name, Kernel* out);
// Every method / kernel name, comma-separated, in the order of the table.
std::string method_names();
std::string kernel_names();

// depth: rows x cols float32 or float64, row-major, metres (z along the optical axis).
// Depth <= 0, NaN or +-inf means "no measurement".
// out: rows x cols x 3 float32, unit normals facing the camera, (0, 0, 0)
// where invalid. Preconditions (checked by the binding): rows, cols >= 1,
// fx, fy > 0 and finite, u0, v0 finite, 1 <= radius <= kMaxRadius.
// The result is bit-identical for every num_threads (0 = the default).
// The arithmetic runs in the precision of `depth` (float32 is the fast path;
// float64 keeps exact planes exact).
void estimate(const float* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
              Method method, Kernel kernel, int radius, int num_threads, float* out);
void estimate(const double* depth, std::int64_t rows, std::int64_t cols, const Intrinsics& K,
              Method method, Kernel kernel, int radius, int num_threads, float* out);

}  // namespace normals
}  // namespace sneroadseg
