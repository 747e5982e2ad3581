// Learned-bias-prior residual (paper Eq. 11-12): r = (b - b_hat) / sigma, whitened, with its
// Jacobian with respect to the bias state. The bias vector follows gtsam imuBias::ConstantBias:
// [acc(3), gyro(3)], a vector space (retract is b + delta), so d r / d delta = diag(1 / sigma).
#pragma once

#include <Eigen/Core>

namespace avio {

using Vector6 = Eigen::Matrix<double, 6, 1>;
using Matrix6 = Eigen::Matrix<double, 6, 6>;

/// Hand-set standard deviations of the prior: 3 for the accelerometer, 3 for the gyroscope.
struct BiasPriorSigmas {
  Eigen::Vector3d acc;
  Eigen::Vector3d gyro;

  /// All six sigmas, [acc, gyro].
  Vector6 stacked() const {
    Vector6 s;
    s << acc, gyro;
    return s;
  }

  /// True when every sigma is finite and strictly positive.
  bool valid() const {
    const Vector6 s = stacked();
    return (s.array() > 0.0).all() && s.allFinite();
  }
};

/// Whitened residual (b - b_hat) / sigma; fills the 6x6 Jacobian d r / d b when asked.
/// Returns the unwhitened residual in `raw` when asked (what gtsam.CustomFactor expects).
inline Vector6 bias_prior_residual(const Vector6& b, const Vector6& b_hat,
                                   const BiasPriorSigmas& sigmas, Matrix6* J = nullptr,
                                   Vector6* raw = nullptr) {
  const Vector6 inv_sigma = sigmas.stacked().cwiseInverse();
  const Vector6 e = b - b_hat;
  if (raw) *raw = e;
  if (J) *J = inv_sigma.asDiagonal();
  return e.cwiseProduct(inv_sigma);
}

}  // namespace avio
