// Binding of the correlation kernel of the learned front end (inference path, no autograd).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <optional>

#include <stdexcept>
#include <string>
#include <vector>

#include "avio_cpp/correlation.hpp"
#include "avio_cpp/correlation_bf16.hpp"
#include "bindings.hpp"

namespace py = pybind11;

namespace {

using FArr = py::array_t<float, py::array::c_style | py::array::forcecast>;
using IArr = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;

[[noreturn]] void bad(const std::string& what) {
  throw std::invalid_argument("correlation: " + what);
}

/// The shapes both kernels need of their arguments (gmap (P, C, K), edges (E,), coords (E, 2)).
void check_args(const py::array& gmap, const IArr& edge_patch, const IArr& edge_dst,
                const FArr& coords, int radius, int patch_radius) {
  if (gmap.ndim() != 3) bad("gmap must be (P, C, K) (bfloat16: (P, C/2, K) pair words)");
  const int64_t K = int64_t(2 * patch_radius + 1) * (2 * patch_radius + 1);
  if (radius < 0 || patch_radius < 0) bad("radius and patch_radius must be >= 0");
  if (gmap.shape(2) != K) bad("gmap's last dimension is not (2 patch_radius + 1)^2");
  if (edge_patch.ndim() != 1 || edge_dst.ndim() != 1 ||
      edge_dst.shape(0) != edge_patch.shape(0)) {
    bad("edge_patch and edge_dst must be (E,)");
  }
  const int64_t E = edge_patch.shape(0);
  if (coords.ndim() != 2 || coords.shape(0) != E || coords.shape(1) != 2) {
    bad("coords must be (E, 2)");
  }
}

/// The input struct of either kernel, pointing into the arrays (T: float or uint32 words).
template <class T, class Arr>
avio::CorrelationInputT<T> make_input(const Arr& gmap, const std::vector<Arr>& pyramid,
                                      const IArr& edge_patch, const IArr& edge_dst,
                                      const FArr& coords, int radius, int patch_radius) {
  check_args(gmap, edge_patch, edge_dst, coords, radius, patch_radius);
  avio::CorrelationInputT<T> in;
  in.gmap = reinterpret_cast<const T*>(gmap.data());
  in.patches = gmap.shape(0);
  in.channels = gmap.shape(1);
  for (const Arr& fl : pyramid) {
    if (fl.ndim() != 4) bad("every pyramid level must be (F, C, h, w) (bfloat16: C/2 words)");
    in.levels.push_back({reinterpret_cast<const T*>(fl.data()), fl.shape(0), fl.shape(1),
                         fl.shape(2), fl.shape(3)});
  }
  in.edge_patch = edge_patch.data();
  in.edge_dst = edge_dst.data();
  in.coords = coords.data();
  in.edges = edge_patch.shape(0);
  in.radius = radius;
  in.patch_radius = patch_radius;
  return in;
}

FArr correlation(const FArr& gmap, const std::vector<FArr>& pyramid, const IArr& edge_patch,
                 const IArr& edge_dst, const FArr& coords, int radius, int patch_radius,
                 int n_threads, bool simd) {
  const avio::CorrelationInput in =
      make_input<float>(gmap, pyramid, edge_patch, edge_dst, coords, radius, patch_radius);
  avio::check_correlation_input(in);
  const int64_t dim =
      avio::correlation_dim(static_cast<int>(in.levels.size()), radius, patch_radius);
  FArr out({in.edges, dim});
  float* o = out.mutable_data();
  {
    py::gil_scoped_release release;
    avio::correlation(in, o, n_threads, simd);
  }
  return out;
}

// bfloat16 pairs travel as int32 words and bfloat16 rows as int16 (numpy has no bfloat16):
// torch views of the same memory. No forcecast: a converted copy would hide a layout mistake.
using WArr = py::array_t<int32_t, py::array::c_style>;
using HArr = py::array_t<int16_t, py::array::c_style>;

HArr correlation_bf16(const WArr& gmap, const std::vector<WArr>& pyramid, const IArr& edge_patch,
                      const IArr& edge_dst, const FArr& coords, int radius, int patch_radius,
                      int n_threads, bool simd, std::optional<HArr> out) {
  const avio::CorrelationInputBf16 in =
      make_input<uint32_t>(gmap, pyramid, edge_patch, edge_dst, coords, radius, patch_radius);
  avio::check_correlation_input(in, "correlation_bf16");
  const int64_t dim =
      avio::correlation_dim(static_cast<int>(in.levels.size()), radius, patch_radius);
  HArr result = out ? *out : HArr({in.edges, dim});
  if (result.ndim() != 2 || result.shape(0) < in.edges || result.shape(1) != dim) {
    bad("out must be (>= E, " + std::to_string(dim) + ") int16");
  }
  uint16_t* o = reinterpret_cast<uint16_t*>(result.mutable_data());
  {
    py::gil_scoped_release release;
    avio::correlation_bf16(in, o, n_threads, simd);
  }
  return result;
}

}  // namespace

void register_correlation(py::module_& m) {
  m.def("correlation", &correlation, py::arg("gmap"), py::arg("pyramid"), py::arg("edge_patch"),
        py::arg("edge_dst"), py::arg("coords"), py::arg("radius") = 3,
        py::arg("patch_radius") = 1, py::arg("n_threads") = 1, py::arg("simd") = true,
        "Correlation features (E, levels * K * (2 radius + 1)^2) of patch features gmap\n"
        "(P, C, K) with an NCHW float32 pyramid around coords (E, 2) (level-0 feature pixels)\n"
        "in frames edge_dst; the same numbers as avio.learning.correspondence's torch path.\n"
        "simd=False forces the baseline instruction set (for tests).");
  m.def("correlation_bf16", &correlation_bf16, py::arg("gmap"), py::arg("pyramid"),
        py::arg("edge_patch"), py::arg("edge_dst"), py::arg("coords"), py::arg("radius") = 3,
        py::arg("patch_radius") = 1, py::arg("n_threads") = 1, py::arg("simd") = true,
        py::arg("out") = py::none(),
        "The correlation on bfloat16 features: gmap (P, C/2, K) and levels (F, C/2, h, w) of\n"
        "int32 channel-pair words (channel 2c in the low half), rows (E, dim) as int16\n"
        "bfloat16 bits, written into out's first E rows where given (else a new array).");
  m.def("correlation_bf16_native", &avio::correlation_bf16_native,
        "Whether this CPU runs correlation_bf16's vector path (AVX-512 BF16).");
}
