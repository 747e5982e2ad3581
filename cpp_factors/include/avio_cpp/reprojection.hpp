// Patch reprojection residual with analytic Jacobians (source pose, target pose, inverse depth).
//
// r = p_hat - pi(K, T_c_dst^-1 T_c_src X(uv, d)), with T_wc = T_wb T_bc, X(uv, d) = ray(uv) / d.
// Jacobians are those of the predicted pixel w.r.t. GTSAM Pose3 right perturbations
// T_wb Exp([w, v]) of the source and target body poses and w.r.t. the inverse depth. Edges are
// masked (DPVO) when the point is closer than min_depth to the target camera, when the pixel is
// more than `margin` outside the image, or when source and target frames are the same.
#pragma once

#include <Eigen/Core>
#include <cmath>

#include "avio_cpp/camera.hpp"
#include "avio_cpp/so3.hpp"

namespace avio {

/// A rigid transform (rotation, translation).
struct Rigid {
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
};

/// Image bounds and the masking thresholds of an edge.
struct EdgeMask {
  double width, height, margin, min_depth;
};

/// Output of one edge: residual (target - prediction) and Jacobians of the prediction.
struct EdgeTerms {
  Eigen::Vector2d residual = Eigen::Vector2d::Zero();
  Eigen::Vector2d predicted = Eigen::Vector2d::Zero();
  Eigen::Matrix<double, 2, 6> J_src = Eigen::Matrix<double, 2, 6>::Zero();
  Eigen::Matrix<double, 2, 6> J_dst = Eigen::Matrix<double, 2, 6>::Zero();
  Eigen::Vector2d J_depth = Eigen::Vector2d::Zero();
  bool valid = false;
};

/// Residual and Jacobians of one edge; `same_frame` edges and masked ones return valid = false
/// with a zero residual (their Jacobians are still filled when the point projects).
inline EdgeTerms reproject_edge(const Pinhole& K, const Rigid& T_bc, const Rigid& T_wb_src,
                                const Rigid& T_wb_dst, const Eigen::Vector2d& uv, double inv_depth,
                                const Eigen::Vector2d& target, const EdgeMask& mask,
                                bool same_frame) {
  EdgeTerms out;
  const Eigen::Vector3d ray((uv.x() - K.cx) / K.fx, (uv.y() - K.cy) / K.fy, 1.0);
  const Eigen::Vector3d X_ci = ray / inv_depth;
  const Eigen::Vector3d p_bi = T_bc.R * X_ci + T_bc.t;
  const Eigen::Vector3d X_w = T_wb_src.R * p_bi + T_wb_src.t;
  const Eigen::Matrix3d RjT = T_wb_dst.R.transpose();
  const Eigen::Vector3d q = RjT * (X_w - T_wb_dst.t);
  const Eigen::Vector3d X_cj = T_bc.R.transpose() * (q - T_bc.t);
  Eigen::Matrix<double, 2, 3> J_proj;
  const bool in_front = project(K, X_cj, &out.predicted, &J_proj, mask.min_depth);
  if (!in_front || !std::isfinite(out.predicted.x()) || !std::isfinite(out.predicted.y())) {
    return out;
  }
  const Eigen::Matrix<double, 2, 3> A = J_proj * T_bc.R.transpose();  // d pred / d q
  const Eigen::Matrix<double, 2, 3> BRi = A * RjT * T_wb_src.R;        // d pred / d p_bi
  out.J_src.leftCols<3>() = -BRi * skew(p_bi);
  out.J_src.rightCols<3>() = BRi;
  out.J_dst.leftCols<3>() = A * skew(q);
  out.J_dst.rightCols<3>() = -A;
  out.J_depth = BRi * (T_bc.R * (-X_ci / inv_depth));
  const Eigen::Vector2d& p = out.predicted;
  const bool in_view = p.x() > -mask.margin && p.x() < mask.width + mask.margin &&
                       p.y() > -mask.margin && p.y() < mask.height + mask.margin;
  out.valid = in_view && !same_frame;
  if (out.valid) out.residual = target - p;
  return out;
}

}  // namespace avio
