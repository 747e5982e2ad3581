// The correlation kernels' input over a test problem's edges (T: float, or the bfloat16 pair
// words), shared by the float and bfloat16 kernel tests.
#pragma once

#include <cstdint>
#include <utility>
#include <vector>

#include "avio_cpp/correlation.hpp"

namespace avio_test {

/// The input of either kernel over the given edges.
template <class T>
avio::CorrelationInputT<T> make_input(const T* gmap, int64_t patches, int64_t channels,
                                      std::vector<avio::LevelT<T>> levels,
                                      const std::vector<int64_t>& ep,
                                      const std::vector<int64_t>& ed,
                                      const std::vector<float>& coords, int radius,
                                      int patch_radius) {
  avio::CorrelationInputT<T> in;
  in.gmap = gmap;
  in.patches = patches;
  in.channels = channels;
  in.levels = std::move(levels);
  in.edge_patch = ep.data();
  in.edge_dst = ed.data();
  in.coords = coords.data();
  in.edges = static_cast<int64_t>(ep.size());
  in.radius = radius;
  in.patch_radius = patch_radius;
  return in;
}

}  // namespace avio_test
