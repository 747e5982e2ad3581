// The Python module avio._cpp: batched C++ residual and Jacobian kernels.
#include "bindings.hpp"

PYBIND11_MODULE(_cpp, m) {
  m.doc() = "avio C++ factor kernels (residuals and Jacobians), batched over rows";
  register_camera(m);
  register_bias_prior(m);
  register_reprojection(m);
  register_correlation(m);
  register_imu(m);
}
