// Correlation of patch features with a feature pyramid around each edge's reprojection.
//
// The same function as avio.learning.correspondence._correlation_torch: per edge e and level l,
// with centre c = coords[e] / 2^l, x0 = floor(c), a = c - x0, the dot products
//   D(i, j) = <g_k, F_dst(y0 - span + i, x0 - span + j)>,  span = radius + patch_radius,
// (features zero outside the map) are interpolated bilinearly with weights a, and the
// (2 radius + 1)^2 window of patch pixel k (offset (dx, dy)) is the interpolated grid at
// (dy + wy + span, dx + wx + span), wy, wx in [-radius, radius]. Output row of an edge:
// [level][k][wy][wx], divided by sqrt(C).
//
// Layout: gmap (P, C, K) and every level (F, C, h, w) row-major float32 (NCHW, read in place:
// a pixel row of the window is contiguous per channel, so the kernel vectorises over pixels and
// needs no horizontal sums). Per patch pixel only its (2 radius + 2)^2 sub-window is computed.
// Edges are processed grouped by target frame so one frame's maps stay in cache. Radius 3 (both
// presets) has a vectorised kernel (GCC/Clang vector extensions), compiled twice: baseline
// x86-64 and AVX2+FMA via a target attribute, picked at run time (no -march flag); other radii
// take a plain-loop path. Windows that leave the map are copied into a zero-padded buffer.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#define AVIO_CORR_X86 1
#define AVIO_CORR_INLINE inline __attribute__((always_inline))
#else
#define AVIO_CORR_X86 0
#define AVIO_CORR_INLINE inline
#endif

