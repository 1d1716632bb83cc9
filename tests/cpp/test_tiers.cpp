// Model tiers (tiers/tiers.h), the LOD pyramid (relight/lod.h) and the prepared relighting paths
// (relight/prepared.h), each against relight() or an exact property of its construction.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "vitrail/relight/lod.h"
#include "vitrail/tiers/tiers.h"
#include "vitrail/relight/prepared.h"
#include "vitrail/relight/relight.h"
#include "vitrail/simulate/glass.h"
#include "vitrail/simulate/patterns.h"

using namespace vitrail;

namespace {

std::shared_ptr<AtomSet> randomAtoms(int K, int wd, std::mt19937& rng) {
  auto a = std::make_shared<AtomSet>();
  a->count = K;
  a->window = wd;
  a->atoms.resize(std::size_t(K) * wd * wd);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (int k = 0; k < K; ++k) {
    float s = 0;
    for (int i = 0; i < wd * wd; ++i) s += (a->atoms[std::size_t(k) * wd * wd + i] = u(rng) < 0.6f ? u(rng) : 0.f);
    for (int i = 0; i < wd * wd; ++i) a->atoms[std::size_t(k) * wd * wd + i] /= std::max(s, 1e-3f);
    if (s == 0) a->atoms[std::size_t(k) * wd * wd] = 1.f;
  }
  return a;
}

Ltm randomCoded(const BandGeometry& g, int C, Coupling cp, int K, int wd, std::mt19937& rng) {
  auto atoms = randomAtoms(K, wd, rng);
  const int S = cp == Coupling::Coupled ? C : 1, o = (g.window() - wd) / 2;
  const std::size_t rows = std::size_t(g.cameraPixels()) * C * S;
  std::vector<std::uint64_t> starts{0};
  std::vector<CodeTerm> terms;
  std::uniform_int_distribution<int> nt(0, 5), atom(0, K - 1), sh(-o, o);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (std::size_t r = 0; r < rows; ++r) {
    const int n = nt(rng);
    for (int t = 0; t < n; ++t)
      terms.push_back(CodeTerm{std::uint16_t(atom(rng)), std::int8_t(sh(rng)), std::int8_t(sh(rng)), u(rng)});
    starts.push_back(terms.size());
  }
  return Ltm::fromCodes(g, C, atoms, std::move(starts), std::move(terms), cp);
}

Image randomLight(const BandGeometry& g, int C, std::mt19937& rng) {
  Image l(g.light().height, g.light().width, C);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (float& v : l.pixels()) v = u(rng);
  return l;
}

// Σ |w| ℓ of every output value: the scale that bounds a float16 weight error (2^-11 relative).
Image absRelight(const Ltm& t, const Image& light) {
  Ltm a = t.decode();
  Ltm b = Ltm::zeros(a.geometry(), a.channels(), a.coupling());
  for (std::size_t i = 0; i < a.band().size(); ++i) b.weights(0, 0, 0)[i] = std::abs(a.band()[i]);
  return relight(b, light.view());
}

double maxAbsDiff(const Image& a, const Image& b) {
  double m = 0;
  for (std::size_t i = 0; i < a.pixels().size(); ++i) m = std::max(m, double(std::abs(a.pixels()[i] - b.pixels()[i])));
  return m;
}

}  // namespace

