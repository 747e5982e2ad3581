// IMU preintegration mean: a constant rate and a constant body acceleration against the
// closed form, and zero steps as the identity.
#include <cmath>
#include <vector>

#include "avio_cpp/imu_mean.hpp"
#include "check.hpp"

int main() {
  const int n = 201;  // 1 s at 200 Hz
  std::vector<int64_t> t(n);
  std::vector<double> acc(3 * n), gyro(3 * n);
  for (int k = 0; k < n; ++k) {
    t[k] = int64_t(k) * 5000000;
    acc[3 * k] = 0.3;  // 0.3 m/s^2 along x, rotating about z at 0.5 rad/s
    gyro[3 * k + 2] = 0.5;
  }
  const Eigen::Vector3d zero = Eigen::Vector3d::Zero();
  const avio::ImuMean m = avio::imu_preintegrated_mean(t.data(), acc.data(), gyro.data(), n - 1,
                                                       zero, zero);
  AVIO_CHECK_NEAR(m.T, 1.0, 1e-12);
  // theta integrates exactly about a fixed axis: dR = Rz(0.5).
  AVIO_CHECK_NEAR(m.dR(0, 0), std::cos(0.5), 1e-12);
  AVIO_CHECK_NEAR(m.dR(1, 0), std::sin(0.5), 1e-12);
  AVIO_CHECK_NEAR(m.dR(2, 2), 1.0, 1e-12);
  // dv = sum_k h Rz(0.5 k h) a: the rotation at each step start is exact (fixed axis).
  double vx = 0.0, vy = 0.0;
  for (int k = 0; k + 1 < n; ++k) {
    vx += 0.005 * 0.3 * std::cos(0.5 * 0.005 * k);
    vy += 0.005 * 0.3 * std::sin(0.5 * 0.005 * k);
  }
  AVIO_CHECK_NEAR(m.dv.x(), vx, 1e-12);
  AVIO_CHECK_NEAR(m.dv.y(), vy, 1e-12);
  AVIO_CHECK_NEAR(m.dv.z(), 0.0, 1e-15);
  // A bias equal to the samples leaves nothing to integrate.
  const avio::ImuMean b = avio::imu_preintegrated_mean(
      t.data(), acc.data(), gyro.data(), n - 1, Eigen::Vector3d(0.3, 0, 0),
      Eigen::Vector3d(0, 0, 0.5));
  AVIO_CHECK_NEAR(b.dp.norm() + b.dv.norm(), 0.0, 1e-15);
  AVIO_CHECK_NEAR((b.dR - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-15);
  const avio::ImuMean e = avio::imu_preintegrated_mean(t.data(), acc.data(), gyro.data(), 0,
                                                       zero, zero);
  AVIO_CHECK_NEAR(e.T + e.dp.norm() + e.dv.norm(), 0.0, 0.0);
  AVIO_TEST_MAIN_END();
}
