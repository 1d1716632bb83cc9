// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The relighters' inner kernels: IEEE half conversion and dot products of a row of weights
/// (float32, float16 or 8-bit codes) with a light window, AVX2/FMA/F16C where the build targets
/// them (x86-64-v3), portable loops otherwise; inside that build, AVX-512 kernels chosen at run
/// time where the CPU has them (`avx512Usable`). Internal to libvitrail/src/relight.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#if defined(__AVX2__) && defined(__F16C__) && defined(__FMA__)
#include <immintrin.h>
#define VITRAIL_HAVE_F16C 1
#if defined(__GNUC__) || defined(__clang__)
#include <cpuid.h>
// Functions compiled for AVX-512 inside the x86-64-v3 build; called only where avx512Usable().
#define VITRAIL_HAVE_AVX512_KERNELS 1
#define VITRAIL_AVX512_TARGET __attribute__((target("avx512f,avx512vl,avx512bw,avx512dq")))
#endif
#endif

namespace vitrail::relight_kernels {

#ifdef VITRAIL_HAVE_AVX512_KERNELS
/// Whether the AVX-512 kernels may run: the CPU has AVX-512 F/VL/BW/DQ and the OS saves the
/// zmm and mask registers (XCR0), unless the environment caps the kernels at AVX2
/// (VITRAIL_MAX_ISA=avx2: to compare the two paths, or to test the AVX2 one on such a CPU).
/// CPUID is read directly (no compiler runtime: the portable build's zig toolchain has its own).
inline bool avx512Usable() {
  static const bool usable = [] {
    if (const char* cap = std::getenv("VITRAIL_MAX_ISA"); cap && std::strcmp(cap, "avx2") == 0) return false;
    unsigned a = 0, b = 0, c = 0, d = 0;
    if (!__get_cpuid(1, &a, &b, &c, &d) || !(c & bit_OSXSAVE)) return false;
    unsigned lo = 0, hi = 0;
    __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
    if ((lo & 0xe6u) != 0xe6u) return false;  // SSE, AVX, opmask, ZMM_Hi256 and Hi16_ZMM state
    if (!__get_cpuid_count(7, 0, &a, &b, &c, &d)) return false;
    const unsigned need = bit_AVX512F | bit_AVX512VL | bit_AVX512BW | bit_AVX512DQ;
    return (b & need) == need;
  }();
  return usable;
}
#endif

// ---- IEEE half precision --------------------------------------------------------------------

inline std::uint16_t toHalf(float f) {
#ifdef VITRAIL_HAVE_F16C
  return std::uint16_t(_cvtss_sh(f, _MM_FROUND_TO_NEAREST_INT));
#else
  // Round to nearest even; weights here are finite and non-negative or small signed values.
  std::uint32_t x;
  std::memcpy(&x, &f, 4);
  const std::uint32_t sign = (x >> 16) & 0x8000u;
  x &= 0x7fffffffu;
  if (x >= 0x47800000u) return std::uint16_t(sign | 0x7c00u);  // overflow -> inf
  if (x < 0x38800000u) {                                          // subnormal or zero
    if (x < 0x33000000u) return std::uint16_t(sign);
    const std::uint32_t m = (x & 0x7fffffu) | 0x800000u;
    const int shift = 126 - int(x >> 23);
    std::uint32_t h = m >> (shift + 1);
    const std::uint32_t rem = m & ((1u << (shift + 1)) - 1), half = 1u << shift;
    if (rem > half || (rem == half && (h & 1u))) ++h;
    return std::uint16_t(sign | h);
  }
  std::uint32_t h = ((x - 0x38000000u) >> 13);
  const std::uint32_t rem = x & 0x1fffu;
  if (rem > 0x1000u || (rem == 0x1000u && (h & 1u))) ++h;
  return std::uint16_t(sign | h);
#endif
}

inline float fromHalf(std::uint16_t h) {
#ifdef VITRAIL_HAVE_F16C
  return _cvtsh_ss(h);
#else
  const std::uint32_t sign = std::uint32_t(h & 0x8000u) << 16;
  std::uint32_t e = (h >> 10) & 0x1fu, m = h & 0x3ffu, x;
  if (e == 0) {
    if (m == 0) {
      x = sign;
    } else {  // subnormal
      e = 127 - 15 + 1;
      while (!(m & 0x400u)) { m <<= 1; --e; }
      x = sign | (e << 23) | ((m & 0x3ffu) << 13);
    }
  } else if (e == 31) {
    x = sign | 0x7f800000u | (m << 13);
  } else {
    x = sign | ((e + 127 - 15) << 23) | (m << 13);
  }
  float f;
  std::memcpy(&f, &x, 4);
  return f;
#endif
}

// ---- dot products ---------------------------------------------------------------------------

inline float dot(const float* a, const float* b, int n) {
  float acc = 0.f;
#pragma omp simd reduction(+ : acc)
  for (int i = 0; i < n; ++i) acc += a[i] * b[i];
  return acc;
}

#ifdef VITRAIL_HAVE_F16C
inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}
#endif

