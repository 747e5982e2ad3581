// Binding of the IMU preintegration mean (the per-frame state prediction).
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>

#include "avio_cpp/imu_mean.hpp"
#include "bindings.hpp"

namespace py = pybind11;

namespace {

using DArr = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IArr = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;

py::tuple imu_preintegrated_mean(const IArr& t_ns, const DArr& acc, const DArr& gyro,
                                 const Eigen::Vector3d& ba, const Eigen::Vector3d& bg) {
  if (t_ns.ndim() != 1 || t_ns.shape(0) < 1) {
    throw std::invalid_argument("imu_preintegrated_mean: t_ns must be (N,), N >= 1");
  }
  const int64_t n = t_ns.shape(0);
  for (const DArr* a : {&acc, &gyro}) {
    if (a->ndim() != 2 || a->shape(0) != n || a->shape(1) != 3) {
      throw std::invalid_argument("imu_preintegrated_mean: acc and gyro must be (N, 3)");
    }
  }
  avio::ImuMean m;
  {
    py::gil_scoped_release release;
    m = avio::imu_preintegrated_mean(t_ns.data(), acc.data(), gyro.data(), n - 1, ba, bg);
  }
  return py::make_tuple(m.dR, m.dp, m.dv, m.T);
}

}  // namespace

void register_imu(py::module_& m) {
  m.def("imu_preintegrated_mean", &imu_preintegrated_mean, py::arg("t_ns"), py::arg("acc"),
        py::arg("gyro"), py::arg("bias_acc"), py::arg("bias_gyro"),
        "GTSAM's tangent preintegration mean (dR 3x3, dp, dv, T seconds) of N samples at the\n"
        "given bias: N - 1 steps, step k holding sample k over t[k+1] - t[k].");
}
