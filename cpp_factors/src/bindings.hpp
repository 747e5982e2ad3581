// One registration function per kernel family, each defined in its own bind_*.cpp.
#pragma once

#include <pybind11/pybind11.h>

void register_camera(pybind11::module_& m);
void register_bias_prior(pybind11::module_& m);
void register_reprojection(pybind11::module_& m);
void register_correlation(pybind11::module_& m);
void register_imu(pybind11::module_& m);