#ifdef VITRAIL_HAVE_AVX512_KERNELS
// The sum of a zmm's lanes. Its halves go through memory: GCC 12's 512-to-256 extracts and casts
// (and so _mm512_reduce_add_ps) trip -Wmaybe-uninitialized on their undefined operand.
VITRAIL_AVX512_TARGET __attribute__((always_inline)) inline float hsum512(__m512 v) {
  alignas(64) float half[16];
  _mm512_store_ps(half, v);
  return hsum(_mm256_add_ps(_mm256_load_ps(half), _mm256_load_ps(half + 8)));
}
#endif

#ifdef VITRAIL_HAVE_F16C
// Rows padded to whole 8-float vectors (n % 8 == 0): four independent FMA chains hide latency.
inline float dotPadded(const float* a, const float* b, int n) {
  __m256 v0 = _mm256_setzero_ps(), v1 = v0, v2 = v0, v3 = v0;
  int i = 0;
  for (; i + 32 <= n; i += 32) {
    v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), v0);
    v1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 8), _mm256_loadu_ps(b + i + 8), v1);
    v2 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 16), _mm256_loadu_ps(b + i + 16), v2);
    v3 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 24), _mm256_loadu_ps(b + i + 24), v3);
  }
  for (; i < n; i += 8) v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), v0);
  return hsum(_mm256_add_ps(_mm256_add_ps(v0, v1), _mm256_add_ps(v2, v3)));
}
inline __m256 loadHalf(const std::uint16_t* a) {
  return _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(a)));
}
inline float dotPadded(const std::uint16_t* a, const float* b, int n) {
  __m256 v0 = _mm256_setzero_ps(), v1 = v0, v2 = v0, v3 = v0;
  int i = 0;
  for (; i + 32 <= n; i += 32) {
    v0 = _mm256_fmadd_ps(loadHalf(a + i), _mm256_loadu_ps(b + i), v0);
    v1 = _mm256_fmadd_ps(loadHalf(a + i + 8), _mm256_loadu_ps(b + i + 8), v1);
    v2 = _mm256_fmadd_ps(loadHalf(a + i + 16), _mm256_loadu_ps(b + i + 16), v2);
    v3 = _mm256_fmadd_ps(loadHalf(a + i + 24), _mm256_loadu_ps(b + i + 24), v3);
  }
  for (; i < n; i += 8) v0 = _mm256_fmadd_ps(loadHalf(a + i), _mm256_loadu_ps(b + i), v0);
  return hsum(_mm256_add_ps(_mm256_add_ps(v0, v1), _mm256_add_ps(v2, v3)));
}
#endif

inline float dot(const std::uint16_t* a, const float* b, int n) {
  int i = 0;
  float acc = 0.f;
#ifdef VITRAIL_HAVE_F16C
  __m256 v = _mm256_setzero_ps();
  for (; i + 8 <= n; i += 8)
    v = _mm256_fmadd_ps(_mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(a + i))),
                        _mm256_loadu_ps(b + i), v);
  acc = hsum(v);
#endif
  for (; i < n; ++i) acc += fromHalf(a[i]) * b[i];
  return acc;
}

// Dot of an 8-bit code row with a window of nvec·8 floats (the window's tail past ν is zero, so
// the bytes read past the row's end, from the next row or the buffer's slack, add nothing).
inline float dotCodes(const std::uint8_t* a, const float* b, int nvec) {
#ifdef VITRAIL_HAVE_F16C
  __m256 v0 = _mm256_setzero_ps(), v1 = v0;
  int i = 0;
  const auto load = [&](int k) {
    return _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(a + 8 * k))));
  };
  for (; i + 2 <= nvec; i += 2) {
    v0 = _mm256_fmadd_ps(load(i), _mm256_loadu_ps(b + 8 * i), v0);
    v1 = _mm256_fmadd_ps(load(i + 1), _mm256_loadu_ps(b + 8 * i + 8), v1);
  }
  if (i < nvec) v0 = _mm256_fmadd_ps(load(i), _mm256_loadu_ps(b + 8 * i), v0);
  return hsum(_mm256_add_ps(v0, v1));
#else
  float acc = 0.f;
  for (int i = 0; i < nvec * 8; ++i) acc += float(a[i]) * b[i];
  return acc;
#endif
}

