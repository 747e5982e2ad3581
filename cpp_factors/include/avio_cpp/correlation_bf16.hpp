// The correlation of correlation.hpp on bfloat16 features, with bfloat16 output rows.
//
// Same function and output layout as avio::correlation, with the features rounded to bfloat16:
// the products of two bfloat16 numbers are exact in float32 and are summed in float32; the
// bilinear interpolation runs in float32 and each output element is rounded to bfloat16 (round
// to nearest even), the type the front end's networks read it in.
//
// Layout: channels go in pairs. A pair word (uint32) holds channel 2c in its low half and 2c+1
// in its high half (bfloat16 bit patterns). gmap is (P, C/2, K) words and every level is
// (F, C/2, h, w) words: the float kernel's NCHW layout with a word for a float, so one 8-pixel
// row load brings 2 channels and one VDPBF16PS (AVX-512 BF16) does the 16 products and sums.
// Radius 3 takes that vector path on CPUs that have it (run-time check); anything else takes a
// plain-loop path with the same sums (tests, other CPUs).
#pragma once

#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "avio_cpp/correlation.hpp"

#if AVIO_CORR_X86
#include <immintrin.h>
#define AVIO_BF16_TARGET \
  __attribute__((target("avx512f,avx512vl,avx512bw,avx512bf16,avx2,fma")))
#endif

namespace avio {

/// A level of channel-pair words (frames, pairs, height, width) and one call's inputs: the
/// float kernel's, with a word for a float ("channels" counts the C/2 pairs).
using PairLevel = LevelT<uint32_t>;
using CorrelationInputBf16 = CorrelationInputT<uint32_t>;

namespace corr_bf16_detail {

/// float32 -> bfloat16 bits, round to nearest even (NaN stays NaN), as torch rounds.
AVIO_CORR_INLINE uint16_t to_bf16(float f) {
  uint32_t b;
  std::memcpy(&b, &f, sizeof b);
  if ((b & 0x7fffffffu) > 0x7f800000u) return static_cast<uint16_t>((b >> 16) | 0x40u);
  b += 0x7fffu + ((b >> 16) & 1u);
  return static_cast<uint16_t>(b >> 16);
}

/// Scratch memory of one worker thread.
struct Scratch {
  std::vector<uint32_t> window;  ///< zero-padded (pairs, s1, s1) copy of a window off the map
  std::vector<float> acc;        ///< dot products of all K sub-windows, (K, s, s)
  std::vector<float> row;        ///< one edge's float32 output row before rounding
};

#if AVIO_CORR_X86
/// The 8-pixel rows [rb, rb + NR) of NK patch pixels (column dx, rows dy0 ..) over channel
/// pairs [c0, c1), accumulators in registers (corr_detail::dots_block with pair words).
template <int NK, int NR>
AVIO_BF16_TARGET AVIO_CORR_INLINE void dots_block(const uint32_t* g, int K, int pside, int dx,
                                                  int dy0, int rb, int64_t c0, int64_t c1,
                                                  const uint32_t* win, int64_t cs, int64_t rs,
                                                  float* acc) {
  constexpr int NL = NK + NR - 1;
  __m256 A[NK][NR];
  float* ak[NK];
  for (int d = 0; d < NK; ++d) {
    ak[d] = acc + 64 * ((dy0 + d) * pside + dx) + 8 * rb;
    for (int r = 0; r < NR; ++r) {
      A[d][r] = c0 > 0 ? _mm256_loadu_ps(ak[d] + 8 * r) : _mm256_setzero_ps();
    }
  }
  const uint32_t* p = win + c0 * cs + (dy0 + rb) * rs + dx;
  const uint32_t* gp = g + c0 * K + dy0 * pside + dx;
  for (int64_t c = c0; c < c1; ++c, p += cs, gp += K) {
    __m256i L[NL];
#pragma GCC unroll 16
    for (int i = 0; i < NL; ++i) {
      L[i] = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + i * rs));
    }
#pragma GCC unroll 8
    for (int d = 0; d < NK; ++d) {
      const __m256i gk = _mm256_set1_epi32(static_cast<int>(gp[d * pside]));
#pragma GCC unroll 8
      for (int r = 0; r < NR; ++r) {
        A[d][r] = _mm256_dpbf16_ps(A[d][r], (__m256bh)L[d + r], (__m256bh)gk);
      }
    }
  }
  for (int d = 0; d < NK; ++d) {
    for (int r = 0; r < NR; ++r) _mm256_storeu_ps(ak[d] + 8 * r, A[d][r]);
  }
}