TEST(PreparedRelight, EveryExactPathMatchesRelight) {
  std::mt19937 rng(7);
  const BandGeometry geoms[] = {
      BandGeometry({24, 16}, {12, 8}, 7),
      BandGeometry({9, 7}, {5, 11}, 5),
      // Windows whose anchor falls off the light plane take the cell-by-cell route.
      BandGeometry({10, 10}, {8, 8}, 5, Affine2{{0.9, 0.1, -1.5, -0.05, 0.8, 0.7}}),
  };
  for (const BandGeometry& g : geoms)
    for (Coupling cp : {Coupling::PerChannel, Coupling::Coupled})
      for (int Cl : {1, 3}) {
        const Ltm t = randomCoded(g, 3, cp, 6, 3, rng);
        const Image light = randomLight(g, Cl, rng);
        const Image ref = relight(t, light.view(), 1);
        const Image scale = absRelight(t, light);
        double top = 0;
        for (float v : scale.pixels()) top = std::max(top, double(v));
        for (RelightPath p : {RelightPath::Codes, RelightPath::Band, RelightPath::Planes})
          for (RelightPrecision q : {RelightPrecision::Float32, RelightPrecision::Float16}) {
            PreparedRelightOptions o;
            o.path = p;
            o.precision = q;
            o.threads = 2;
            const PreparedRelighter r(t, o);
            ASSERT_EQ(r.path(), p);
            const Image y = r.relight(light.view());
            const bool half = q == RelightPrecision::Float16 && p == RelightPath::Band;
            for (std::size_t i = 0; i < y.pixels().size(); ++i) {
              // float32: rounding of the summation order; float16: 2^-11 per weight, bounded by Σ|w|ℓ.
              const double bound = half ? std::ldexp(1.0, -11) * scale.pixels()[i] + 1e-6 * top : 1e-5 * top;
              ASSERT_NEAR(y.pixels()[i], ref.pixels()[i], bound) << g.describe() << " path " << relightPathName(p) << " at " << i;
            }
          }
        // Banded LTMs: band and codes paths.
        const Ltm banded = t.decode();
        PreparedRelightOptions o;
        o.path = RelightPath::Band;
        o.precision = RelightPrecision::Float32;  // exact (the default is Float16)
        EXPECT_LT(maxAbsDiff(PreparedRelighter(banded, o).relight(light.view()), ref), 1e-5 * top);
      }
}

TEST(PreparedRelight, BasisWithinItsToleranceAndExactAtFullRank) {
  std::mt19937 rng(3);
  const BandGeometry g({32, 32}, {16, 16}, 7);
  const Ltm t = randomCoded(g, 1, Coupling::PerChannel, 12, 5, rng);
  const Image light = randomLight(g, 1, rng);
  const Image ref = relight(t, light.view());
  PreparedRelightOptions o;
  o.path = RelightPath::Basis;
  o.basisTolerance = 1e-7;  // needs every direction: exact
  o.precision = RelightPrecision::Float32;
  const PreparedRelighter full(t, o);
  EXPECT_EQ(full.basisRank(), g.nu());
  double top = 0;
  for (float v : ref.pixels()) top = std::max(top, double(std::abs(v)));
  EXPECT_LT(maxAbsDiff(full.relight(light.view()), ref), 1e-4 * top);
  o.basisTolerance = 0.2;
  const PreparedRelighter lossy(t, o);
  EXPECT_LT(lossy.basisRank(), g.nu());
  EXPECT_LE(lossy.basisError(), 0.2);
  EXPECT_EQ(lossy.basisRank() % 8, 0);  // whole 8-float vectors
  // Without a tolerance the lossy path is refused, and planes need codes.
  o.basisTolerance = 0;
  EXPECT_THROW(PreparedRelighter(t, o), InvalidArgument);
  o.path = RelightPath::Planes;
  EXPECT_THROW(PreparedRelighter(t.decode(), o), InvalidArgument);
  // A light of the wrong size is refused with its size.
  const PreparedRelighter r(t);
  Image bad(8, 8, 1);
  EXPECT_THROW(r.relight(bad.view()), InvalidArgument);
}

TEST(Lod, CoarseRelightIsTheBoxFilteredFineRelightUnderBlockConstantLight) {
  std::mt19937 rng(11);
  for (const BandGeometry& g : {BandGeometry({32, 24}, {16, 12}, 7), BandGeometry({15, 13}, {9, 7}, 5)}) {
    const Ltm t = randomCoded(g, 3, Coupling::PerChannel, 5, 3, rng);
    const Ltm c = coarsen(t);
    EXPECT_EQ(c.geometry().camera().width, (g.camera().width + 1) / 2);
    EXPECT_EQ(c.geometry().light().height, (g.light().height + 1) / 2);
    // Light constant on 2×2 light blocks: T' ℓ' = A T ℓ exactly (A = the 2×2 camera mean).
    const Image coarseLight = randomLight(c.geometry(), 3, rng);
    Image fineLight(g.light().height, g.light().width, 3);
    for (int v = 0; v < g.light().height; ++v)
      for (int u = 0; u < g.light().width; ++u)
        for (int ch = 0; ch < 3; ++ch) fineLight.at(v, u, ch) = coarseLight.at(v / 2, u / 2, ch);
    EXPECT_LT(maxAbsDiff(poolLight(fineLight.view(), 1), coarseLight), 1e-6);
    const Image fine = relight(t, fineLight.view());
    const Image coarse = relight(c, coarseLight.view());
    for (int Y = 0; Y < c.geometry().camera().height; ++Y)
      for (int X = 0; X < c.geometry().camera().width; ++X)
        for (int ch = 0; ch < 3; ++ch) {
          double s = 0;
          int n = 0;
          for (int y = 2 * Y; y < std::min(2 * Y + 2, g.camera().height); ++y)
            for (int x = 2 * X; x < std::min(2 * X + 2, g.camera().width); ++x, ++n) s += fine.at(y, x, ch);
          ASSERT_NEAR(coarse.at(Y, X, ch), s / n, 1e-4) << g.describe() << " at " << X << ", " << Y;
        }
  }
}

