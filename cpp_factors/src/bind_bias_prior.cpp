// Bindings of the bias prior kernel (filled in by its issue).
#include "bindings.hpp"

void register_bias_prior(pybind11::module_& m) { (void)m; }
