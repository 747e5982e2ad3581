// Bindings of the batched reprojection kernel: all edges of a window in one call.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>

#include "avio_cpp/reprojection.hpp"
#include "bindings.hpp"

namespace py = pybind11;

namespace {

using DArr = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IArr = py::array_t<long long, py::array::c_style | py::array::forcecast>;

void require_shape(const py::array& a, std::initializer_list<py::ssize_t> shape,
                   const char* name) {
  bool ok = a.ndim() == static_cast<py::ssize_t>(shape.size());
  py::ssize_t i = 0;
  for (auto s : shape) {
    if (ok && s >= 0 && a.shape(i) != s) ok = false;
    ++i;
  }
  if (!ok) throw std::invalid_argument(std::string("reprojection_batch: bad shape of ") + name);
}

avio::Rigid rigid_at(const double* R, const double* t) {
  avio::Rigid T;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) T.R(r, c) = R[3 * r + c];
    T.t[r] = t[r];
  }
  return T;
}

// The arrays of a window's visual problem, checked once, as raw pointers.
struct EdgeInputs {
  py::ssize_t F, P, E;
  const double *Rw, *tw, *d, *uv, *tg;
  const long long *pf, *ep, *ed;
  avio::Pinhole K;
  avio::Rigid bc;
  avio::EdgeMask mask;

  EdgeInputs(const DArr& R_wb, const DArr& t_wb, const DArr& inv_depth, const DArr& patch_uv,
             const IArr& patch_frame, const IArr& edge_patch, const IArr& edge_dst,
             const DArr& target_uv, const DArr& intrinsics, const DArr& T_bc,
             const DArr& image_size, double min_depth, double margin) {
    F = R_wb.ndim() == 3 ? R_wb.shape(0) : -1;
    P = inv_depth.ndim() == 1 ? inv_depth.shape(0) : -1;
    E = edge_patch.ndim() == 1 ? edge_patch.shape(0) : -1;
    require_shape(R_wb, {F, 3, 3}, "R_wb");
    require_shape(t_wb, {F, 3}, "t_wb");
    require_shape(inv_depth, {P}, "inv_depth");
    require_shape(patch_uv, {P, 2}, "patch_uv");
    require_shape(patch_frame, {P}, "patch_frame");
    require_shape(edge_patch, {E}, "edge_patch");
    require_shape(edge_dst, {E}, "edge_dst");
    require_shape(target_uv, {E, 2}, "target_uv");
    require_shape(intrinsics, {4}, "intrinsics");
    require_shape(T_bc, {4, 4}, "T_bc");
    require_shape(image_size, {2}, "image_size");
    Rw = R_wb.data();
    tw = t_wb.data();
    d = inv_depth.data();
    uv = patch_uv.data();
    pf = patch_frame.data();
    ep = edge_patch.data();
    ed = edge_dst.data();
    tg = target_uv.data();
    const double* k = intrinsics.data();
    K = avio::Pinhole{k[0], k[1], k[2], k[3]};
    const double* Tb = T_bc.data();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) bc.R(r, c) = Tb[4 * r + c];
      bc.t[r] = Tb[4 * r + 3];
    }
    mask = avio::EdgeMask{image_size.data()[0], image_size.data()[1], margin, min_depth};
  }

  // Source frame of edge e's patch (checked), and the edge's terms.
  avio::EdgeTerms edge(py::ssize_t e, long long* src, long long* dst) const {
    const long long p = ep[e], j = ed[e];
    if (p < 0 || p >= P || j < 0 || j >= F) {
      throw std::out_of_range("reprojection_batch: edge index out of range");
    }
    const long long i = pf[p];
    if (i < 0 || i >= F) throw std::out_of_range("reprojection_batch: patch_frame out of range");
    *src = i;
    *dst = j;
    return avio::reproject_edge(K, bc, rigid_at(Rw + 9 * i, tw + 3 * i),
                                rigid_at(Rw + 9 * j, tw + 3 * j),
                                Eigen::Vector2d(uv[2 * p], uv[2 * p + 1]), d[p],
                                Eigen::Vector2d(tg[2 * e], tg[2 * e + 1]), mask, i == j);
  }
};

py::tuple reprojection_batch(const DArr& R_wb, const DArr& t_wb, const DArr& inv_depth,
                             const DArr& patch_uv, const IArr& patch_frame,
                             const IArr& edge_patch, const IArr& edge_dst,
                             const DArr& target_uv, const DArr& intrinsics, const DArr& T_bc,
                             const DArr& image_size, double min_depth, double margin) {
  const EdgeInputs in(R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst,
                      target_uv, intrinsics, T_bc, image_size, min_depth, margin);
  const py::ssize_t E = in.E;
  py::array_t<double> residual({E, py::ssize_t(2)});
  py::array_t<double> J_src({E, py::ssize_t(2), py::ssize_t(6)});
  py::array_t<double> J_dst({E, py::ssize_t(2), py::ssize_t(6)});
  py::array_t<double> J_depth({E, py::ssize_t(2)});
  py::array_t<bool> valid(E);
  double* r_out = residual.mutable_data();
  double* js_out = J_src.mutable_data();
  double* jd_out = J_dst.mutable_data();
  double* jz_out = J_depth.mutable_data();
  bool* v_out = valid.mutable_data();
  for (py::ssize_t e = 0; e < E; ++e) {
    long long i, j;
    const avio::EdgeTerms t = in.edge(e, &i, &j);
    for (int r = 0; r < 2; ++r) {
      r_out[2 * e + r] = t.residual[r];
      jz_out[2 * e + r] = t.J_depth[r];
      for (int c = 0; c < 6; ++c) {
        js_out[12 * e + 6 * r + c] = t.J_src(r, c);
        jd_out[12 * e + 6 * r + c] = t.J_dst(r, c);
      }
    }
    v_out[e] = t.valid;
  }
  return py::make_tuple(residual, J_src, J_dst, J_depth, valid);
}