namespace avio {

/// One pyramid level: (frames, channels, height, width) row-major (NCHW) of T: float32, or the
/// bfloat16 channel-pair words of correlation_bf16.hpp (then "channels" counts words).
template <class T>
struct LevelT {
  const T* data;
  int64_t frames, channels, height, width;
};

/// Inputs of one correlation call (raw pointers into caller-owned arrays).
template <class T>
struct CorrelationInputT {
  const T* gmap;              ///< (patches, channels, K), K = (2 patch_radius + 1)^2
  int64_t patches, channels;
  std::vector<LevelT<T>> levels;
  const int64_t* edge_patch;  ///< (edges,)
  const int64_t* edge_dst;    ///< (edges,)
  const float* coords;        ///< (edges, 2) level-0 feature pixels (x, y)
  int64_t edges;
  int radius, patch_radius;
};

using FeatureLevel = LevelT<float>;
using CorrelationInput = CorrelationInputT<float>;

/// Length of one edge's output row.
inline int64_t correlation_dim(int n_levels, int radius, int patch_radius) {
  const int64_t k = (2 * patch_radius + 1) * (2 * patch_radius + 1);
  return n_levels * k * (2 * radius + 1) * (2 * radius + 1);
}

namespace corr_detail {

/// torch.lerp's formula (the same rounding as the reference).
AVIO_CORR_INLINE float lerp(float s, float e, float w) {
  return w < 0.5f ? s + w * (e - s) : e - (e - s) * (1.0f - w);
}

/// Scratch memory of one worker thread.
struct Scratch {
  std::vector<float> window;  ///< zero-padded (C, s1, s1) copy of a window that leaves the map
  std::vector<float> acc;     ///< dot products of all K sub-windows, (K, s, s) + padding
};

/// acc += g * p for one feature element: a float, or a word of two bfloat16 channels (low
/// half first, as VDPBF16PS sums them; the products of bfloat16 numbers are exact in float).
AVIO_CORR_INLINE void mac(float& acc, float g, float p) { acc += g * p; }

AVIO_CORR_INLINE float bf16_low(uint32_t w) {
  const uint32_t b = w << 16;
  float f;
  std::memcpy(&f, &b, sizeof f);
  return f;
}

AVIO_CORR_INLINE float bf16_high(uint32_t w) {
  const uint32_t b = w & 0xffff0000u;
  float f;
  std::memcpy(&f, &b, sizeof f);
  return f;
}

AVIO_CORR_INLINE void mac(float& acc, uint32_t g, uint32_t p) {
  acc += bf16_low(g) * bf16_low(p);
  acc += bf16_high(g) * bf16_high(p);
}

/// Generic path, any radius: all K patch pixels of one edge at one level. `win` points at
/// window pixel (0, 0) of channel 0 with channel stride `cs` and row stride `rs`; T is a float
/// or a bfloat16 pair word (then C counts words).
template <class T>
AVIO_CORR_INLINE void edge_level_generic(const T* g, int64_t C, int r, int pr, const T* win,
                                         int64_t cs, int64_t rs, float ax, float ay,
                                         float scale, float* out, float* acc) {
  const int s = 2 * r + 2, n = 2 * r + 1;
  const int pside = 2 * pr + 1;
  const int K = pside * pside;
  for (int k = 0; k < K; ++k) {
    // Sub-window of patch pixel k starts at window index (dy + pr, dx + pr).
    const T* base = win + (k / pside) * rs + (k % pside);
    for (int i = 0; i < s * s; ++i) acc[i] = 0.0f;
    for (int64_t c = 0; c < C; ++c) {
      const T gk = g[c * K + k];
      const T* p = base + c * cs;
      for (int a = 0; a < s; ++a) {
        for (int b = 0; b < s; ++b) mac(acc[a * s + b], gk, p[a * rs + b]);
      }
    }
    float* o = out + static_cast<int64_t>(k) * n * n;
    for (int a = 0; a < n; ++a) {
      for (int b = 0; b < n; ++b) {
        const float top = lerp(acc[a * s + b], acc[a * s + b + 1], ax);
        const float bottom = lerp(acc[(a + 1) * s + b], acc[(a + 1) * s + b + 1], ax);
        o[a * n + b] = lerp(top, bottom, ay) / scale;
      }
    }
  }
}

#if defined(__GNUC__)
#define AVIO_CORR_VECTOR 1
typedef float Vec8 __attribute__((vector_size(32)));
typedef float Vec4 __attribute__((vector_size(16)));

// Vector helpers pass vectors by reference: no 32-byte vectors cross a call boundary, so the
// baseline-ISA translation unit has no ABI concerns (they are always inlined anyway).
template <class V>
AVIO_CORR_INLINE void vload(V& v, const float* p) {  // unaligned
  __builtin_memcpy(&v, p, sizeof(V));
}
template <class V>
AVIO_CORR_INLINE void vstore(float* p, const V& v) {
  __builtin_memcpy(p, &v, sizeof(V));
}
template <class V>
AVIO_CORR_INLINE void vlerp(V& out, const V& s, const V& e, float w) {
  out = w < 0.5f ? s + w * (e - s) : e - (e - s) * (1.0f - w);
}

/// Dot products of NK patch pixels (same column dx, rows dy0 .. dy0 + NK - 1) with rows
/// [rb, rb + NR) x lanes [h, h + VW) of their 8 x 8 sub-windows, channels [c0, c1): the NK x NR
/// accumulators stay in registers and each window row loaded serves up to NK of them.
template <class V, int NK, int NR>
AVIO_CORR_INLINE void dots_block(const float* g, int K, int pside, int dx, int dy0, int rb, int h,
                                 int64_t c0, int64_t c1, const float* win, int64_t cs,
                                 int64_t rs, float* acc) {
  constexpr int NL = NK + NR - 1;  // window rows read
  V A[NK][NR];
  float* ak[NK];
#pragma GCC unroll 8
  for (int d = 0; d < NK; ++d) {
    ak[d] = acc + 64 * ((dy0 + d) * pside + dx) + 8 * rb + h;
#pragma GCC unroll 8
    for (int r = 0; r < NR; ++r) {
      if (c0 > 0) {
        vload(A[d][r], ak[d] + 8 * r);
      } else {
        A[d][r] = V{};
      }
    }
  }
  const float* p = win + c0 * cs + (dy0 + rb) * rs + dx + h;
  const float* gp = g + c0 * K + dy0 * pside + dx;
  for (int64_t c = c0; c < c1; ++c, p += cs, gp += K) {
    V L[NL];
#pragma GCC unroll 16
    for (int i = 0; i < NL; ++i) vload(L[i], p + i * rs);
#pragma GCC unroll 8
    for (int d = 0; d < NK; ++d) {
      const float gk = gp[d * pside];
#pragma GCC unroll 8
      for (int r = 0; r < NR; ++r) A[d][r] += gk * L[d + r];
    }
  }
#pragma GCC unroll 8
  for (int d = 0; d < NK; ++d) {
#pragma GCC unroll 8
    for (int r = 0; r < NR; ++r) vstore(ak[d] + 8 * r, A[d][r]);
  }
}

/// Radius 3 (8 x 8 sub-windows), vectors of V (8 or 4 lanes) over the pixels of a row; NK
/// patch pixels of a column (1, or 3 for patch radius 1) share the row loads, NR rows a pass.
/// Channels go in blocks of 16 so a block of the window stays in L1 while all K patch pixels
/// read it. `acc` holds K * 64 + 8 floats.
template <class V, int NK, int NR>
AVIO_CORR_INLINE void edge_level8(const float* g, int64_t C, int pr, const float* win,
                                  int64_t cs, int64_t rs, float ax, float ay, float scale,
                                  float* out, float* acc) {
  constexpr int VW = sizeof(V) / sizeof(float);
  constexpr int64_t CB = 16;
  const int pside = 2 * pr + 1;
  const int K = pside * pside;
  const int nk = pside % NK == 0 ? NK : 1;
  for (int64_t c0 = 0; c0 < C; c0 += CB) {
    const int64_t c1 = std::min(C, c0 + CB);
    for (int dx = 0; dx < pside; ++dx) {
      for (int dy0 = 0; dy0 < pside; dy0 += nk) {
        for (int rb = 0; rb < 8; rb += (nk == NK ? NR : 8)) {
          for (int h = 0; h < 8; h += VW) {
            if (nk == NK) {
              dots_block<V, NK, NR>(g, K, pside, dx, dy0, rb, h, c0, c1, win, cs, rs, acc);
            } else {
              dots_block<V, 1, 8>(g, K, pside, dx, dy0, rb, h, c0, c1, win, cs, rs, acc);
            }
          }
        }
      }
    }
  }
  // Bilinear interpolation of each 8 x 8 block to 7 x 7. A row is stored as 8 lanes: lane 7
  // lands on the next row's first element, which is written afterwards, except after the
  // very last row (it would be another edge's output): that one goes through a buffer.
  for (int k = 0; k < K; ++k) {
    const float* ak = acc + 64 * k;
    float* o = out + 49 * k;
    for (int a = 0; a < 7; ++a) {
      const bool last = k == K - 1 && a == 6;
      float row[8];
      for (int h = 0; h < 8; h += VW) {
        const float* t = ak + 8 * a + h;
        V d00, d01, d10, d11, top, bottom, v;
        vload(d00, t), vload(d01, t + 1), vload(d10, t + 8), vload(d11, t + 9);
        vlerp(top, d00, d01, ax);
        vlerp(bottom, d10, d11, ax);
        vlerp(v, top, bottom, ay);
        v /= scale;
        vstore(last ? row + h : o + 7 * a + h, v);
      }
      if (last) {
        for (int b = 0; b < 7; ++b) o[7 * a + b] = row[b];
      }
    }
  }
}
#else
#define AVIO_CORR_VECTOR 0
#endif

/// Copies `rows` rows of N elements for each of C channels (fixed N: inlined moves, no calls).
template <int N, class T>
AVIO_CORR_INLINE void copy_rows_n(const T* src, int64_t cs, int64_t rs, T* dst, int64_t dcs,
                                  int64_t drs, int64_t C, int64_t rows) {
  for (int64_t c = 0; c < C; ++c) {
    for (int64_t i = 0; i < rows; ++i) {
      std::memcpy(dst + c * dcs + i * drs, src + c * cs + i * rs, N * sizeof(T));
    }
  }
}

/// Copies `rows` rows of `len` elements (float, or the bf16 pairs of correlation_bf16.hpp) for
/// each of C channels between strided layouts.
template <class T>
AVIO_CORR_INLINE void copy_rows(const T* src, int64_t cs, int64_t rs, T* dst, int64_t dcs,
                                int64_t drs, int64_t C, int64_t rows, int64_t len) {
  switch (len) {
#define AVIO_CORR_COPY_CASE(N) \
  case N: return copy_rows_n<N, T>(src, cs, rs, dst, dcs, drs, C, rows);
    AVIO_CORR_COPY_CASE(1) AVIO_CORR_COPY_CASE(2) AVIO_CORR_COPY_CASE(3) AVIO_CORR_COPY_CASE(4)
    AVIO_CORR_COPY_CASE(5) AVIO_CORR_COPY_CASE(6) AVIO_CORR_COPY_CASE(7) AVIO_CORR_COPY_CASE(8)
    AVIO_CORR_COPY_CASE(9) AVIO_CORR_COPY_CASE(10) AVIO_CORR_COPY_CASE(11)
    AVIO_CORR_COPY_CASE(12)
#undef AVIO_CORR_COPY_CASE
    default:
      for (int64_t c = 0; c < C; ++c) {
        for (int64_t i = 0; i < rows; ++i) {
          std::copy(src + c * cs + i * rs, src + c * cs + i * rs + len, dst + c * dcs + i * drs);
        }
      }
  }
}

/// Runs `range(order, begin, end, scratch)` over all edges sorted by target frame (one frame's
/// maps stay in cache), on up to `n_threads` threads that take chunks of 64 edges from a shared
/// counter (a core busy with other work just takes fewer chunks). `make_scratch()` gives one
/// worker's scratch memory.
template <class MakeScratch, class Range>
void for_edge_chunks(int64_t edges, const int64_t* edge_dst, int64_t n_frames, int n_threads,
                     MakeScratch make_scratch, Range range) {
  std::vector<int64_t> start(n_frames + 1, 0), order(edges);
  for (int64_t e = 0; e < edges; ++e) ++start[edge_dst[e] + 1];
  for (int64_t f = 0; f < n_frames; ++f) start[f + 1] += start[f];
  for (int64_t e = 0; e < edges; ++e) order[start[edge_dst[e]]++] = e;
  const int64_t chunk = 64;
  const int64_t threads =
      std::max<int64_t>(1, std::min<int64_t>(n_threads, (edges + chunk - 1) / chunk));
  if (threads == 1) {
    auto sc = make_scratch();
    range(order.data(), 0, edges, sc);
    return;
  }
  std::atomic<int64_t> next{0};
  auto work = [&]() {
    auto sc = make_scratch();
    for (int64_t b = next.fetch_add(chunk); b < edges; b = next.fetch_add(chunk)) {
      range(order.data(), b, std::min(edges, b + chunk), sc);
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(threads - 1);
  try {
    for (int64_t t = 1; t < threads; ++t) pool.emplace_back(work);
  } catch (...) {  // could not start a thread: the ones running (and this one) finish the work
  }
  work();
  for (std::thread& th : pool) th.join();
}

/// Where one edge's integer window at one level lies (see edge_range).
template <class T>
struct WindowAt {
  const T* win;     ///< window pixel (0, 0) of channel 0
  int64_t cs, rs;   ///< its channel and row strides
  float ax, ay;     ///< bilinear weights of the centre
};

/// Outcome of locate_window.
enum class WindowKind { kNan, kOff, kReady };

/// The window of side s1 = 2 span + 2 around centre (cx, cy) of frame `dst` in level `fl`:
/// kNan for a non-finite centre (the reference's weights are NaN), kOff when it lies wholly
/// off the map (zeros), else kReady, in place or, where it leaves the map, copied into the
/// zero-padded buffer `buf` (C, s1, s1).
template <class T>
AVIO_CORR_INLINE WindowKind locate_window(const LevelT<T>& fl, int64_t C, int64_t dst, float cx,
                                          float cy, int span, T* buf, WindowAt<T>& at) {
  const int s1 = 2 * span + 2;
  if (!std::isfinite(cx) || !std::isfinite(cy)) return WindowKind::kNan;
  const float fx0 = std::floor(cx), fy0 = std::floor(cy);
  at.ax = cx - fx0, at.ay = cy - fy0;
  const int64_t h = fl.height, w = fl.width;
  // Window leaves the map entirely (also guards the int conversion of huge coordinates).
  const double lim = static_cast<double>(std::max(h, w)) + s1 + 1.0;
  if (std::fabs(fx0) > lim || std::fabs(fy0) > lim) return WindowKind::kOff;
  const int64_t xs = static_cast<int64_t>(fx0) - span, ys = static_cast<int64_t>(fy0) - span;
  if (xs >= w || ys >= h || xs + s1 <= 0 || ys + s1 <= 0) return WindowKind::kOff;
  const T* frame = fl.data + dst * C * h * w;
  if (xs >= 0 && ys >= 0 && xs + s1 <= w && ys + s1 <= h) {
    at.win = frame + ys * w + xs, at.cs = h * w, at.rs = w;
    return WindowKind::kReady;
  }
  // Partly outside: copy the window's in-map part into a zero-padded buffer.
  std::fill(buf, buf + C * s1 * s1, T{});
  const int64_t i0 = std::max<int64_t>(0, -ys), i1 = std::min<int64_t>(s1, h - ys);
  const int64_t j0 = std::max<int64_t>(0, -xs), j1 = std::min<int64_t>(s1, w - xs);
  copy_rows(frame + (ys + i0) * w + xs + j0, h * w, w, buf + i0 * s1 + j0, int64_t(s1) * s1,
            s1, C, i1 - i0, j1 - j0);
  at.win = buf, at.cs = int64_t(s1) * s1, at.rs = s1;
  return WindowKind::kReady;
}

/// One edge and level: the radius-3 vector path where VW > 0, else the generic one.
template <int VW>
AVIO_CORR_INLINE void edge_level(const float* g, int64_t C, int r, int pr, const float* win,
                                 int64_t cs, int64_t rs, float ax, float ay, float scale,
                                 float* out, float* acc) {
#if AVIO_CORR_VECTOR
  if constexpr (VW == 8) {
    if (r == 3) return edge_level8<Vec8, 3, 4>(g, C, pr, win, cs, rs, ax, ay, scale, out, acc);
  } else if constexpr (VW == 4) {
    if (r == 3) return edge_level8<Vec4, 1, 8>(g, C, pr, win, cs, rs, ax, ay, scale, out, acc);
  }
#endif
  edge_level_generic(g, C, r, pr, win, cs, rs, ax, ay, scale, out, acc);
}

/// Edges order[begin, end) (all levels) into their output rows; VW = vector lanes of the
/// radius-3 path (0: generic path only).
template <int VW>
AVIO_CORR_INLINE void edge_range(const CorrelationInput& in, const int64_t* order, int64_t begin,
                                 int64_t end, float* out, Scratch& scratch) {
  const int r = in.radius, pr = in.patch_radius;
  const int span = r + pr;
  const int64_t C = in.channels;
  const int64_t K = (2 * pr + 1) * (2 * pr + 1);
  const int64_t per_level = correlation_dim(1, r, pr);
  const int64_t row_len = correlation_dim(static_cast<int>(in.levels.size()), r, pr);
  const float scale = static_cast<float>(std::sqrt(static_cast<double>(C)));
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int64_t idx = begin; idx < end; ++idx) {
    const int64_t e = order[idx];
    const float* g = in.gmap + in.edge_patch[e] * C * K;
    const int64_t dst = in.edge_dst[e];
    for (size_t l = 0; l < in.levels.size(); ++l) {
      const FeatureLevel& fl = in.levels[l];
      float* o = out + e * row_len + static_cast<int64_t>(l) * per_level;
      const float inv = 1.0f / static_cast<float>(int64_t(1) << l);  // exact power of two
      WindowAt<float> at;
      switch (locate_window(fl, C, dst, in.coords[2 * e] * inv, in.coords[2 * e + 1] * inv, span,
                            scratch.window.data(), at)) {
        case WindowKind::kNan:
          std::fill(o, o + per_level, nan);
          break;
        case WindowKind::kOff:
          std::fill(o, o + per_level, 0.0f);
          break;
        case WindowKind::kReady:
          edge_level<VW>(g, C, r, pr, at.win, at.cs, at.rs, at.ax, at.ay, scale, o,
                         scratch.acc.data());
      }
    }
  }
}

using RangeFn = void (*)(const CorrelationInput&, const int64_t*, int64_t, int64_t, float*,
                         Scratch&);

inline void edge_range_default(const CorrelationInput& in, const int64_t* order, int64_t begin,
                               int64_t end, float* out, Scratch& scratch) {
  edge_range<AVIO_CORR_VECTOR ? 4 : 0>(in, order, begin, end, out, scratch);
}

#if AVIO_CORR_X86
// The same code compiled for AVX2 + FMA, chosen at run time (no -march flag needed).
__attribute__((target("avx2,fma"))) inline void edge_range_avx2(
    const CorrelationInput& in, const int64_t* order, int64_t begin, int64_t end, float* out,
    Scratch& scratch) {
  edge_range<8>(in, order, begin, end, out, scratch);
}

inline bool cpu_has_avx2() {
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
}
#endif

/// The widest instruction set this CPU runs (unless `allow_simd` is false).
inline RangeFn pick_kernel(bool allow_simd) {
#if AVIO_CORR_X86
  if (allow_simd && cpu_has_avx2()) return &edge_range_avx2;
#else
  (void)allow_simd;
#endif
  return &edge_range_default;
}

}  // namespace corr_detail

/// Throws std::invalid_argument / std::out_of_range when shapes or indices are inconsistent
/// (messages start with `name`).
template <class T>
void check_correlation_input(const CorrelationInputT<T>& in, const char* name = "correlation") {
  const std::string n(name);
  if (in.radius < 0 || in.patch_radius < 0) {
    throw std::invalid_argument(n + ": radius and patch_radius must be >= 0");
  }
  if (in.levels.empty()) throw std::invalid_argument(n + ": empty pyramid");
  if (in.channels <= 0) throw std::invalid_argument(n + ": no feature channels");
  for (const LevelT<T>& fl : in.levels) {
    if (fl.channels != in.channels) {
      throw std::invalid_argument(n + ": pyramid and gmap channel counts differ");
    }
    if (fl.frames != in.levels[0].frames) {
      throw std::invalid_argument(n + ": pyramid levels have different frame counts");
    }
    if (fl.height <= 0 || fl.width <= 0) throw std::invalid_argument(n + ": empty map");
  }
  for (int64_t e = 0; e < in.edges; ++e) {
    if (in.edge_patch[e] < 0 || in.edge_patch[e] >= in.patches) {
      throw std::out_of_range(n + ": edge_patch[" + std::to_string(e) + "] = " +
                              std::to_string(in.edge_patch[e]) + " out of range");
    }
    if (in.edge_dst[e] < 0 || in.edge_dst[e] >= in.levels[0].frames) {
      throw std::out_of_range(n + ": edge_dst[" + std::to_string(e) + "] = " +
                              std::to_string(in.edge_dst[e]) + " out of range");
    }
  }
}

/// Correlation rows (edges, correlation_dim) into `out`, using up to `n_threads` threads
/// (chunks of edges grouped by target frame); `allow_simd` = false forces the baseline ISA.
inline void correlation(const CorrelationInput& in, float* out, int n_threads = 1,
                        bool allow_simd = true) {
  check_correlation_input(in);
  if (in.edges == 0) return;
  const corr_detail::RangeFn fn = corr_detail::pick_kernel(allow_simd);
  const int s1 = 2 * (in.radius + in.patch_radius) + 2, s = 2 * in.radius + 2;
  const int k = (2 * in.patch_radius + 1) * (2 * in.patch_radius + 1);
  auto make_scratch = [&]() {
    corr_detail::Scratch sc;
    sc.window.assign(static_cast<size_t>(in.channels) * s1 * s1, 0.0f);
    sc.acc.assign(static_cast<size_t>(k) * s * s + 8, 0.0f);
    return sc;
  };
  corr_detail::for_edge_chunks(
      in.edges, in.edge_dst, in.levels[0].frames, n_threads, make_scratch,
      [&](const int64_t* order, int64_t begin, int64_t end, corr_detail::Scratch& sc) {
        fn(in, order, begin, end, out, sc);
      });
}

}  // namespace avio
