// Bindings of the reprojection kernel (filled in by its issue).
#include "bindings.hpp"

void register_reprojection(pybind11::module_& m) { (void)m; }
