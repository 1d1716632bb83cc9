// relight / relightStack (eq. 1, y = T l) against a naive sum written from docs/conventions.md.
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <random>
#include <vector>

#include "vitrail/relight/relight.h"

using namespace vitrail;

namespace {

// floor of the mapped centre, straight from docs/conventions.md (no library geometry calls).
std::pair<long, long> anchorOf(const BandGeometry& g, int x, int y) {
  if (!g.hasAffine())
    return {((2L * x + 1) * g.light().width) / (2L * g.camera().width),
            ((2L * y + 1) * g.light().height) / (2L * g.camera().height)};
  const auto m = g.mapping().m;
  const double cx = x + 0.5, cy = y + 0.5;
  return {long(std::floor(m[0] * cx + m[1] * cy + m[2])), long(std::floor(m[3] * cx + m[4] * cy + m[5]))};
}

// Random non-negative band with structural zeros at 0 (decided independently of cellInside).
Ltm randomLtm(const BandGeometry& g, int C, Coupling cp, std::mt19937& rng) {
  Ltm t = Ltm::zeros(g, C, cp);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  const int w = g.window(), h = w / 2;
  for (int y = 0; y < g.camera().height; ++y)
    for (int x = 0; x < g.camera().width; ++x) {
      const auto [ax, ay] = anchorOf(g, x, y);
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < t.slots(); ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j) {
              const long lu = ax - h + j, lv = ay - h + i;
              const bool in = lu >= 0 && lv >= 0 && lu < g.light().width && lv < g.light().height;
              t.weights(x, y, c)[(s * w + i) * w + j] = in ? u(rng) : 0.f;
            }
    }
  return t;
}

Image randomLight(const BandGeometry& g, int C, std::mt19937& rng) {
  Image l(g.light().height, g.light().width, C);
  std::normal_distribution<float> n(0.f, 1.f);
  for (float& v : l.pixels()) v = n(rng);
  return l;
}

// y[n, c] = sum_{s, i, j} w[n, c, s, i, j] * l[cell(i, j), source(c, s)] in double, plus the
// sum of absolute terms (the scale of float rounding).
void naiveRelight(const Ltm& t, const Image& l, std::vector<double>& y, std::vector<double>& scale) {
  const BandGeometry& g = t.geometry();
  const int w = g.window(), h = w / 2, C = t.channels(), S = t.slots();
  y.assign(std::size_t(g.cameraPixels()) * C, 0.0);
  scale = y;
  for (int py = 0; py < g.camera().height; ++py)
    for (int px = 0; px < g.camera().width; ++px) {
      const auto [ax, ay] = anchorOf(g, px, py);
      for (int c = 0; c < C; ++c)
        for (int s = 0; s < S; ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j) {
              const long lu = ax - h + j, lv = ay - h + i;
              if (lu < 0 || lv < 0 || lu >= g.light().width || lv >= g.light().height) continue;
              const int src = l.channels() == 1 ? 0 : (S == 1 ? c : s);
              const double term = double(t.weights(px, py, c)[(s * w + i) * w + j]) * l.at(int(lv), int(lu), src);
              const std::size_t k = (std::size_t(py) * g.camera().width + px) * C + c;
              y[k] += term;
              scale[k] += std::abs(term);
            }
    }
}

void expectMatchesNaive(const Ltm& t, const Image& l, const Image& out, const std::string& what) {
  std::vector<double> ref, scale;
  naiveRelight(t, l, ref, scale);
  ASSERT_EQ(out.pixels().size(), ref.size()) << what;
  for (std::size_t k = 0; k < ref.size(); ++k)
    ASSERT_NEAR(out.pixels()[k], ref[k], 2e-6 * scale[k] + 1e-30) << what << " index " << k;
}

std::vector<BandGeometry> geometries() {
  return {BandGeometry({12, 8}, {6, 4}, 3),
          BandGeometry({7, 5}, {3, 11}, 3),
          BandGeometry({4, 3}, {10, 9}, 5),
          BandGeometry({6, 5}, {6, 5}, 3),
          BandGeometry({9, 7}, {5, 4}, 1),
          BandGeometry({5, 4}, {3, 2}, 7),
          BandGeometry({8, 6}, {8, 6}, 3, Affine2{{1, 0, -2.5, 0, 1, 1.75}}),
          BandGeometry({10, 8}, {7, 6}, 5, Affine2{{0.5, 0.25, 0.125, -0.125, 0.75, 0.5}}),
          // Anchors off the plane on both sides, some windows partly on it.
          BandGeometry({6, 6}, {5, 5}, 3, Affine2{{1, 0, -4, 0, 1, 3}}),
          // Far off the plane: every window is structural zeros.
          BandGeometry({3, 3}, {4, 4}, 5, Affine2{{1, 0, 1e9, 0, 1, -1e9}})};
}

}  // namespace

