// Pinhole projection with its analytic Jacobian: the smallest kernel every visual factor uses.
#pragma once

#include <Eigen/Core>

namespace avio {

/// Pinhole intrinsics (fx, fy, cx, cy), no distortion: images are undistorted upstream.
struct Pinhole {
  double fx, fy, cx, cy;
};

/// Projects a camera-frame point to pixels; fills the 2x3 Jacobian d(uv)/d(p_c) when asked.
/// Returns false for points at or behind the minimum depth (their outputs are left untouched).
inline bool project(const Pinhole& K, const Eigen::Vector3d& p, Eigen::Vector2d* uv,
                    Eigen::Matrix<double, 2, 3>* J = nullptr, double min_depth = 1e-6) {
  const double z = p.z();
  if (!(z > min_depth)) return false;
  const double iz = 1.0 / z;
  const double x = p.x() * iz, y = p.y() * iz;
  (*uv) << K.fx * x + K.cx, K.fy * y + K.cy;
  if (J) {
    (*J) << K.fx * iz, 0.0, -K.fx * x * iz,
            0.0, K.fy * iz, -K.fy * y * iz;
  }
  return true;
}

}  // namespace avio
