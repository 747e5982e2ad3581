// bfloat16 correlation: on inputs that bfloat16 holds exactly (small integers / 8), it gives the
// float kernel's rows rounded to bfloat16 (exact sums: both paths, several radii, border and
// off-map windows, threads), NaN rows for NaN centres, and rejects bad indices.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <stdexcept>
#include <utility>
#include <vector>

#include "avio_cpp/correlation.hpp"
#include "avio_cpp/correlation_bf16.hpp"
#include "check.hpp"
#include "correlation_input.hpp"

namespace {

float bf16_value(uint16_t h) {
  const uint32_t b = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &b, sizeof f);
  return f;
}

uint16_t bf16_bits(float f) {  // exact for the values used here
  uint32_t b;
  std::memcpy(&b, &f, sizeof b);
  return static_cast<uint16_t>(b >> 16);
}

struct Problem {
  int64_t F = 3, C = 6, P = 4, E = 40;
  std::vector<std::pair<int64_t, int64_t>> sizes{{18, 25}, {9, 12}};
  std::vector<std::vector<float>> maps;  // per level (F, C, h, w)
  std::vector<float> gmap;               // (P, C, K)
  std::vector<int64_t> ep, ed;
  std::vector<float> coords;
  int K;

  Problem(int patch_radius, unsigned seed) : K((2 * patch_radius + 1) * (2 * patch_radius + 1)) {
    std::mt19937 rng(seed);
    std::uniform_int_distribution<int> small(-16, 16);
    auto value = [&]() { return static_cast<float>(small(rng)) / 8.0f; };  // exact in bfloat16
    for (auto [h, w] : sizes) {
      std::vector<float> m(F * C * h * w);
      for (float& v : m) v = value();
      maps.push_back(m);
    }
    gmap.resize(P * C * K);
    for (float& v : gmap) v = value();
    std::uniform_real_distribution<float> u(-6.0f, 31.0f);
    for (int64_t e = 0; e < E; ++e) {
      ep.push_back(e % P);
      ed.push_back((e * 7) % F);
      coords.push_back(u(rng));
      coords.push_back(u(rng) * 0.7f);
    }
  }

  std::vector<float> run_float(int radius, int patch_radius) const {
    std::vector<avio::FeatureLevel> levels;
    for (size_t l = 0; l < maps.size(); ++l) {
      levels.push_back({maps[l].data(), F, C, sizes[l].first, sizes[l].second});
    }
    const avio::CorrelationInput in =
        avio_test::make_input(gmap.data(), P, C, levels, ep, ed, coords, radius, patch_radius);
    std::vector<float> out(E * avio::correlation_dim(2, radius, patch_radius));
    avio::correlation(in, out.data(), 1, false);
    return out;
  }

  std::vector<uint16_t> run_bf16(int radius, int patch_radius, int threads, bool simd) const {
    // pair words: (.., C/2, ..) with channel 2c in the low half
    std::vector<std::vector<uint32_t>> words;
    for (size_t l = 0; l < maps.size(); ++l) {
      const int64_t hw = sizes[l].first * sizes[l].second;
      std::vector<uint32_t> w(F * (C / 2) * hw);
      for (int64_t f = 0; f < F; ++f) {
        for (int64_t c = 0; c < C / 2; ++c) {
          for (int64_t i = 0; i < hw; ++i) {
            const float a = maps[l][(f * C + 2 * c) * hw + i];
            const float b = maps[l][(f * C + 2 * c + 1) * hw + i];
            w[(f * (C / 2) + c) * hw + i] = bf16_bits(a) | (uint32_t(bf16_bits(b)) << 16);
          }
        }
      }
      words.push_back(w);
    }
    std::vector<uint32_t> g(P * (C / 2) * K);
    for (int64_t p = 0; p < P; ++p) {
      for (int64_t c = 0; c < C / 2; ++c) {
        for (int k = 0; k < K; ++k) {
          g[(p * (C / 2) + c) * K + k] = bf16_bits(gmap[(p * C + 2 * c) * K + k]) |
                                         (uint32_t(bf16_bits(gmap[(p * C + 2 * c + 1) * K + k]))
                                          << 16);
        }
      }
    }
    std::vector<avio::PairLevel> levels;
    for (size_t l = 0; l < words.size(); ++l) {
      levels.push_back({words[l].data(), F, C / 2, sizes[l].first, sizes[l].second});
    }
    const avio::CorrelationInputBf16 in =
        avio_test::make_input(g.data(), P, C / 2, levels, ep, ed, coords, radius, patch_radius);
    std::vector<uint16_t> out(E * avio::correlation_dim(2, radius, patch_radius));
    avio::correlation_bf16(in, out.data(), threads, simd);
    return out;
  }
};

// The dot products are multiples of 1/64 below 2^8 in magnitude: exact in float32 whatever the
// order, so the two kernels agree before rounding up to the interpolation's rounding.
void agrees_with_float(int radius, int patch_radius, bool simd, int threads) {
  const Problem pb(patch_radius, 17u + radius * 3 + patch_radius);
  const std::vector<float> ref = pb.run_float(radius, patch_radius);
  const std::vector<uint16_t> out = pb.run_bf16(radius, patch_radius, threads, simd);
  AVIO_CHECK(ref.size() == out.size());
  for (size_t i = 0; i < ref.size(); ++i) {
    const double tol = std::fabs(ref[i]) * (1.0 / 256.0) + 1e-6;  // one bfloat16 step
    AVIO_CHECK_NEAR(bf16_value(out[i]), ref[i], tol);
  }
}

void nan_and_bad_input() {
  Problem pb(1, 5u);
  pb.coords[0] = std::nanf("");
  const std::vector<uint16_t> out = pb.run_bf16(3, 1, 1, true);
  const int64_t dim = avio::correlation_dim(2, 3, 1);
  for (int64_t i = 0; i < dim; ++i) AVIO_CHECK(std::isnan(bf16_value(out[i])));
  AVIO_CHECK(std::isfinite(bf16_value(out[dim])));
  pb.ed[3] = pb.F;
  AVIO_CHECK_THROWS(pb.run_bf16(3, 1, 1, true), std::out_of_range);
}

}  // namespace

int main() {
  for (bool simd : {true, false}) {
    agrees_with_float(3, 1, simd, 1);  // vector path where the CPU has AVX-512 BF16
    agrees_with_float(3, 0, simd, 1);  // vector path, one patch pixel at a time
    agrees_with_float(3, 2, simd, 2);
    agrees_with_float(2, 1, simd, 1);  // plain path
  }
  nan_and_bad_input();
  std::printf("bfloat16 vector path on this CPU: %s\n",
              avio::correlation_bf16_native() ? "yes" : "no");
  AVIO_TEST_MAIN_END();
}
