// Pinhole projection: values against the formula and the Jacobian against central differences.
#include <random>

#include "avio_cpp/camera.hpp"
#include "check.hpp"

int main() {
  const avio::Pinhole K{458.654, 457.296, 367.215, 248.375};
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> xy(-2.0, 2.0), depth(0.3, 20.0);
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector3d p(xy(rng), xy(rng), depth(rng));
    Eigen::Vector2d uv;
    Eigen::Matrix<double, 2, 3> J;
    AVIO_CHECK(avio::project(K, p, &uv, &J));
    AVIO_CHECK_NEAR(uv.x(), K.fx * p.x() / p.z() + K.cx, 1e-9);
    AVIO_CHECK_NEAR(uv.y(), K.fy * p.y() / p.z() + K.cy, 1e-9);
    const double h = 1e-6;
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d dp = Eigen::Vector3d::Zero();
      dp[k] = h;
      Eigen::Vector2d up, um;
      avio::project(K, p + dp, &up);
      avio::project(K, p - dp, &um);
      const Eigen::Vector2d fd = (up - um) / (2 * h);
      const double scale = 1.0 + J.col(k).norm();
      AVIO_CHECK_NEAR(J(0, k), fd.x(), 1e-6 * scale);
      AVIO_CHECK_NEAR(J(1, k), fd.y(), 1e-6 * scale);
    }
  }
  Eigen::Vector2d uv(0, 0);
  AVIO_CHECK(!avio::project(K, Eigen::Vector3d(0.1, 0.1, -1.0), &uv));
  AVIO_CHECK(!avio::project(K, Eigen::Vector3d(0.1, 0.1, 0.0), &uv));
  AVIO_TEST_MAIN_END();
}