TEST(Relight, MatchesNaiveSumOnEveryGeometry) {
  std::mt19937 rng(1);
  for (const BandGeometry& g : geometries())
    for (int C : {1, 3}) {
      const Ltm t = randomLtm(g, C, Coupling::PerChannel, rng);
      const Image l = randomLight(g, C, rng);
      expectMatchesNaive(t, l, relight(t, l.view()), g.describe());
      // Grey light on a colour LTM.
      const Image grey = randomLight(g, 1, rng);
      expectMatchesNaive(t, grey, relight(t, grey.view()), g.describe() + " grey");
    }
}

TEST(Relight, CoupledMatchesNaiveSum) {
  std::mt19937 rng(2);
  for (const BandGeometry& g : geometries()) {
    const Ltm t = randomLtm(g, 3, Coupling::Coupled, rng);
    const Image l = randomLight(g, 3, rng);
    expectMatchesNaive(t, l, relight(t, l.view()), g.describe() + " coupled");
    const Image grey = randomLight(g, 1, rng);
    expectMatchesNaive(t, grey, relight(t, grey.view()), g.describe() + " coupled grey");
  }
}

TEST(Relight, OffPlaneWindowsGiveZero) {
  std::mt19937 rng(3);
  const BandGeometry g({3, 3}, {4, 4}, 5, Affine2{{1, 0, 1e9, 0, 1, -1e9}});
  const Ltm t = randomLtm(g, 3, Coupling::PerChannel, rng);
  EXPECT_EQ(t.nonZeros(), 0);
  const Image out = relight(t, randomLight(g, 3, rng).view());
  for (float v : out.pixels()) EXPECT_EQ(v, 0.f);
}

TEST(Relight, NeverReadsLightThroughStructuralZeros) {
  // Weights written on structural zeros through weights() (bypassing fromBand's check) must not
  // pull in light from outside the plane: relight only sums on-plane cells.
  std::mt19937 rng(4);
  for (const BandGeometry& g : {BandGeometry({6, 5}, {6, 5}, 5), BandGeometry({6, 6}, {5, 5}, 3, Affine2{{1, 0, -4, 0, 1, 3}})}) {
    const Ltm clean = randomLtm(g, 1, Coupling::PerChannel, rng);
    Ltm dirty = clean;
    float* w0 = dirty.weights(0, 0, 0);
    for (std::size_t k = 0; k < dirty.band().size(); ++k)
      if (w0[k] == 0.f) w0[k] = 100.f;
    const Image l = randomLight(g, 1, rng);
    const Image a = relight(clean, l.view()), b = relight(dirty, l.view());
    EXPECT_EQ(a.pixels(), b.pixels()) << g.describe();
  }
}

TEST(Relight, IsLinearInTheLight) {
  std::mt19937 rng(5);
  const BandGeometry g({9, 7}, {5, 6}, 3);
  const Ltm t = randomLtm(g, 3, Coupling::PerChannel, rng);
  const Image l1 = randomLight(g, 3, rng), l2 = randomLight(g, 3, rng);
  Image mix(l1.height(), l1.width(), 3);
  const float a = 0.5f, b = -2.f;  // exact in float: the mixed light has no rounding
  for (std::size_t k = 0; k < mix.pixels().size(); ++k) mix.pixels()[k] = a * l1.pixels()[k] + b * l2.pixels()[k];
  const Image y1 = relight(t, l1.view()), y2 = relight(t, l2.view()), ym = relight(t, mix.view());
  std::vector<double> r1, s1, r2, s2;
  naiveRelight(t, l1, r1, s1);
  naiveRelight(t, l2, r2, s2);
  for (std::size_t k = 0; k < ym.pixels().size(); ++k)
    EXPECT_NEAR(ym.pixels()[k], a * y1.pixels()[k] + b * y2.pixels()[k], 6e-6 * (std::abs(a) * s1[k] + std::abs(b) * s2[k]));
}

TEST(Relight, ThreadsGiveBitIdenticalResults) {
  std::mt19937 rng(6);
  const BandGeometry g({48, 40}, {17, 23}, 5);
  const Ltm t = randomLtm(g, 3, Coupling::PerChannel, rng);
  const Image l = randomLight(g, 3, rng);
  const Image ref = relight(t, l.view(), 1);
  for (int threads : {2, 3, 0}) EXPECT_EQ(relight(t, l.view(), threads).pixels(), ref.pixels()) << threads;
}

