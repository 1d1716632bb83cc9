// SPDX-License-Identifier: Apache-2.0
#include "vitrail/simulate/patterns.h"

#include <numeric>
#include <vector>

#include "vitrail/model/parallel.h"
#include "vitrail/simulate/noise.h"

namespace vitrail {

const char* patternKindName(PatternKind kind) {
  switch (kind) {
    case PatternKind::Gaussian: return "gaussian";
    case PatternKind::Uniform: return "uniform";
    case PatternKind::Bernoulli: return "bernoulli";
    case PatternKind::Hadamard: return "hadamard";
  }
  return "unknown";
}

std::int64_t hadamardOrder(std::int64_t lightPixels) {
  require(lightPixels >= 1, "hadamardOrder: lightPixels must be >= 1, got ", lightPixels);
  require(lightPixels <= (std::int64_t(1) << 31), "hadamardOrder: ", lightPixels,
          " light pixels need a Hadamard order above 2^31");
  std::int64_t n = 1;
  while (n < lightPixels) n <<= 1;
  return n;
}

namespace {

// Seeded Fisher–Yates shuffle of `v` (one CounterRng stream per use: reproducible).
void shuffle(std::vector<std::uint32_t>& v, CounterRng& rng) {
  for (std::size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[rng.below(i)]);
}

}  // namespace

ImageStack makePatterns(PatternKind kind, int count, Size2 light, int channels, std::uint64_t seed,
                        bool independentChannels, int threads) {
  require(count >= 1, "make_patterns: count must be >= 1, got ", count);
  require(light.width >= 1 && light.height >= 1, "make_patterns: light size must be positive, got ",
          light.width, "x", light.height);
  require(channels >= 1, "make_patterns: channels must be >= 1, got ", channels);
  require(kind == PatternKind::Gaussian || kind == PatternKind::Uniform || kind == PatternKind::Bernoulli ||
              kind == PatternKind::Hadamard,
          "make_patterns: unknown pattern kind ", int(kind));
  const std::int64_t M = light.area();
  const int C = channels;
  const int drawn = independentChannels ? C : 1;  // distinct channel draws
  ImageStack out(count, light.height, light.width, C);
  float* data = out.data();

  if (kind == PatternKind::Hadamard) {
    const std::int64_t n = hadamardOrder(M);
    require(count <= n, "make_patterns: hadamard needs count <= the Hadamard order ", n, " (the next power of two >= ",
            M, " light pixels), got count = ", count);
    // Per drawn channel: a row ordering (rows 1..n-1, then the all-ones row 0) and a column permutation.
    std::vector<std::vector<std::uint32_t>> rows(drawn), cols(drawn);
    for (int d = 0; d < drawn; ++d) {
      CounterRng rng(seed, std::uint64_t(RandomStream::PatternPerm), std::uint64_t(d));
      rows[d].resize(std::size_t(n - 1));
      std::iota(rows[d].begin(), rows[d].end(), 1u);
      shuffle(rows[d], rng);
      rows[d].push_back(0u);
      cols[d].resize(std::size_t(n));
      std::iota(cols[d].begin(), cols[d].end(), 0u);
      shuffle(cols[d], rng);
    }
    parallelFor(0, count, threads, [&](std::int64_t p, int) {
      float* f = data + p * M * C;
      for (int d = 0; d < drawn; ++d) {
        const std::uint32_t r = rows[d][std::size_t(p)];
        for (std::int64_t m = 0; m < M; ++m) {
          // (1 + H_rc) / 2 with H_rc = (-1)^popcount(r & c).
          const float v = (__builtin_popcount(r & cols[d][std::size_t(m)]) & 1) ? 0.f : 1.f;
          if (independentChannels)
            f[m * C + d] = v;
          else
            for (int c = 0; c < C; ++c) f[m * C + c] = v;
        }
      }
    });
    return out;
  }

  parallelFor(0, count, threads, [&](std::int64_t p, int) {
    float* f = data + p * M * C;
    for (std::int64_t m = 0; m < M; ++m)
      for (int d = 0; d < drawn; ++d) {
        // One generator per element: the value depends on (seed, p, m, d) only.
        CounterRng rng(seed, std::uint64_t(RandomStream::Patterns), (std::uint64_t(p) * M + m) * drawn + d);
        float v = 0.f;
        switch (kind) {
          case PatternKind::Gaussian: v = float(rng.normal()); break;
          case PatternKind::Uniform: v = float(rng.uniform()); break;
          case PatternKind::Bernoulli: v = (rng.next() >> 63) ? 1.f : 0.f; break;
          case PatternKind::Hadamard: break;
        }
        if (independentChannels)
          f[m * C + d] = v;
        else
          for (int c = 0; c < C; ++c) f[m * C + c] = v;
      }
  });
  return out;
}

}  // namespace vitrail