#ifdef VITRAIL_HAVE_F16C
inline __m256 loadWeights(const float* a) { return _mm256_loadu_ps(a); }
inline __m256 loadWeights(const std::uint16_t* a) { return loadHalf(a); }
inline __m256 loadWeights(const std::uint8_t* a) {
  return _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(a))));
}
// Dot of a row with a window held in NV registers (loaded once for all the rows of an anchor).
template <int NV, class W>
inline float dotWindow(const W* a, const __m256* win) {
  __m256 acc0 = _mm256_setzero_ps(), acc1 = acc0;
  for (int i = 0; i + 1 < NV; i += 2) {
    acc0 = _mm256_fmadd_ps(loadWeights(a + 8 * i), win[i], acc0);
    acc1 = _mm256_fmadd_ps(loadWeights(a + 8 * i + 8), win[i + 1], acc1);
  }
  if (NV % 2) acc0 = _mm256_fmadd_ps(loadWeights(a + 8 * (NV - 1)), win[NV - 1], acc0);
  return hsum(_mm256_add_ps(acc0, acc1));
}
#endif

// Dot of a row with a window, both `n` floats long (n a multiple of 8 takes the SIMD kernel).
template <class W>
inline float rowDot(const W* row, const float* window, int n) {
#ifdef VITRAIL_HAVE_F16C
  if (n % 8 == 0) return dotPadded(row, window, n);
#endif
  return dot(row, window, n);
}

// ---- rows against a gathered window -----------------------------------------------------------

// A p×p block of a plane (row stride `stride`) as p² contiguous floats, zero to `q` (≥ p²). Inline
// vector copies: this runs once per anchor, as often as once per pixel, and a memcpy call per
// window row cost more than the rows' dots.
inline void gatherWindow(const float* topLeft, std::size_t stride, int p, int q, float* dst) {
  for (int i = 0; i < p; ++i) {
    const float* src = topLeft + i * stride;
    float* out = dst + i * p;
    int j = 0;
#ifdef VITRAIL_HAVE_F16C
    for (; j + 8 <= p; j += 8) _mm256_storeu_ps(out + j, _mm256_loadu_ps(src + j));
#endif
    for (; j < p; ++j) out[j] = src[j];
  }
  for (int k = p * p; k < q; ++k) dst[k] = 0.f;
}

#ifdef VITRAIL_HAVE_F16C
// The first r (0..8) lanes of a vector, as a maskload mask.
inline __m256i firstLanes(int r) {
  alignas(32) static const std::int32_t bits[16] = {-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0};
  return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(bits + 8 - r));
}
// Lane sums of a·b, n floats each: a may end anywhere (its last partial vector is loaded masked,
// nothing past a[n - 1] is touched), b is read in whole vectors (its tail past n is never used).
inline __m256 dotLanes(const float* a, const float* b, int n) {
  __m256 v0 = _mm256_setzero_ps(), v1 = v0;
  int i = 0;
  for (; i + 16 <= n; i += 16) {
    v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), v0);
    v1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 8), _mm256_loadu_ps(b + i + 8), v1);
  }
  if (i + 8 <= n) {
    v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), v0);
    i += 8;
  }
  if (i < n) v1 = _mm256_fmadd_ps(_mm256_maskload_ps(a + i, firstLanes(n - i)), _mm256_loadu_ps(b + i), v1);
  return _mm256_add_ps(v0, v1);
}

// Lane sums of a·window, the window held in NV registers (loaded once for all the rows that read
// it); a is n = 8 (NV − 1) + r floats with r < 8 when Partial (its last vector loaded under
// `lastMask` = firstLanes(r)), else 8 NV.
template <int NV, bool Partial>
inline __m256 dotLanesWindow(const float* a, const __m256* win, __m256i lastMask) {
  constexpr int full = Partial ? NV - 1 : NV;
  __m256 v0 = _mm256_setzero_ps(), v1 = v0;
  for (int i = 0; i + 1 < full; i += 2) {
    v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + 8 * i), win[i], v0);
    v1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + 8 * i + 8), win[i + 1], v1);
  }
  if constexpr (full % 2 == 1) v0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + 8 * (full - 1)), win[full - 1], v0);
  if constexpr (Partial) v1 = _mm256_fmadd_ps(_mm256_maskload_ps(a + 8 * full, lastMask), win[full], v1);
  return _mm256_add_ps(v0, v1);
}
#endif

// a·b over n floats; b readable to whole 8-float vectors, a only to n.
inline float dotRow(const float* a, const float* b, int n) {
#ifdef VITRAIL_HAVE_F16C
  return hsum(dotLanes(a, b, n));
#else
  return dot(a, b, n);
#endif
}

}  // namespace vitrail::relight_kernels
