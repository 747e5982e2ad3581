// Correlation kernel: hand-computed cases (constant map -> known dot products, one-hot map ->
// bilinear weights, zero padding outside the map), both code paths, threads, bad indices.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <utility>
#include <vector>

#include "avio_cpp/correlation.hpp"
#include "check.hpp"
#include "correlation_input.hpp"

namespace {

struct Problem {
  int64_t F = 2, C = 3, P = 2;
  std::vector<std::vector<float>> maps;  // per level (F, C, h, w)
  std::vector<std::pair<int64_t, int64_t>> sizes;  // per level (h, w)
  std::vector<float> gmap;
  std::vector<int64_t> ep, ed;
  std::vector<float> coords;

  avio::CorrelationInput input(int radius, int patch_radius) const {
    std::vector<avio::FeatureLevel> levels;
    for (size_t l = 0; l < maps.size(); ++l) {
      levels.push_back({maps[l].data(), F, C, sizes[l].first, sizes[l].second});
    }
    return avio_test::make_input(gmap.data(), P, C, std::move(levels), ep, ed, coords, radius,
                                 patch_radius);
  }

  std::vector<float> run(int radius, int patch_radius, int threads = 1, bool simd = true) const {
    const avio::CorrelationInput in = input(radius, patch_radius);
    std::vector<float> out(in.edges * avio::correlation_dim(static_cast<int>(maps.size()),
                                                             radius, patch_radius), -7.0f);
    avio::correlation(in, out.data(), threads, simd);
    return out;
  }
};

double hat(double d) { return std::max(0.0, 1.0 - std::fabs(d)); }

// Every feature 1, every patch feature 1: inside the map each dot product is C, so every
// output is C / sqrt(C) whatever the interpolation weights.
void constant_map(int radius, int patch_radius, bool simd) {
  Problem pb;
  const int64_t h = 20, w = 24;
  const int64_t K = (2 * patch_radius + 1) * (2 * patch_radius + 1);
  pb.maps = {std::vector<float>(pb.F * pb.C * h * w, 1.0f)};
  pb.sizes = {{h, w}};
  pb.gmap.assign(pb.P * pb.C * K, 1.0f);
  pb.ep = {0, 1};
  pb.ed = {1, 0};
  pb.coords = {11.3f, 9.6f, 12.0f, 10.0f};
  const std::vector<float> out = pb.run(radius, patch_radius, 1, simd);
  for (float v : out) AVIO_CHECK_NEAR(v, std::sqrt(3.0), 1e-5);
}

// One-hot map (channel 0 = 1 at one pixel per level) and patch features picking channel 0:
// the output is the bilinear weight of that pixel at each sample point, / sqrt(C).
void one_hot(int radius, int patch_radius, bool simd) {
  Problem pb;
  const int64_t K = (2 * patch_radius + 1) * (2 * patch_radius + 1);
  pb.sizes = {{16, 20}, {8, 10}};
  const int64_t hot[2][2] = {{9, 6}, {4, 3}};  // (x, y) of the hot pixel per level, frame 1
  for (int l = 0; l < 2; ++l) {
    const int64_t h = pb.sizes[l].first, w = pb.sizes[l].second;
    std::vector<float> m(pb.F * pb.C * h * w, 0.0f);
    m[((1 * pb.C + 0) * h + hot[l][1]) * w + hot[l][0]] = 1.0f;
    m[((0 * pb.C + 1) * h + 2) * w + 2] = 5.0f;  // frame 0 / channel 1: must not show up
    pb.maps.push_back(m);
  }
  pb.gmap.assign(pb.P * pb.C * K, 0.0f);
  for (int64_t k = 0; k < K; ++k) {
    pb.gmap[(0 * pb.C + 0) * K + k] = 1.0f;  // patch 0 reads channel 0
    pb.gmap[(1 * pb.C + 0) * K + k] = 2.0f;  // patch 1: twice as much
  }
  // interior, near the border (window partly outside), sub-pixel at level 1, exact integers
  pb.coords = {9.4f, 6.7f, 1.2f, 14.5f, 8.9f, 7.3f, 9.0f, 6.0f, 18.75f, 0.5f};
  pb.ep = {0, 1, 0, 1, 0};
  pb.ed = {1, 1, 1, 1, 1};
  const std::vector<float> out = pb.run(radius, patch_radius, 1, simd);
  const int n = 2 * radius + 1, pside = 2 * patch_radius + 1;
  const int64_t row = 2 * K * n * n;
  for (size_t e = 0; e < pb.ep.size(); ++e) {
    const double scale = (pb.ep[e] == 0 ? 1.0 : 2.0) / std::sqrt(3.0);
    for (int l = 0; l < 2; ++l) {
      const double cx = pb.coords[2 * e] / double(1 << l);
      const double cy = pb.coords[2 * e + 1] / double(1 << l);
      for (int64_t k = 0; k < K; ++k) {
        for (int wy = 0; wy < n; ++wy) {
          for (int wx = 0; wx < n; ++wx) {
            const double px = cx + (k % pside - patch_radius) + (wx - radius);
            const double py = cy + (k / pside - patch_radius) + (wy - radius);
            const double want = scale * hat(px - hot[l][0]) * hat(py - hot[l][1]);
            const float got = out[e * row + (l * K + k) * n * n + wy * n + wx];
            AVIO_CHECK_NEAR(got, want, 1e-6);
          }
        }
      }
    }
  }
}

// Windows wholly off the map read zeros; non-finite centres give NaN (as the reference).
void off_map_and_nan() {
  Problem pb;
  const int64_t h = 12, w = 14;
  pb.maps = {std::vector<float>(pb.F * pb.C * h * w, 1.0f)};
  pb.sizes = {{h, w}};
  pb.gmap.assign(pb.P * pb.C * 9, 1.0f);
  pb.ep = {0, 1, 0, 1};
  pb.ed = {0, 1, 1, 0};
  pb.coords = {-11.0f, 3.0f, 5.0f, 30.5f, 1e30f, -1e30f, NAN, 2.0f};
  const std::vector<float> out = pb.run(3, 1);
  const int64_t row = 9 * 49;
  for (int64_t i = 0; i < 3 * row; ++i) AVIO_CHECK(out[i] == 0.0f);
  for (int64_t i = 3 * row; i < 4 * row; ++i) AVIO_CHECK(std::isnan(out[i]));
}

// Many edges: any thread count and both instruction sets give the same numbers.
void threads_and_isa() {
  Problem pb;
  pb.F = 3;
  pb.C = 20;
  pb.P = 7;
  const int64_t h = 15, w = 17;
  pb.sizes = {{h, w}};
  std::vector<float> m(pb.F * pb.C * h * w);
  for (size_t i = 0; i < m.size(); ++i) m[i] = std::sin(0.37 * i) + 0.1f * (i % 5);
  pb.maps = {m};
  pb.gmap.resize(pb.P * pb.C * 9);
  for (size_t i = 0; i < pb.gmap.size(); ++i) pb.gmap[i] = std::cos(0.91 * i);
  for (int e = 0; e < 500; ++e) {
    pb.ep.push_back(e % pb.P);
    pb.ed.push_back((e * 7) % pb.F);
    pb.coords.push_back(-4.0f + 0.047f * e);
    pb.coords.push_back(19.0f - 0.043f * e);
  }
  const std::vector<float> one = pb.run(3, 1, 1, true);
  const std::vector<float> three = pb.run(3, 1, 3, true);
  const std::vector<float> base = pb.run(3, 1, 2, false);
  const std::vector<float> generic = pb.run(3, 1, 1, false);
  for (size_t i = 0; i < one.size(); ++i) {
    AVIO_CHECK(one[i] == three[i]);
    AVIO_CHECK_NEAR(one[i], base[i], 1e-5 * (1.0 + std::fabs(one[i])));
    AVIO_CHECK(base[i] == generic[i]);
  }
}

void bad_input() {
  Problem pb;
  pb.maps = {std::vector<float>(pb.F * pb.C * 8 * 8, 0.0f)};
  pb.sizes = {{8, 8}};
  pb.gmap.assign(pb.P * pb.C * 9, 0.0f);
  pb.coords = {1.0f, 1.0f};
  pb.ep = {2};  // only 2 patches
  pb.ed = {0};
  AVIO_CHECK_THROWS(pb.run(3, 1), std::out_of_range);
  pb.ep = {0};
  pb.ed = {-1};
  AVIO_CHECK_THROWS(pb.run(3, 1), std::out_of_range);
}

}  // namespace

int main() {
  for (bool simd : {true, false}) {
    constant_map(3, 1, simd);  // vector path
    constant_map(2, 0, simd);  // generic path
    one_hot(3, 1, simd);  // vector path, 3 patch pixels per row load
    one_hot(3, 0, simd);  // vector path, one patch pixel at a time
    one_hot(3, 2, simd);
    one_hot(1, 2, simd);  // generic path
  }
  off_map_and_nan();
  threads_and_isa();
  bad_input();
  AVIO_TEST_MAIN_END();
}
