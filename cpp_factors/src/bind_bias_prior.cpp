// Bindings of the learned-bias-prior kernel, batched over rows (one row per keyframe bias).
#include <stdexcept>

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "avio_cpp/bias_prior.hpp"
#include "bindings.hpp"

namespace py = pybind11;

namespace {

using RowMatX6 = Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::RowMajor>;
using Vector6 = avio::Vector6;

py::tuple bias_prior_batch(const Eigen::Ref<const RowMatX6>& b,
                           const Eigen::Ref<const RowMatX6>& b_hat, const Vector6& sigmas,
                           bool whiten) {
  if (b.rows() != b_hat.rows()) {
    throw std::invalid_argument("bias_prior: b and b_hat need the same number of rows");
  }
  const avio::BiasPriorSigmas s{sigmas.head<3>(), sigmas.tail<3>()};
  if (!s.valid()) throw std::invalid_argument("bias_prior: sigmas must be finite and > 0");
  const Eigen::Index n = b.rows();
  py::array_t<double> res({n, Eigen::Index(6)});
  py::array_t<double> jac({n, Eigen::Index(6), Eigen::Index(6)});
  auto r_m = res.mutable_unchecked<2>();
  auto j_m = jac.mutable_unchecked<3>();
  for (Eigen::Index i = 0; i < n; ++i) {
    avio::Matrix6 J;
    Vector6 raw;
    const Vector6 r = avio::bias_prior_residual(b.row(i).transpose(), b_hat.row(i).transpose(),
                                                s, &J, &raw);
    for (int k = 0; k < 6; ++k) {
      r_m(i, k) = whiten ? r[k] : raw[k];
      for (int c = 0; c < 6; ++c) j_m(i, k, c) = whiten ? J(k, c) : (k == c ? 1.0 : 0.0);
    }
  }
  return py::make_tuple(res, jac);
}

}  // namespace

void register_bias_prior(py::module_& m) {
  m.def("bias_prior", &bias_prior_batch, py::arg("b"), py::arg("b_hat"), py::arg("sigmas"),
        py::arg("whiten") = true,
        "Learned-bias-prior residual for Nx6 biases [acc, gyro] against predictions b_hat.\n"
        "Returns (r Nx6, J Nx6x6): whitened (b - b_hat) / sigmas and d r / d b when whiten,\n"
        "else the raw b - b_hat and the identity (for gtsam.CustomFactor with a noise model).");
}