/// torch.lerp's two formulas, chosen by the weight (the reference's rounding), on 8 lanes.
AVIO_BF16_TARGET AVIO_CORR_INLINE __m256 lerp8(__m256 s, __m256 e, __m256 w, bool low) {
  const __m256 d = _mm256_sub_ps(e, s);
  return low ? _mm256_add_ps(s, _mm256_mul_ps(w, d))
             : _mm256_sub_ps(e, _mm256_mul_ps(d, _mm256_sub_ps(_mm256_set1_ps(1.0f), w)));
}

/// Radius 3: the 8 x 8 dot products of every patch pixel (pairs in blocks of 8, so a block of
/// the window stays in L1), then the bilinear 8 x 8 -> 7 x 7 step of the float kernel.
AVIO_BF16_TARGET inline void edge_level8(const uint32_t* g, int64_t C2, int pr,
                                         const uint32_t* win, int64_t cs, int64_t rs, float ax,
                                         float ay, float scale, float* out, float* acc) {
  constexpr int64_t CB = 8;
  const int pside = 2 * pr + 1;
  const int K = pside * pside;
  const bool by3 = pside % 3 == 0;
  for (int64_t c0 = 0; c0 < C2; c0 += CB) {
    const int64_t c1 = std::min(C2, c0 + CB);
    for (int dx = 0; dx < pside; ++dx) {
      for (int dy0 = 0; dy0 < pside; dy0 += by3 ? 3 : 1) {
        if (by3) {
          dots_block<3, 4>(g, K, pside, dx, dy0, 0, c0, c1, win, cs, rs, acc);
          dots_block<3, 4>(g, K, pside, dx, dy0, 4, c0, c1, win, cs, rs, acc);
        } else {
          dots_block<1, 8>(g, K, pside, dx, dy0, 0, c0, c1, win, cs, rs, acc);
        }
      }
    }
  }
  const __m256 wx = _mm256_set1_ps(ax), wy = _mm256_set1_ps(ay), inv = _mm256_set1_ps(scale);
  const bool lx = ax < 0.5f, ly = ay < 0.5f;
  for (int k = 0; k < K; ++k) {
    const float* a8 = acc + 64 * k;
    float* o = out + 49 * k;
    for (int a = 0; a < 7; ++a) {
      const float* t = a8 + 8 * a;
      const __m256 top = lerp8(_mm256_loadu_ps(t), _mm256_loadu_ps(t + 1), wx, lx);
      const __m256 bottom = lerp8(_mm256_loadu_ps(t + 8), _mm256_loadu_ps(t + 9), wx, lx);
      // lane 7 lands on the next row's first element, written afterwards (the row buffer
      // has 8 floats of slack after the last one)
      _mm256_storeu_ps(o + 7 * a, _mm256_div_ps(lerp8(top, bottom, wy, ly), inv));
    }
  }
}

/// `n` floats -> bfloat16 bits (VCVTNEPS2BF16: round to nearest even, as to_bf16 except that
/// float32 subnormals become zero).
AVIO_BF16_TARGET inline void round_row(const float* src, uint16_t* dst, int64_t n) {
  int64_t i = 0;
  for (; i + 16 <= n; i += 16) {
    const __m256bh v = _mm512_cvtneps_pbh(_mm512_loadu_ps(src + i));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst + i), (__m256i)v);
  }
  for (; i < n; ++i) dst[i] = to_bf16(src[i]);
}

inline bool cpu_has_bf16() {
  static const bool ok = __builtin_cpu_supports("avx512f") &&
                         __builtin_cpu_supports("avx512vl") &&
                         __builtin_cpu_supports("avx512bf16");
  return ok;
}
#else
inline bool cpu_has_bf16() { return false; }
#endif

