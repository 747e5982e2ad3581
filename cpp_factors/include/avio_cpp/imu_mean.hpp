// Mean of GTSAM's tangent IMU preintegration over a stretch of samples (no covariance, no bias
// Jacobians): the per-frame state prediction of the VIO loop.
//
// The same recursion as avio.imu.preintegration.preintegrate (the differentiable torch one),
// per step k with h_k = t_{k+1} - t_k, a = acc_k - b_a, w = gyro_k - b_g:
//   a_nav = Exp(theta) a,  dp += dv h + a_nav h^2 / 2,  dv += a_nav h,
//   theta += Jr(theta)^-1 w h,
// and dR = Exp(theta) at the end (Exp and Jr^-1 from so3.hpp).
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "avio_cpp/so3.hpp"

namespace avio {

/// Preintegrated (dR, dp, dv) and the total time T of `steps` steps; `t_ns` holds steps + 1
/// stamps, `acc` and `gyro` steps rows of 3 (row-major), step k holding sample k.
struct ImuMean {
  Eigen::Matrix3d dR;
  Eigen::Vector3d dp, dv;
  double T;
};

inline ImuMean imu_preintegrated_mean(const int64_t* t_ns, const double* acc, const double* gyro,
                                      int64_t steps, const Eigen::Vector3d& ba,
                                      const Eigen::Vector3d& bg) {
  Eigen::Vector3d theta = Eigen::Vector3d::Zero();
  ImuMean m{Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), 0.0};
  for (int64_t k = 0; k < steps; ++k) {
    const double h = static_cast<double>(t_ns[k + 1] - t_ns[k]) * 1e-9;
    const Eigen::Vector3d a = Eigen::Map<const Eigen::Vector3d>(acc + 3 * k) - ba;
    const Eigen::Vector3d w = Eigen::Map<const Eigen::Vector3d>(gyro + 3 * k) - bg;
    const Eigen::Vector3d a_nav = so3_exp(theta) * a;
    m.dp += m.dv * h + 0.5 * a_nav * h * h;
    m.dv += a_nav * h;
    theta += so3_jr_inv_apply(theta, w) * h;
    m.T += h;
  }
  m.dR = so3_exp(theta);
  return m;
}

}  // namespace avio
