// Reprojection kernel: residual against the direct formula, Jacobians against central
// differences of the right perturbation T Exp(xi) (first order: exp ~ I + hat), masking cases.
#include <random>

#include <Eigen/Geometry>

#include "avio_cpp/reprojection.hpp"
#include "check.hpp"

namespace {

Eigen::Matrix3d rot_exp(const Eigen::Vector3d& w) {
  const double th = w.norm();
  if (th < 1e-12) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(th, w / th).toRotationMatrix();
}

// T Exp(xi) with the exact SE(3) exponential (translation through the left Jacobian).
avio::Rigid retract(const avio::Rigid& T, const Eigen::Matrix<double, 6, 1>& xi) {
  const Eigen::Vector3d w = xi.head<3>(), v = xi.tail<3>();
  const double th = w.norm();
  Eigen::Matrix3d Jl = Eigen::Matrix3d::Identity();
  if (th > 1e-12) {
    const Eigen::Matrix3d W = avio::skew(w);
    Jl += (1 - std::cos(th)) / (th * th) * W + (th - std::sin(th)) / (th * th * th) * W * W;
  }
  return {T.R * rot_exp(w), T.R * (Jl * v) + T.t};
}

avio::Rigid random_pose(std::mt19937& rng, double rot, double trans) {
  std::normal_distribution<double> n(0.0, 1.0);
  return {rot_exp(Eigen::Vector3d(n(rng), n(rng), n(rng)) * rot),
          Eigen::Vector3d(n(rng), n(rng), n(rng)) * trans};
}

}  // namespace

int main() {
  const avio::Pinhole K{458.654, 457.296, 367.215, 248.375};
  const avio::EdgeMask mask{752, 480, 64, 0.1};
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(50, 700), v(50, 430), id(0.1, 0.5);
  int n_valid = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const avio::Rigid bc = random_pose(rng, 0.05, 0.05);
    const avio::Rigid Ti = random_pose(rng, 0.05, 0.2), Tj = random_pose(rng, 0.05, 0.2);
    const Eigen::Vector2d uv(u(rng), v(rng)), target(u(rng), v(rng));
    const double d = id(rng);
    const avio::EdgeTerms t = avio::reproject_edge(K, bc, Ti, Tj, uv, d, target, mask, false);
    if (!t.valid) continue;
    ++n_valid;
    // Direct formula with homogeneous matrices.
    const Eigen::Vector3d X_c((uv.x() - K.cx) / K.fx / d, (uv.y() - K.cy) / K.fy / d, 1.0 / d);
    const Eigen::Vector3d X_w = Ti.R * (bc.R * X_c + bc.t) + Ti.t;
    const Eigen::Vector3d X_j = bc.R.transpose() * (Tj.R.transpose() * (X_w - Tj.t) - bc.t);
    AVIO_CHECK_NEAR(t.predicted.x(), K.fx * X_j.x() / X_j.z() + K.cx, 1e-9);
    AVIO_CHECK_NEAR(t.predicted.y(), K.fy * X_j.y() / X_j.z() + K.cy, 1e-9);
    AVIO_CHECK_NEAR(t.residual.x(), target.x() - t.predicted.x(), 1e-12);
    const double h = 1e-6;
    for (int k = 0; k < 7; ++k) {
      Eigen::Matrix<double, 6, 1> xi = Eigen::Matrix<double, 6, 1>::Zero();
      if (k < 6) xi[k] = h;
      const double dd = k == 6 ? h : 0.0;
      const auto plus = avio::reproject_edge(K, bc, retract(Ti, xi), Tj, uv, d + dd, target,
                                             mask, false);
      const auto minus = avio::reproject_edge(K, bc, retract(Ti, -xi), Tj, uv, d - dd, target,
                                              mask, false);
      const Eigen::Vector2d fd = (plus.predicted - minus.predicted) / (2 * h);
      const Eigen::Vector2d an = k < 6 ? Eigen::Vector2d(t.J_src.col(k)) : t.J_depth;
      const double scale = 1.0 + an.norm();
      AVIO_CHECK_NEAR(an.x(), fd.x(), 1e-5 * scale);
      AVIO_CHECK_NEAR(an.y(), fd.y(), 1e-5 * scale);
      if (k < 6) {
        const auto pj = avio::reproject_edge(K, bc, Ti, retract(Tj, xi), uv, d, target, mask,
                                             false);
        const auto mj = avio::reproject_edge(K, bc, Ti, retract(Tj, -xi), uv, d, target, mask,
                                             false);
        const Eigen::Vector2d fdj = (pj.predicted - mj.predicted) / (2 * h);
        AVIO_CHECK_NEAR(t.J_dst(0, k), fdj.x(), 1e-5 * (1.0 + t.J_dst.col(k).norm()));
        AVIO_CHECK_NEAR(t.J_dst(1, k), fdj.y(), 1e-5 * (1.0 + t.J_dst.col(k).norm()));
      }
    }
  }
  AVIO_CHECK(n_valid > 200);
  // Masking: behind the target camera, far out of view, same frame.
  const avio::Rigid I{Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero()};
  const avio::Rigid behind{Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, 10)};
  const Eigen::Vector2d c(367, 248), tg(300, 200);
  AVIO_CHECK(!avio::reproject_edge(K, I, I, behind, c, 0.5, tg, mask, false).valid);
  const avio::Rigid side{Eigen::Matrix3d::Identity(), Eigen::Vector3d(-3, 0, 0)};
  AVIO_CHECK(!avio::reproject_edge(K, I, I, side, c, 0.5, tg, mask, false).valid);
  AVIO_CHECK(avio::reproject_edge(K, I, I, I, c, 0.5, tg, mask, false).valid);
  const auto same = avio::reproject_edge(K, I, I, I, c, 0.5, tg, mask, true);
  AVIO_CHECK(!same.valid);
  AVIO_CHECK_NEAR(same.residual.norm(), 0.0, 0.0);
  AVIO_TEST_MAIN_END();
}