/// Edges order[begin, end) (all levels) into their bfloat16 output rows.
inline void edge_range(const CorrelationInputBf16& in, const int64_t* order, int64_t begin,
                       int64_t end, uint16_t* out, Scratch& scratch, bool vector) {
  const int r = in.radius, pr = in.patch_radius;
  const int span = r + pr;
  const int64_t C2 = in.channels;
  const int64_t K = (2 * pr + 1) * (2 * pr + 1);
  const int64_t per_level = correlation_dim(1, r, pr);
  const int64_t row_len = correlation_dim(static_cast<int>(in.levels.size()), r, pr);
  const float scale = static_cast<float>(std::sqrt(static_cast<double>(2 * C2)));
  const float nan = std::numeric_limits<float>::quiet_NaN();
  float* row = scratch.row.data();
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t e = order[idx];
    const uint32_t* g = in.gmap + in.edge_patch[e] * C2 * K;
    const int64_t dst = in.edge_dst[e];
    for (size_t l = 0; l < in.levels.size(); ++l) {
      float* o = row + static_cast<int64_t>(l) * per_level;
      const float inv = 1.0f / static_cast<float>(int64_t(1) << l);
      corr_detail::WindowAt<uint32_t> at;
      const corr_detail::WindowKind kind = corr_detail::locate_window(
          in.levels[l], C2, dst, in.coords[2 * e] * inv, in.coords[2 * e + 1] * inv, span,
          scratch.window.data(), at);
      if (kind != corr_detail::WindowKind::kReady) {
        std::fill(o, o + per_level, kind == corr_detail::WindowKind::kNan ? nan : 0.0f);
        continue;
      }
#if AVIO_CORR_X86
      if (vector) {
        edge_level8(g, C2, pr, at.win, at.cs, at.rs, at.ax, at.ay, scale, o, scratch.acc.data());
        continue;
      }
#endif
      corr_detail::edge_level_generic(g, C2, r, pr, at.win, at.cs, at.rs, at.ax, at.ay, scale,
                                      o, scratch.acc.data());
    }
    uint16_t* dst_row = out + e * row_len;
#if AVIO_CORR_X86
    if (vector) {
      round_row(row, dst_row, row_len);
      continue;
    }
#endif
    for (int64_t i = 0; i < row_len; ++i) dst_row[i] = to_bf16(row[i]);
  }
}

}  // namespace corr_bf16_detail

/// Whether this CPU runs the vector path (AVX-512 BF16); the plain path runs anywhere.
inline bool correlation_bf16_native() { return corr_bf16_detail::cpu_has_bf16(); }

/// bfloat16 correlation rows (edges, correlation_dim) into `out`, on up to `n_threads`
/// threads; `allow_simd` = false forces the plain path.
inline void correlation_bf16(const CorrelationInputBf16& in, uint16_t* out, int n_threads = 1,
                             bool allow_simd = true) {
  check_correlation_input(in, "correlation_bf16");
  if (in.edges == 0) return;
  const bool vector = allow_simd && in.radius == 3 && correlation_bf16_native();
  const int s1 = 2 * (in.radius + in.patch_radius) + 2, s = 2 * in.radius + 2;
  const int64_t k = (2 * in.patch_radius + 1) * (2 * in.patch_radius + 1);
  const int64_t row_len =
      correlation_dim(static_cast<int>(in.levels.size()), in.radius, in.patch_radius);
  auto make_scratch = [&]() {
    corr_bf16_detail::Scratch sc;
    sc.window.assign(static_cast<size_t>(in.channels) * s1 * s1, 0u);
    sc.acc.assign(static_cast<size_t>(k) * s * s + 8, 0.0f);
    sc.row.assign(static_cast<size_t>(row_len) + 8, 0.0f);
    return sc;
  };
  corr_detail::for_edge_chunks(
      in.edges, in.edge_dst, in.levels[0].frames, n_threads, make_scratch,
      [&](const int64_t* order, int64_t begin, int64_t end, corr_bf16_detail::Scratch& sc) {
        corr_bf16_detail::edge_range(in, order, begin, end, out, sc, vector);
      });
}

}  // namespace avio
