// The baselines SNE+ is compared with: SNE (directed mean on the arc),
// 3F2N (mean / median of the candidates' nz) and PlanePCA. They are written
// per pixel in double precision (from float or double depth) for clarity
// and accuracy; only SNE+ has a speed target.
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "normals_common.hpp"

namespace sneroadseg {
namespace normals {
namespace detail {

namespace {

void write(float* px, bool good, double nx, double ny, double nz) {
  good = good && std::isfinite(nx) && std::isfinite(ny) && std::isfinite(nz);
  // + 0 turns the -0 of a flipped zero component into +0.
  px[0] = good ? static_cast<float>(nx) + 0.0f : 0.0f;
  px[1] = good ? static_cast<float>(ny) + 0.0f : 0.0f;
  px[2] = good ? static_cast<float>(nz) + 0.0f : 0.0f;
}

// Median of n values, n >= 1; the mean of the middle two when n is even.
double median(double* x, int n) {
  std::sort(x, x + n);
  return (n % 2) ? x[n / 2] : 0.5 * (x[n / 2 - 1] + x[n / 2]);
}

}  // namespace

template <typename T>
void row_signed_arc(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, Method method,
                    int radius, const double* gu, const double* gv, const double* ok,
                    float* out_row) {
  double nzs[(2 * kMaxRadius + 1) * (2 * kMaxRadius + 1)];
  const double ry = (static_cast<double>(v) - K.v0) / K.fy;
  for (std::int64_t u = 0; u < Z.cols; ++u) {
    float* px = out_row + 3 * u;
    const double rx = (static_cast<double>(u) - K.u0) / K.fx;
    if (ok[u] == 0.0) {
      write(px, false, 0, 0, 0);
      continue;
    }
    const double gx = K.fx * gu[u], gy = K.fy * gv[u];
    const double g = std::sqrt(gx * gx + gy * gy);
    if (g == 0.0) {
      write(px, true, 0.0, 0.0, -1.0);  // the z axis, facing the camera
      continue;
    }
    const double zc = *Z.at(v, u);
    int count = 0;
    double sum_a = 0.0, sum_b = 0.0, sum_nz = 0.0;
    for (int dv = -radius; dv <= radius; ++dv) {
      for (int du = -radius; du <= radius; ++du) {
        const double zn = *Z.at(v + dv, u + du);
        // The signed estimators divide by dz: skip dz == 0 (and the centre).
        if (!(zn > 0.0) || zn == zc) continue;
        const double dz = zn - zc;
        const double dx = ((static_cast<double>(u) - K.u0) * dz + du * zn) / K.fx;
        const double dy = ((static_cast<double>(v) - K.v0) * dz + dv * zn) / K.fy;
        const double nz = -(gx * dx + gy * dy) / dz;
        const double len = std::sqrt(g * g + nz * nz);
        sum_a += g / len;
        sum_b += nz / len;
        sum_nz += nz;
        nzs[count++] = nz;
      }
    }
    if (count == 0) {
      write(px, false, 0, 0, 0);
      continue;
    }
    double nx, ny, nz;
    if (method == Method::Sne) {
      // t = atan2(sum A, sum B): (sin t, cos t) ~ (sum_a, sum_b).
      nx = sum_a * gx / g;
      ny = sum_a * gy / g;
      nz = sum_b;
    } else {
      nx = gx;
      ny = gy;
      nz = (method == Method::ThreeF2NMean) ? sum_nz / count : median(nzs, count);
    }
    const double len = std::sqrt(nx * nx + ny * ny + nz * nz);
    nx /= len;
    ny /= len;
    nz /= len;
    orient(nx, ny, nz, rx, ry);
    write(px, true, nx, ny, nz);
  }
}

template <typename T>
void row_plane_pca(const PaddedDepth<T>& Z, std::int64_t v, const Intrinsics& K, int radius,
                   float* out_row) {
  const double ry = (static_cast<double>(v) - K.v0) / K.fy;
  for (std::int64_t u = 0; u < Z.cols; ++u) {
    float* px = out_row + 3 * u;
    const double zc = *Z.at(v, u);
    const double rx = (static_cast<double>(u) - K.u0) / K.fx;
    if (!(zc > 0.0)) {
      write(px, false, 0, 0, 0);
      continue;
    }
    // Points relative to the centre point q (less cancellation), and a test
    // that the valid pixels are not all on one image line: such a window
    // back-projects into a plane through the camera centre, whose normal is
    // either undefined or perpendicular to the viewing ray.
    const Eigen::Vector3d q(rx * zc, ry * zc, zc);
    Eigen::Vector3d pts[(2 * kMaxRadius + 1) * (2 * kMaxRadius + 1)];
    // Integer scatter of the valid offsets: its determinant is 0 exactly
    // when they are collinear (a decision free of rounding).
    std::int64_t su = 0, sv = 0, suu = 0, svv = 0, suv = 0;
    int count = 0;
    for (int dv = -radius; dv <= radius; ++dv) {
      for (int du = -radius; du <= radius; ++du) {
        const double zn = *Z.at(v + dv, u + du);
        if (!(zn > 0.0)) continue;
        const double xn = (static_cast<double>(u + du) - K.u0) / K.fx * zn;
        const double yn = (static_cast<double>(v + dv) - K.v0) / K.fy * zn;
        pts[count] = Eigen::Vector3d(xn, yn, zn) - q;
        su += du;
        sv += dv;
        suu += du * du;
        svv += dv * dv;
        suv += du * dv;
        ++count;
      }
    }
    const std::int64_t nn = count;
    const bool spread =
        (nn * suu - su * su) * (nn * svv - sv * sv) - (nn * suv - su * sv) * (nn * suv - su * sv) > 0;
    if (!spread) {
      write(px, false, 0, 0, 0);
      continue;
    }
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (int i = 0; i < count; ++i) mean += pts[i];
    mean /= count;
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (int i = 0; i < count; ++i) {
      const Eigen::Vector3d d = pts[i] - mean;
      cov.noalias() += d * d.transpose();
    }
    cov /= count;
    // Iterative (QL) solver: deterministic and accurate for close eigenvalues.
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov, Eigen::ComputeEigenvectors);
    Eigen::Vector3d n = es.eigenvectors().col(0);  // smallest eigenvalue first
    double nx = n.x(), ny = n.y(), nz = n.z();
    orient(nx, ny, nz, rx, ry);
    write(px, es.info() == Eigen::Success, nx, ny, nz);
  }
}

template void row_signed_arc(const PaddedDepth<float>&, std::int64_t, const Intrinsics&, Method,
                             int, const double*, const double*, const double*, float*);
template void row_signed_arc(const PaddedDepth<double>&, std::int64_t, const Intrinsics&, Method,
                             int, const double*, const double*, const double*, float*);
template void row_plane_pca(const PaddedDepth<float>&, std::int64_t, const Intrinsics&, int,
                            float*);
template void row_plane_pca(const PaddedDepth<double>&, std::int64_t, const Intrinsics&, int,
                            float*);

}  // namespace detail
}  // namespace normals
}  // namespace sneroadseg