// The whitened normal equations of all edges (weights w per edge and axis, masked edges out):
// H_xx (6F,6F) and g_x (6F) on the body poses, H_dx = H_xd^T (P,6F), H_dd (P), g_d (P) with
// the inverse depths, and the cost 0.5 sum w r^2 -- what VisualSchur assembled in numpy from
// reprojection_batch, accumulated edge by edge here.
py::tuple visual_normal_equations(const DArr& R_wb, const DArr& t_wb, const DArr& inv_depth,
                                  const DArr& patch_uv, const IArr& patch_frame,
                                  const IArr& edge_patch, const IArr& edge_dst,
                                  const DArr& target_uv, const DArr& weight,
                                  const DArr& intrinsics, const DArr& T_bc,
                                  const DArr& image_size, double min_depth, double margin) {
  const EdgeInputs in(R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst,
                      target_uv, intrinsics, T_bc, image_size, min_depth, margin);
  const py::ssize_t F = in.F, P = in.P, E = in.E, n = 6 * F;
  require_shape(weight, {E, 2}, "weight");
  const double* w = weight.data();
  py::array_t<double> H_xx({n, n});
  py::array_t<double> g_x(n);
  py::array_t<double> H_dx({P, n});  // H_xd transposed: each patch's row is contiguous
  py::array_t<double> H_dd(P);
  py::array_t<double> g_d(P);
  Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> H(
      H_xx.mutable_data(), n, n);
  Eigen::Map<Eigen::VectorXd> gx(g_x.mutable_data(), n);
  Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> Hdx(
      H_dx.mutable_data(), P, n);
  Eigen::Map<Eigen::VectorXd> Hdd(H_dd.mutable_data(), P), gd(g_d.mutable_data(), P);
  H.setZero();
  gx.setZero();
  Hdx.setZero();
  Hdd.setZero();
  gd.setZero();
  double cost = 0.0;
  for (py::ssize_t e = 0; e < E; ++e) {
    long long i, j;
    const avio::EdgeTerms t = in.edge(e, &i, &j);
    if (!t.valid) continue;  // weight 0: no information, as the numpy assembly's mask
    const long long p = in.ep[e];
    const Eigen::Vector2d sw(std::sqrt(w[2 * e]), std::sqrt(w[2 * e + 1]));
    Eigen::Matrix<double, 2, 12> J;
    J.leftCols<6>() = sw.asDiagonal() * t.J_src;
    J.rightCols<6>() = sw.asDiagonal() * t.J_dst;
    const Eigen::Vector2d b = sw.cwiseProduct(t.residual);
    const Eigen::Vector2d jz = sw.cwiseProduct(t.J_depth);
    Eigen::Matrix<double, 12, 12> JtJ;
    JtJ.noalias() = J.transpose().lazyProduct(J);
    const Eigen::Matrix<double, 12, 1> Jtb = J.transpose() * b;
    const Eigen::Matrix<double, 12, 1> Jtz = J.transpose() * jz;
    const long long f[2] = {i, j};
    for (int a = 0; a < 2; ++a) {
      gx.segment<6>(6 * f[a]) += Jtb.segment<6>(6 * a);
      Hdx.block<1, 6>(p, 6 * f[a]) += Jtz.segment<6>(6 * a).transpose();
      for (int c = 0; c < 2; ++c) {
        H.block<6, 6>(6 * f[a], 6 * f[c]) += JtJ.block<6, 6>(6 * a, 6 * c);
      }
    }
    Hdd[p] += jz.squaredNorm();
    gd[p] += jz.dot(b);
    cost += 0.5 * b.squaredNorm();
  }
  return py::make_tuple(H_xx, g_x, H_dx, H_dd, g_d, cost);
}

}  // namespace

void register_reprojection(py::module_& m) {
  m.def("reprojection_batch", &reprojection_batch, py::arg("R_wb"), py::arg("t_wb"),
        py::arg("inv_depth"), py::arg("patch_uv"), py::arg("patch_frame"),
        py::arg("edge_patch"), py::arg("edge_dst"), py::arg("target_uv"),
        py::arg("intrinsics"), py::arg("T_bc"), py::arg("image_size"), py::arg("min_depth"),
        py::arg("margin"),
        "Residuals (target - prediction, Ex2), Jacobians of the prediction w.r.t. the source and\n"
        "target body poses (Ex2x6, GTSAM Pose3 right perturbation [rot, trans]) and the inverse\n"
        "depth (Ex2), and the validity mask (E) of every edge; masked edges have residual 0.");
  m.def("visual_normal_equations", &visual_normal_equations, py::arg("R_wb"), py::arg("t_wb"),
        py::arg("inv_depth"), py::arg("patch_uv"), py::arg("patch_frame"),
        py::arg("edge_patch"), py::arg("edge_dst"), py::arg("target_uv"), py::arg("weight"),
        py::arg("intrinsics"), py::arg("T_bc"), py::arg("image_size"), py::arg("min_depth"),
        py::arg("margin"),
        "Whitened normal equations of all edges (weight per edge and axis; masked edges add\n"
        "nothing): H_xx (6F,6F), g_x (6F) over the body poses, H_dx = H_xd^T (P,6F), H_dd (P)\n"
        "and g_d (P) with the inverse depths, and the cost 0.5 sum w r^2.");
}
