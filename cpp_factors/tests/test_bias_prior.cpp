// Learned-bias-prior kernel: value against the formula, Jacobian against central differences
// through the ConstantBias retraction (b + delta), and sigma validation.
#include <limits>
#include <random>

#include "avio_cpp/bias_prior.hpp"
#include "check.hpp"

int main() {
  std::mt19937 rng(11);
  std::normal_distribution<double> n01(0.0, 1.0);
  std::uniform_real_distribution<double> sig(1e-4, 0.5);
  for (int trial = 0; trial < 100; ++trial) {
    avio::Vector6 b, b_hat;
    for (int k = 0; k < 6; ++k) {
      b[k] = 0.1 * n01(rng);
      b_hat[k] = 0.1 * n01(rng);
    }
    const avio::BiasPriorSigmas s{Eigen::Vector3d(sig(rng), sig(rng), sig(rng)),
                                  Eigen::Vector3d(sig(rng), sig(rng), sig(rng))};
    AVIO_CHECK(s.valid());
    avio::Matrix6 J;
    avio::Vector6 raw;
    const avio::Vector6 r = avio::bias_prior_residual(b, b_hat, s, &J, &raw);
    const avio::Vector6 sg = s.stacked();
    for (int k = 0; k < 6; ++k) {
      AVIO_CHECK_NEAR(raw[k], b[k] - b_hat[k], 1e-15);
      AVIO_CHECK_NEAR(r[k], (b[k] - b_hat[k]) / sg[k], 1e-9 * (1 + std::fabs(r[k])));
    }
    const double h = 1e-7;
    for (int c = 0; c < 6; ++c) {
      avio::Vector6 d = avio::Vector6::Zero();
      d[c] = h;
      const avio::Vector6 fd =
          (avio::bias_prior_residual(b + d, b_hat, s) - avio::bias_prior_residual(b - d, b_hat, s)) /
          (2 * h);
      for (int k = 0; k < 6; ++k) AVIO_CHECK_NEAR(J(k, c), fd[k], 1e-6 * (1 + std::fabs(fd[k])));
    }
  }
  // The residual vanishes at the prediction and its cost is the Mahalanobis distance.
  avio::Vector6 b = avio::Vector6::Constant(0.02);
  const avio::BiasPriorSigmas s{Eigen::Vector3d::Constant(0.1), Eigen::Vector3d::Constant(0.01)};
  AVIO_CHECK_NEAR(avio::bias_prior_residual(b, b, s).norm(), 0.0, 0.0);
  avio::Vector6 b2 = b;
  b2[3] += 0.01;  // one gyro sigma away
  AVIO_CHECK_NEAR(avio::bias_prior_residual(b2, b, s).squaredNorm(), 1.0, 1e-12);
  AVIO_CHECK(!(avio::BiasPriorSigmas{Eigen::Vector3d(0.1, 0.0, 0.1), Eigen::Vector3d::Ones()}
                   .valid()));
  AVIO_CHECK(!(avio::BiasPriorSigmas{
      Eigen::Vector3d::Ones(),
      Eigen::Vector3d(1.0, std::numeric_limits<double>::quiet_NaN(), 1.0)}.valid()));
  AVIO_TEST_MAIN_END();
}