TEST(Lod, OneLevelIsThePyramidsLevel) {
  // lodLevel (Ltm.level) builds level k alone: the same bits as the pyramid's level k.
  std::mt19937 rng(12);
  const BandGeometry g({40, 36}, {20, 18}, 7);
  const Ltm t = randomCoded(g, 3, Coupling::PerChannel, 5, 3, rng);
  LodOptions o;
  o.levels = 3;
  const LodPyramid p = LodPyramid::build(t, o);
  for (int k = 0; k < p.levels(); ++k) {
    const Ltm l = lodLevel(t, k);
    EXPECT_TRUE(l.geometry() == p.level(k).geometry()) << k;
    EXPECT_EQ(l.kind(), p.level(k).kind()) << k;
    EXPECT_EQ(l.decode().band(), p.level(k).decode().band()) << k;
    EXPECT_TRUE(l.metadata() == p.level(k).metadata()) << k;
  }
  EXPECT_EQ(lodLevel(t, 0).kind(), LtmKind::Coded);  // level 0 is a copy, not decoded
  EXPECT_THROW(lodLevel(t, -1), InvalidArgument);
}

TEST(Lod, LevelChoiceFollowsTheFootprint) {
  EXPECT_EQ(chooseLevel(2.0, 4), 0);
  EXPECT_EQ(chooseLevel(1.0, 4), 0);
  EXPECT_EQ(chooseLevel(0.5, 4), 1);
  EXPECT_EQ(chooseLevel(0.3, 4), 1);
  EXPECT_EQ(chooseLevel(0.25, 4), 2);
  EXPECT_EQ(chooseLevel(1e-3, 4), 3);
  EXPECT_EQ(chooseLevel(0.3, 4, 0), 0);  // manual override
  EXPECT_THROW(chooseLevel(0.3, 4, 4), OutOfRange);
  EXPECT_THROW(chooseLevel(0.0, 4), InvalidArgument);
  EXPECT_THROW(chooseLevel(std::nan(""), 4), InvalidArgument);
}

TEST(Tiers, ChooserPicksTheModelEachGlassNeeds) {
  const BandGeometry g({48, 48}, {24, 24}, 7);
  GlassLayout layout;
  layout.paintFraction = 0;
  layout.seed = 5;
  const ImageStack lights = makePatterns(PatternKind::Gaussian, 6, g.light(), 1, 9);
  TierOptions o;
  o.minSnrDb = 30;
  o.tileSize = 16;
  const SimulatedGlass clear = simulateGlass(g, 3, GlassMaterial::clear(), layout);
  const TierReport rc = chooseTiers(clear.ltm, lights.view(), o);
  EXPECT_EQ(rc.counts()[0], rc.tilesX * rc.tilesY) << rc.describe();
  const SimulatedGlass homo = simulateGlass(g, 3, GlassMaterial::homogeneous(), layout);
  const TierReport rh = chooseTiers(homo.ltm, lights.view(), o);
  EXPECT_EQ(rh.counts()[1], rh.tilesX * rh.tilesY) << rh.describe();
  EXPECT_LT(rh.chosenBytes, rh.referenceBytes / 10);
  // The fitted tiers relight the glass they were made for to float precision.
  std::mt19937 rng(1);
  const Image l = randomLight(g, 3, rng);
  const Image yc = relight(clear.ltm, l.view()), yh = relight(homo.ltm, l.view());
  EXPECT_LT(maxAbsDiff(relight(fitTransmittance(clear.ltm), l.view()), yc), 1e-5);
  EXPECT_LT(maxAbsDiff(relight(fitHomogeneous(homo.ltm), l.view()), yh), 1e-4);
  // Bad held-out lights are refused with what was expected.
  const ImageStack wrong(2, 5, 5, 1);
  EXPECT_THROW(chooseTiers(clear.ltm, wrong.view(), o), InvalidArgument);
}
