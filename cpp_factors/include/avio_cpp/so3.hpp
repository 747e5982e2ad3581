// SO(3) helpers of the kernels: the skew matrix, and Exp and Jr^-1 with the numpy and torch
// code's Taylor thresholds (avio.geometry.so3_np, avio.imu.preintegration).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

namespace avio {

/// [a]_x: skew(a) b = a x b.
inline Eigen::Matrix3d skew(const Eigen::Vector3d& a) {
  Eigen::Matrix3d S;
  S << 0.0, -a.z(), a.y(), a.z(), 0.0, -a.x(), -a.y(), a.x(), 0.0;
  return S;
}

/// Rodrigues' formula, with so3_np's series below |w| = 1e-4.
inline Eigen::Matrix3d so3_exp(const Eigen::Vector3d& w) {
  const double th2 = w.squaredNorm();
  const double th = std::sqrt(th2);
  double a, b;
  if (th < 1e-4) {
    a = 1.0 - th2 / 6.0;
    b = 0.5 - th2 / 24.0;
  } else {
    a = std::sin(th) / th;
    b = (1.0 - std::cos(th)) / th2;
  }
  const Eigen::Matrix3d W = skew(w);
  return Eigen::Matrix3d::Identity() + a * W + b * (W * W);
}

/// Jr(theta)^-1 w, with the preintegration's series below |theta|^2 = 1e-8.
inline Eigen::Vector3d so3_jr_inv_apply(const Eigen::Vector3d& theta, const Eigen::Vector3d& w) {
  const double th2 = theta.squaredNorm();
  double c;
  if (th2 < 1e-8) {
    c = 1.0 / 12 + th2 / 720 + th2 * th2 / 30240;
  } else {
    const double th = std::sqrt(th2);
    c = 1 / th2 - (1 + std::cos(th)) / (2 * th * std::sin(th));
  }
  const Eigen::Vector3d cr = theta.cross(w);
  return w + 0.5 * cr + c * theta.cross(cr);
}

}  // namespace avio