TEST(Relight, WritesIntoOutAndStackEqualsFrames) {
  std::mt19937 rng(7);
  const BandGeometry g({7, 5}, {3, 11}, 3);
  const Ltm t = randomLtm(g, 3, Coupling::PerChannel, rng);
  ImageStack lights(4, 11, 3, 3);
  std::normal_distribution<float> n(0.f, 1.f);
  for (float& v : lights.pixels()) v = n(rng);
  const ImageStack out = relightStack(t, lights.view(), 2);
  ASSERT_EQ(out.count(), 4);
  ASSERT_EQ(out.height(), 5);
  ASSERT_EQ(out.width(), 7);
  ASSERT_EQ(out.channels(), 3);
  for (int p = 0; p < 4; ++p) {
    Image frame(5, 7, 3, -1.f);  // pre-filled: relight must overwrite every value
    relight(t, lights.view().frame(p), frame.view(), 1);
    for (std::size_t k = 0; k < frame.pixels().size(); ++k)
      ASSERT_EQ(out.data()[p * out.view().frameStride() + k], frame.pixels()[k]) << "frame " << p;
  }
  EXPECT_EQ(relightStack(t, ConstStackView(nullptr, 0, 11, 3, 3)).count(), 0);
}

// Coded rows whose dictionary leaves cells to no atom (a border ring, a hole mid-row, a lone far
// cell of one atom): the register kernels read atoms and windows on the support only, and must
// equal the naive sum over the decoded band, on one thread and several, per-channel and coupled.
TEST(Relight, CodedRowsOnADictionarysSupportMatchNaiveSum) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (const Coupling cp : {Coupling::PerChannel, Coupling::Coupled}) {
    const int wd = 9, K = 12, C = 3;
    const BandGeometry g({41, 29}, {13, 10}, wd);
    auto atoms = std::make_shared<AtomSet>();
    atoms->count = K;
    atoms->window = wd;
    atoms->atoms.assign(std::size_t(K) * wd * wd, 0.f);
    for (int k = 0; k < K; ++k)
      for (int i = 1; i < wd - 1; ++i)
        for (int j = 1; j < wd - 1; ++j)
          if (!(i == 4 && j == 3)) atoms->atoms[(std::size_t(k) * wd + i) * wd + j] = u(rng);
    atoms->atoms[(std::size_t(5) * wd + 0) * wd + wd - 1] = 0.5f;  // one atom reaches a corner
    const int S = cp == Coupling::Coupled ? C : 1;
    const std::size_t rows = std::size_t(g.cameraPixels()) * C * S;
    std::vector<std::uint64_t> rowStart{0};
    std::vector<CodeTerm> terms;
    for (std::size_t r = 0; r < rows; ++r) {
      for (int e = 0, n = int(rng() % 7); e < n; ++e) {
        CodeTerm t;
        t.atom = std::uint16_t(rng() % K);
        t.weight = u(rng);
        terms.push_back(t);
      }
      rowStart.push_back(terms.size());
    }
    const Ltm coded = Ltm::fromCodes(g, C, atoms, rowStart, terms, cp);
    const Image l = randomLight(g, C, rng);
    const Image out = relight(coded, l.view(), 1);
    expectMatchesNaive(coded.decode(), l, out, cp == Coupling::Coupled ? "coupled" : "per channel");
    EXPECT_EQ(relight(coded, l.view(), 0).pixels(), out.pixels());
  }
}

TEST(Relight, RejectsMismatchedShapes) {
  const BandGeometry g({7, 5}, {3, 11}, 3);
  const Ltm t = Ltm::zeros(g, 3);
  auto expectMessage = [](auto&& fn, const std::string& needle) {
    try {
      fn();
      ADD_FAILURE() << "no throw, expected " << needle;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  Image wrongSize(11, 4, 3), wrongHeight(10, 3, 3), twoChannels(11, 3, 2), ok(11, 3, 3);
  expectMessage([&] { relight(t, wrongSize.view()); }, "light is 4x11 but the LTM's light plane is 3x11");
  expectMessage([&] { relight(t, wrongHeight.view()); }, "3x10");
  expectMessage([&] { relight(t, twoChannels.view()); }, "light has 2 channel(s); expected 3 or 1");
  Image badOut(5, 7, 1), badOut2(5, 6, 3);
  expectMessage([&] { relight(t, ok.view(), badOut.view()); }, "output is 7x5x1, expected 7x5x3");
  expectMessage([&] { relight(t, ok.view(), badOut2.view()); }, "output is 6x5x3");
  ImageStack badStack(2, 11, 4, 3);
  EXPECT_THROW(relightStack(t, badStack.view()), InvalidArgument);
  EXPECT_THROW(relight(t, ok.view(), -1), InvalidArgument);
}
