// Bindings of the batched reprojection kernel: all edges of a window in one call.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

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

py::tuple reprojection_batch(const DArr& R_wb, const DArr& t_wb, const DArr& inv_depth,
                             const DArr& patch_uv, const IArr& patch_frame,
                             const IArr& edge_patch, const IArr& edge_dst,
                             const DArr& target_uv, const DArr& intrinsics, const DArr& T_bc,
                             const DArr& image_size, double min_depth, double margin) {
  const py::ssize_t F = R_wb.ndim() == 3 ? R_wb.shape(0) : -1;
  const py::ssize_t P = inv_depth.ndim() == 1 ? inv_depth.shape(0) : -1;
  const py::ssize_t E = edge_patch.ndim() == 1 ? edge_patch.shape(0) : -1;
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
  const double* Rw = R_wb.data();
  const double* tw = t_wb.data();
  const double* d = inv_depth.data();
  const double* uv = patch_uv.data();
  const long long* pf = patch_frame.data();
  const long long* ep = edge_patch.data();
  const long long* ed = edge_dst.data();
  const double* tg = target_uv.data();
  const double* k = intrinsics.data();
  const double* Tb = T_bc.data();
  const avio::Pinhole K{k[0], k[1], k[2], k[3]};
  avio::Rigid bc;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) bc.R(r, c) = Tb[4 * r + c];
    bc.t[r] = Tb[4 * r + 3];
  }
  const avio::EdgeMask mask{image_size.data()[0], image_size.data()[1], margin, min_depth};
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
    const long long p = ep[e], j = ed[e];
    if (p < 0 || p >= P || j < 0 || j >= F) {
      throw std::out_of_range("reprojection_batch: edge index out of range");
    }
    const long long i = pf[p];
    if (i < 0 || i >= F) throw std::out_of_range("reprojection_batch: patch_frame out of range");
    const avio::EdgeTerms t = avio::reproject_edge(
        K, bc, rigid_at(Rw + 9 * i, tw + 3 * i), rigid_at(Rw + 9 * j, tw + 3 * j),
        Eigen::Vector2d(uv[2 * p], uv[2 * p + 1]), d[p],
        Eigen::Vector2d(tg[2 * e], tg[2 * e + 1]), mask, i == j);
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
}
