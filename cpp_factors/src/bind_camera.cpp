// Bindings of the pinhole projection kernel.
#include <cmath>

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "avio_cpp/camera.hpp"
#include "bindings.hpp"

namespace py = pybind11;


namespace {

using RowMatX3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

py::tuple project_batch(const Eigen::Ref<const RowMatX3>& points,
                        const Eigen::Vector4d& intrinsics) {
  const avio::Pinhole K{intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]};
  const Eigen::Index n = points.rows();
  py::array_t<double> uv({n, Eigen::Index(2)});
  py::array_t<double> jac({n, Eigen::Index(2), Eigen::Index(3)});
  py::array_t<bool> valid(n);
  auto uv_m = uv.mutable_unchecked<2>();
  auto jac_m = jac.mutable_unchecked<3>();
  auto valid_m = valid.mutable_unchecked<1>();
  for (Eigen::Index i = 0; i < n; ++i) {
    Eigen::Vector2d u = Eigen::Vector2d::Constant(std::nan(""));
    Eigen::Matrix<double, 2, 3> J = Eigen::Matrix<double, 2, 3>::Zero();
    valid_m(i) = avio::project(K, points.row(i).transpose(), &u, &J);
    for (int r = 0; r < 2; ++r) {
      uv_m(i, r) = u[r];
      for (int c = 0; c < 3; ++c) jac_m(i, r, c) = J(r, c);
    }
  }
  return py::make_tuple(uv, jac, valid);
}

}  // namespace

void register_camera(py::module_& m) {
  m.def("project", &project_batch, py::arg("points"), py::arg("intrinsics"),
        "Project Nx3 camera-frame points with pinhole (fx, fy, cx, cy).\n"
        "Returns (uv Nx2, jacobian Nx2x3, valid N); invalid rows (behind the camera) are NaN/0.");
}
