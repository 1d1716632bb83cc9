// Simulation part: procedural glass (glass.h), illumination ensembles (patterns.h), noise (noise.h).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <set>
#include <string>
#include <vector>

#include "vitrail/relight/relight.h"
#include "vitrail/simulate/glass.h"
#include "vitrail/simulate/noise.h"
#include "vitrail/simulate/patterns.h"

using namespace vitrail;

namespace {

const BandGeometry kGeom({64, 64}, {32, 32}, 9);

SimulatedGlass slab(const GlassMaterial& m = GlassMaterial::heterogeneous(), std::uint64_t seed = 1,
                    GlassLayout lay = {}, const BandGeometry& g = kGeom, int channels = 3) {
  lay.seed = seed;
  return simulateGlass(g, channels, m, lay);
}

int label(const SimulatedGlass& s, int x, int y) { return int(s.labels.at(y, x, 0)); }

// PSF centre (light coordinates) of pixel (x, y): light position plus shift.
std::array<double, 2> centre(const SimulatedGlass& s, int x, int y) {
  const auto uv = s.ltm.geometry().lightPosition(x, y);
  return {uv[0] + s.shifts.at(y, x, 0), uv[1] + s.shifts.at(y, x, 1)};
}

// Light-plane centre of window cell (i, j) of pixel (x, y).
std::array<double, 2> cellCentre(const BandGeometry& g, int x, int y, int i, int j) {
  const Anchor a = g.anchor(x, y);
  return {a.x - g.halfWindow() + j + 0.5, a.y - g.halfWindow() + i + 0.5};
}

// Centroid of the PSF of (x, y), channel c, in light coordinates.
std::array<double, 2> centroid(const SimulatedGlass& s, int x, int y, int c) {
  const BandGeometry& g = s.ltm.geometry();
  const float* wts = s.ltm.weights(x, y, c);
  double sx = 0, sy = 0, m = 0;
  for (int i = 0; i < g.window(); ++i)
    for (int j = 0; j < g.window(); ++j) {
      const double v = wts[i * g.window() + j];
      const auto cc = cellCentre(g, x, y, i, j);
      sx += v * cc[0];
      sy += v * cc[1];
      m += v;
    }
  return {sx / m, sy / m};
}

template <class F>
std::string thrownMessage(F&& f) {
  try {
    f();
  } catch (const InvalidArgument& e) {
    return e.what();
  }
  return "";
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Glass

TEST(SimGlass, ShapesAndMetadata) {
  const SimulatedGlass s = slab();
  EXPECT_EQ(s.ltm.channels(), 3);
  EXPECT_EQ(s.ltm.geometry(), kGeom);
  EXPECT_EQ(s.labels.height(), 64);
  EXPECT_EQ(s.labels.width(), 64);
  EXPECT_EQ(s.labels.channels(), 1);
  EXPECT_EQ(s.shifts.channels(), 2);
  EXPECT_EQ(s.transmittance.channels(), 3);
  EXPECT_EQ(std::get<std::string>(s.ltm.metadata().at("method")), "simulated-glass");
  // The heterogeneous default exhibits every class on a 64x64 slab of this seed.
  std::set<int> seen;
  for (float v : s.labels.pixels()) seen.insert(int(v));
  EXPECT_TRUE(seen.count(LabelGlass) && seen.count(LabelLead) && seen.count(LabelPaint) && seen.count(LabelBubble) &&
              seen.count(LabelCorrosion));
}

TEST(SimGlass, RowMassEqualsTransmittancePerChannel) {
  for (int channels : {1, 3}) {
    const SimulatedGlass s = slab(GlassMaterial::heterogeneous(), 3, {}, kGeom, channels);
    int lit = 0;
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 64; ++x)
        for (int c = 0; c < channels; ++c) {
          const float* w = s.ltm.weights(x, y, c);
          const double mass = std::accumulate(w, w + kGeom.nu(), 0.0);
          const double t = s.transmittance.at(y, x, c);
          ASSERT_NEAR(mass, t, 1e-6 * std::max(1.0, t)) << "pixel " << x << "," << y << " channel " << c;
          ASSERT_GE(t, 0.0);
          ASSERT_LE(t, 1.0);
          if (label(s, x, y) != LabelLead) {
            ASSERT_GT(t, 0.0);
            ++lit;
          }
        }
    EXPECT_GT(lit, 64 * 64 * channels / 2);
  }
}

TEST(SimGlass, ChannelsShareTheKernelShape) {
  const SimulatedGlass s = slab();
  for (int y = 0; y < 64; y += 3)
    for (int x = 0; x < 64; x += 3) {
      if (label(s, x, y) == LabelLead) continue;
      const float* r = s.ltm.weights(x, y, 0);
      const float* b = s.ltm.weights(x, y, 2);
      const double tr = s.transmittance.at(y, x, 0), tb = s.transmittance.at(y, x, 2);
      for (int k = 0; k < kGeom.nu(); ++k) ASSERT_NEAR(r[k] / tr, b[k] / tb, 1e-5);
    }
}

TEST(SimGlass, LeadPixelsAreExactlyZero) {
  const SimulatedGlass s = slab();
  int lead = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      if (label(s, x, y) != LabelLead) continue;
      ++lead;
      for (int c = 0; c < 3; ++c) {
        const float* w = s.ltm.weights(x, y, c);
        for (int k = 0; k < kGeom.nu(); ++k) ASSERT_EQ(w[k], 0.f);
        ASSERT_EQ(s.transmittance.at(y, x, c), 0.f);
      }
    }
  // Lead width 2 around panes of ~32 px: a few hundred pixels.
  EXPECT_GT(lead, 100);
  EXPECT_LT(lead, 64 * 64 / 3);
}

TEST(SimGlass, CompactSupportInsideWindowAndPlane) {
  GlassMaterial m;
  m.bubbleDensity = 20;  // plenty of displaced lobes to test too
  const BandGeometry g({48, 40}, {24, 20}, 9);  // plenty of border pixels with structural zeros
  const SimulatedGlass s = slab(m, 5, {}, g);
  const int w = g.window();
  for (int y = 0; y < 40; ++y)
    for (int x = 0; x < 48; ++x) {
      const auto c0 = centre(s, x, y);
      const Anchor a = g.anchor(x, y);
      for (int c = 0; c < 3; ++c) {
        const float* wt = s.ltm.weights(x, y, c);
        for (int i = 0; i < w; ++i)
          for (int j = 0; j < w; ++j) {
            if (wt[i * w + j] == 0.f) continue;
            ASSERT_TRUE(g.cellInside(a, i, j)) << "structural zero holds weight at " << x << "," << y;
            const auto cc = cellCentre(g, x, y, i, j);
            ASSERT_LE(std::hypot(cc[0] - c0[0], cc[1] - c0[1]), m.supportRadius + 1e-9)
                << "weight beyond the support radius at pixel " << x << "," << y << " cell " << i << "," << j;
          }
      }
    }
  // The band is a valid LTM band (fromBand checks structural zeros and finiteness).
  EXPECT_NO_THROW(Ltm::fromBand(g, 3, s.ltm.band()));
}

TEST(SimGlass, SupportRadiusIsHonouredWhenSmall) {
  GlassMaterial m;
  m.supportRadius = 1.2;
  m.sigma = 1.5;
  const SimulatedGlass s = slab(m, 2);
  for (int y = 0; y < 64; y += 2)
    for (int x = 0; x < 64; x += 2) {
      const auto c0 = centre(s, x, y);
      const float* wt = s.ltm.weights(x, y, 1);
      for (int i = 0; i < 9; ++i)
        for (int j = 0; j < 9; ++j)
          if (wt[i * 9 + j] != 0.f) {
            const auto cc = cellCentre(kGeom, x, y, i, j);
            ASSERT_LE(std::hypot(cc[0] - c0[0], cc[1] - c0[1]), 1.2 + 1e-9);
          }
    }
}

TEST(SimGlass, ShiftsAreSmoothAndBounded) {
  const GlassMaterial m;
  const SimulatedGlass s = slab(m, 4);
  double maxShift = 0, maxStep = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      const double su = s.shifts.at(y, x, 0), sv = s.shifts.at(y, x, 1);
      maxShift = std::max(maxShift, std::hypot(su, sv));
      if (x > 0)
        maxStep = std::max(maxStep, std::hypot(su - s.shifts.at(y, x - 1, 0), sv - s.shifts.at(y, x - 1, 1)));
    }
  EXPECT_LT(maxShift, m.shiftAmplitude);
  EXPECT_GT(maxShift, 0.3 * m.shiftAmplitude);
  // Neighbouring camera pixels are half a light pixel apart: a smooth field moves little (an
  // independent draw per pixel would jump by up to 2 delta).
  EXPECT_LT(maxStep, 0.5 * m.shiftAmplitude);
  const SimulatedGlass flat = slab(GlassMaterial::homogeneous(), 4);
  for (float v : flat.shifts.pixels()) ASSERT_EQ(v, 0.f);
}

TEST(SimGlass, HomogeneousGivesOnePsfPerSubPixelPhase) {
  GlassLayout lay;
  lay.paneSize = 0;
  lay.paintFraction = 0;
  lay.palette = {{0.7, 0.5, 0.3}};
  const SimulatedGlass s = slab(GlassMaterial::homogeneous(), 7, lay);
  const int w = 9, h = 4;
  // Camera 64 over light 32: two phases per axis; interior pixels' windows lie on the plane.
  for (int y = 2 * h; y < 64 - 2 * h - 2; ++y)
    for (int x = 2 * h; x < 64 - 2 * h - 2; ++x) {
      const int rx = 2 * h + (x % 2), ry = 2 * h + (y % 2);
      for (int c = 0; c < 3; ++c) {
        const float* a = s.ltm.weights(x, y, c);
        const float* b = s.ltm.weights(rx, ry, c);
        for (int k = 0; k < w * w; ++k) ASSERT_EQ(a[k], b[k]) << "pixel " << x << "," << y;
      }
    }
  // With the default layout (several colours, lead, paint) the unpainted glass still shares one
  // normalised PSF per phase: only the transmittance differs.
  const SimulatedGlass d = slab(GlassMaterial::homogeneous(), 7);
  for (int y = 2 * h; y < 64 - 2 * h - 2; ++y)
    for (int x = 2 * h; x < 64 - 2 * h - 2; ++x) {
      if (label(d, x, y) != LabelGlass) continue;
      const int px = x % 2, py = y % 2;
      const float* a = d.ltm.weights(x, y, 1);
      const float* b = s.ltm.weights(2 * h + px, 2 * h + py, 1);
      const double ta = d.transmittance.at(y, x, 1), tb = s.transmittance.at(2 * h + py, 2 * h + px, 1);
      for (int k = 0; k < w * w; ++k) ASSERT_NEAR(a[k] / ta, b[k] / tb, 1e-6);
    }
}

TEST(SimGlass, HomogeneousSameSizesIsToeplitz) {
  // Camera = light: every interior pixel has the same PSF (a banded Toeplitz T, Fig. 3c).
  GlassLayout lay;
  lay.paneSize = 0;
  lay.paintFraction = 0;
  lay.palette = {{0.9, 0.9, 0.9}};
  const BandGeometry g({24, 24}, {24, 24}, 7);
  const SimulatedGlass s = slab(GlassMaterial::homogeneous(), 1, lay, g, 1);
  const float* ref = s.ltm.weights(10, 10, 0);
  for (int y = 3; y < 21; ++y)
    for (int x = 3; x < 21; ++x)
      for (int k = 0; k < 49; ++k) ASSERT_EQ(s.ltm.weights(x, y, 0)[k], ref[k]);
  // ...and it is a genuine spread PSF, symmetric about the centre cell.
  EXPECT_LT(ref[24], 0.9f * 0.9f);
  EXPECT_GT(ref[24], 0.1f);
  EXPECT_NEAR(ref[23], ref[25], 1e-7);
  EXPECT_NEAR(ref[17], ref[31], 1e-7);
}

TEST(SimGlass, ClearGlassIsASingleCellContainingTheLightPosition) {
  const SimulatedGlass s = slab(GlassMaterial::clear(), 9);
  const BandGeometry& g = s.ltm.geometry();
  const int w = g.window(), h = g.halfWindow();
  int checked = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      if (label(s, x, y) != LabelGlass) continue;  // paint scatters, lead is dark
      const auto uv = g.lightPosition(x, y);
      const Anchor a = g.anchor(x, y);
      const int j = int(std::floor(uv[0])) - (a.x - h), i = int(std::floor(uv[1])) - (a.y - h);
      for (int c = 0; c < 3; ++c) {
        const float* wt = s.ltm.weights(x, y, c);
        int nz = 0;
        for (int k = 0; k < w * w; ++k) nz += wt[k] != 0.f;
        ASSERT_EQ(nz, 1) << "pixel " << x << "," << y;
        ASSERT_NEAR(wt[i * w + j], s.transmittance.at(y, x, c), 1e-7);
      }
      ++checked;
    }
  EXPECT_GT(checked, 1000);
}

TEST(SimGlass, BubblePeaksAreDisplaced) {
  GlassMaterial m;
  m.bubbleDensity = 25;
  const SimulatedGlass s = slab(m, 11);
  const int w = 9;
  int bubbles = 0, bubbleMoved = 0, glass = 0, glassMoved = 0;
  double bubbleShift = 0, glassShift = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      const int l = label(s, x, y);
      if (l != LabelBubble && l != LabelGlass) continue;
      const auto c0 = centre(s, x, y);
      const auto cm = centroid(s, x, y, 1);
      const float* wt = s.ltm.weights(x, y, 1);
      const int peak = int(std::max_element(wt, wt + w * w) - wt);
      const auto pc = cellCentre(kGeom, x, y, peak / w, peak % w);
      // Is the peak cell the one containing the PSF centre?
      const bool moved = !(std::floor(pc[0]) == std::floor(c0[0]) && std::floor(pc[1]) == std::floor(c0[1]));
      const double d = std::hypot(cm[0] - c0[0], cm[1] - c0[1]);
      if (l == LabelBubble) {
        ++bubbles;
        bubbleMoved += moved;
        bubbleShift += d;
      } else {
        ++glass;
        glassMoved += moved;
        glassShift += d;
      }
    }
  ASSERT_GT(bubbles, 50);
  EXPECT_GT(double(bubbleMoved) / bubbles, 0.6);
  EXPECT_GT(bubbleShift / bubbles, 0.6);
  EXPECT_LT(double(glassMoved) / glass, 0.1);
  EXPECT_LT(glassShift / glass, 0.1);
}

TEST(SimGlass, DeterministicFromSeedAndThreadCount) {
  GlassLayout lay;
  lay.seed = 42;
  const SimulatedGlass a = simulateGlass(kGeom, 3, GlassMaterial{}, lay, 1);
  const SimulatedGlass b = simulateGlass(kGeom, 3, GlassMaterial{}, lay, 2);
  EXPECT_EQ(a.ltm.band(), b.ltm.band());
  EXPECT_EQ(a.labels.pixels(), b.labels.pixels());
  EXPECT_EQ(a.shifts.pixels(), b.shifts.pixels());
  lay.seed = 43;
  const SimulatedGlass c = simulateGlass(kGeom, 3, GlassMaterial{}, lay, 1);
  EXPECT_NE(a.ltm.band(), c.ltm.band());
  EXPECT_NE(a.labels.pixels(), c.labels.pixels());
  EXPECT_NE(a.shifts.pixels(), c.shifts.pixels());
}

TEST(SimGlass, TwoSeedsAreTheSameMaterial) {
  // Same material, different layout seeds: PSF statistics of the plain glass agree.
  const BandGeometry g({96, 96}, {48, 48}, 9);
  auto stats = [&](std::uint64_t seed) {
    const SimulatedGlass s = slab(GlassMaterial{}, seed, {}, g, 1);
    double spread = 0, peak = 0;
    int n = 0;
    for (int y = 0; y < 96; ++y)
      for (int x = 0; x < 96; ++x) {
        if (label(s, x, y) != LabelGlass) continue;
        const auto cm = centroid(s, x, y, 0);
        const float* wt = s.ltm.weights(x, y, 0);
        const double t = s.transmittance.at(y, x, 0);
        double var = 0;
        for (int i = 0; i < 9; ++i)
          for (int j = 0; j < 9; ++j) {
            const auto cc = cellCentre(g, x, y, i, j);
            var += wt[i * 9 + j] / t * ((cc[0] - cm[0]) * (cc[0] - cm[0]) + (cc[1] - cm[1]) * (cc[1] - cm[1]));
          }
        spread += std::sqrt(var / 2);
        peak += *std::max_element(wt, wt + 81) / t;
        ++n;
      }
    return std::array<double, 2>{spread / n, peak / n};
  };
  const auto a = stats(100), b = stats(200);
  EXPECT_NEAR(a[0] / b[0], 1.0, 0.1);
  EXPECT_NEAR(a[1] / b[1], 1.0, 0.1);
  // And the typical PSF is realistic: an rms radius near the material's sigma (cell-integrated).
  EXPECT_GT(a[0], 0.7);
  EXPECT_LT(a[0], 1.2);
}

TEST(SimGlass, RejectsBadArgumentsNamingThem) {
  GlassMaterial m;
  EXPECT_NE(thrownMessage([&] { slab(m, 1, {}, kGeom, 2); }).find("channels"), std::string::npos);
  m.sigma = -1;
  EXPECT_NE(thrownMessage([&] { slab(m); }).find("sigma"), std::string::npos);
  m = {};
  m.supportRadius = 0.5;
  EXPECT_NE(thrownMessage([&] { slab(m); }).find("support_radius"), std::string::npos);
  m = {};
  m.anisotropy = 1;
  EXPECT_NE(thrownMessage([&] { slab(m); }).find("anisotropy"), std::string::npos);
  GlassLayout lay;
  lay.palette = {{0.5, 0.0, 0.5}};
  EXPECT_NE(thrownMessage([&] { slab({}, 1, lay); }).find("palette[0][1]"), std::string::npos);
  lay = {};
  lay.palette.clear();
  EXPECT_NE(thrownMessage([&] { slab({}, 1, lay); }).find("palette"), std::string::npos);
  lay = {};
  lay.paintFraction = 1.5;
  EXPECT_NE(thrownMessage([&] { slab({}, 1, lay); }).find("paint_fraction"), std::string::npos);
}

TEST(SimGlass, AffineMapAndSmallWindowsStayValid) {
  // Off-plane pixels (no cell on the light plane) get an all-zero row; clipping by a small window
  // keeps unit mass times transmittance.
  const BandGeometry g({20, 16}, {12, 10}, 3, Affine2{{0.7, 0.05, -1.5, -0.05, 0.7, 0.5}});
  const SimulatedGlass s = slab(GlassMaterial{}, 3, {}, g);
  EXPECT_NO_THROW(Ltm::fromBand(g, 3, s.ltm.band()));
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 20; ++x)
      for (int c = 0; c < 3; ++c) {
        const float* w = s.ltm.weights(x, y, c);
        ASSERT_NEAR(std::accumulate(w, w + 9, 0.0), s.transmittance.at(y, x, c), 1e-6);
      }
}

// ---------------------------------------------------------------------------------------------
// Patterns

TEST(SimPatterns, GaussianHasZeroMeanUnitVariance) {
  const ImageStack L = makePatterns(PatternKind::Gaussian, 100, {32, 32}, 1, 7);
  ASSERT_EQ(L.count(), 100);
  ASSERT_EQ(L.height(), 32);
  ASSERT_EQ(L.width(), 32);
  ASSERT_EQ(L.channels(), 1);
  const auto& v = const_cast<ImageStack&>(L).pixels();
  double s = 0, s2 = 0;
  for (float x : v) {
    s += x;
    s2 += double(x) * x;
  }
  const double mean = s / v.size(), var = s2 / v.size() - mean * mean;
  EXPECT_NEAR(mean, 0.0, 0.015);  // 5 standard errors for n = 102400
  EXPECT_NEAR(var, 1.0, 0.025);
}

TEST(SimPatterns, UniformAndBernoulliRanges) {
  ImageStack U = makePatterns(PatternKind::Uniform, 50, {20, 10}, 1, 3);
  ImageStack B = makePatterns(PatternKind::Bernoulli, 50, {20, 10}, 1, 3);
  double su = 0, sb = 0;
  for (float x : U.pixels()) {
    ASSERT_GE(x, 0.f);
    ASSERT_LE(x, 1.f);
    su += x;
  }
  for (float x : B.pixels()) {
    ASSERT_TRUE(x == 0.f || x == 1.f);
    sb += x;
  }
  EXPECT_NEAR(su / U.pixels().size(), 0.5, 0.01);
  EXPECT_NEAR(sb / B.pixels().size(), 0.5, 0.02);
}

TEST(SimPatterns, HadamardRowsAreOrthogonalWhenMIsAPowerOfTwo) {
  const int n = 64;  // 8 x 8 light: every column of the order-64 matrix is used
  ASSERT_EQ(hadamardOrder(64), 64);
  ImageStack L = makePatterns(PatternKind::Hadamard, n, {8, 8}, 1, 5);
  const float* d = L.data();
  for (int p = 0; p < n; ++p)
    for (int q = 0; q < n; ++q) {
      long dot = 0;
      for (int m = 0; m < n; ++m) dot += long(2 * d[p * n + m] - 1) * long(2 * d[q * n + m] - 1);
      ASSERT_EQ(dot, p == q ? n : 0) << "rows " << p << ", " << q;
    }
  // The all-ones row is skipped, except as the n-th frame.
  for (int p = 0; p < n - 1; ++p) EXPECT_LT(std::accumulate(d + p * n, d + (p + 1) * n, 0.0), n);
  EXPECT_EQ(std::accumulate(d + (n - 1) * n, d + n * n, 0.0), n);
  // Non-constant rows are balanced: half the pixels on.
  EXPECT_EQ(std::accumulate(d, d + n, 0.0), n / 2);
}

TEST(SimPatterns, HadamardScramblingGivesDistinctPixelSequences) {
  // M = 100 -> order 128; 90 frames: every light pixel must see its own on/off sequence (else a
  // window's L_n would be rank deficient).
  ASSERT_EQ(hadamardOrder(100), 128);
  ImageStack L = makePatterns(PatternKind::Hadamard, 90, {10, 10}, 1, 1);
  std::set<std::vector<float>> columns;
  for (int m = 0; m < 100; ++m) {
    std::vector<float> col;
    for (int p = 0; p < 90; ++p) col.push_back(L.data()[p * 100 + m]);
    columns.insert(col);
  }
  EXPECT_EQ(columns.size(), 100u);
  for (float v : L.pixels()) ASSERT_TRUE(v == 0.f || v == 1.f);
  EXPECT_NO_THROW(makePatterns(PatternKind::Hadamard, 128, {10, 10}, 1, 1));
  const std::string msg = thrownMessage([] { makePatterns(PatternKind::Hadamard, 129, {10, 10}, 1, 1); });
  EXPECT_NE(msg.find("count"), std::string::npos);
  EXPECT_NE(msg.find("128"), std::string::npos);
}

TEST(SimPatterns, ChannelsReplicatedUnlessIndependent) {
  for (PatternKind k : {PatternKind::Gaussian, PatternKind::Bernoulli, PatternKind::Hadamard}) {
    ImageStack w = makePatterns(k, 6, {8, 4}, 3, 2);
    ImageStack ind = makePatterns(k, 6, {8, 4}, 3, 2, true);
    const auto& a = w.pixels();
    const auto& b = ind.pixels();
    int differ = 0;
    for (std::size_t i = 0; i < a.size(); i += 3) {
      ASSERT_EQ(a[i], a[i + 1]);
      ASSERT_EQ(a[i], a[i + 2]);
      differ += b[i] != b[i + 1];
    }
    EXPECT_GT(differ, 0) << patternKindName(k);
  }
}

TEST(SimPatterns, DeterministicFromSeedAndThreads) {
  for (PatternKind k : {PatternKind::Gaussian, PatternKind::Uniform, PatternKind::Bernoulli, PatternKind::Hadamard}) {
    ImageStack a = makePatterns(k, 9, {7, 5}, 3, 11, true, 1);
    ImageStack b = makePatterns(k, 9, {7, 5}, 3, 11, true, 2);
    ImageStack c = makePatterns(k, 9, {7, 5}, 3, 12, true, 1);
    EXPECT_EQ(a.pixels(), b.pixels()) << patternKindName(k);
    EXPECT_NE(a.pixels(), c.pixels()) << patternKindName(k);
  }
}

TEST(SimPatterns, RejectsBadArguments) {
  EXPECT_NE(thrownMessage([] { makePatterns(PatternKind::Gaussian, 0, {4, 4}, 1, 0); }).find("count"),
            std::string::npos);
  EXPECT_NE(thrownMessage([] { makePatterns(PatternKind::Gaussian, 3, {0, 4}, 1, 0); }).find("light size"),
            std::string::npos);
  EXPECT_NE(thrownMessage([] { makePatterns(PatternKind::Gaussian, 3, {4, 4}, 0, 0); }).find("channels"),
            std::string::npos);
}

// ---------------------------------------------------------------------------------------------
// Noise

namespace {
struct Acquisition {
  SimulatedGlass glass;
  ImageStack L;
};
Acquisition acquisition() {
  return {slab(GlassMaterial{}, 2), makePatterns(PatternKind::Gaussian, 40, {32, 32}, 1, 3)};
}
}  // namespace

TEST(SimNoise, NoNoiseEqualsRelightExactly) {
  const Acquisition a = acquisition();
  const ImageStack Y = observe(a.glass.ltm, a.L.view(), NoiseModel::none());
  ImageStack R = relightStack(a.glass.ltm, a.L.view());
  EXPECT_EQ(const_cast<ImageStack&>(Y).pixels(), R.pixels());
  NoiseModel zero = NoiseModel::gaussian(0.0);
  ImageStack Z = observe(a.glass.ltm, a.L.view(), zero);
  EXPECT_EQ(Z.pixels(), R.pixels());
}

TEST(SimNoise, GaussianStdIsLevelTimesRmsPerChannel) {
  const Acquisition a = acquisition();
  ImageStack clean = relightStack(a.glass.ltm, a.L.view());
  for (double level : {0.01, 0.1}) {
    ImageStack Y = observe(a.glass.ltm, a.L.view(), NoiseModel::gaussian(level, 9));
    for (int c = 0; c < 3; ++c) {
      double s2 = 0, e = 0, e2 = 0;
      std::size_t n = 0;
      for (std::size_t i = c; i < clean.pixels().size(); i += 3, ++n) {
        const double y = clean.pixels()[i], d = double(Y.pixels()[i]) - y;
        s2 += y * y;
        e += d;
        e2 += d * d;
      }
      const double rms = std::sqrt(s2 / n), sd = std::sqrt(e2 / n - (e / n) * (e / n));
      EXPECT_NEAR(sd / (level * rms), 1.0, 0.03) << "level " << level << " channel " << c;
      EXPECT_NEAR(e / n, 0.0, 5 * level * rms / std::sqrt(double(n)));
    }
  }
}

TEST(SimNoise, DeterministicFromSeedAndThreads) {
  const Acquisition a = acquisition();
  ImageStack y1 = observe(a.glass.ltm, a.L.view(), NoiseModel::gaussian(0.05, 4), 1);
  ImageStack y2 = observe(a.glass.ltm, a.L.view(), NoiseModel::gaussian(0.05, 4), 2);
  ImageStack y3 = observe(a.glass.ltm, a.L.view(), NoiseModel::gaussian(0.05, 5), 2);
  EXPECT_EQ(y1.pixels(), y2.pixels());
  EXPECT_NE(y1.pixels(), y3.pixels());
}

TEST(SimNoise, ClipCapsValues) {
  const Acquisition a = acquisition();
  ImageStack clean = relightStack(a.glass.ltm, a.L.view());
  const float hi = *std::max_element(clean.pixels().begin(), clean.pixels().end());
  NoiseModel n = NoiseModel::none();
  n.clip = 0.5 * hi;
  ImageStack Y = observe(a.glass.ltm, a.L.view(), n);
  int capped = 0;
  for (std::size_t i = 0; i < Y.pixels().size(); ++i) {
    ASSERT_LE(Y.pixels()[i], float(n.clip));
    if (clean.pixels()[i] > n.clip) {
      ASSERT_EQ(Y.pixels()[i], float(n.clip));
      ++capped;
    } else {
      ASSERT_EQ(Y.pixels()[i], clean.pixels()[i]);
    }
  }
  EXPECT_GT(capped, 0);
}

TEST(SimNoise, PoissonGaussianMeanAndVariance) {
  for (double y : {0.03, 0.5}) {  // lambda = 3 (inversion) and 50 (PTRS)
    const double gain = 0.01, read = 0.02;
    ImageStack Y(1, 200, 200, 1, float(y));
    addNoise(Y.view(), NoiseModel::poissonGaussian(gain, read, 3));
    double s = 0, s2 = 0;
    for (float v : Y.pixels()) {
      s += v;
      s2 += double(v) * v;
    }
    const double n = double(Y.pixels().size()), mean = s / n, var = s2 / n - mean * mean;
    const double want = gain * y + read * read;
    EXPECT_NEAR(mean, y, 5 * std::sqrt(want / n)) << "y = " << y;
    EXPECT_NEAR(var / want, 1.0, 0.04) << "y = " << y;
  }
}

TEST(SimNoise, PoissonSamplerMoments) {
  for (double lambda : {0.5, 4.0, 11.9, 12.0, 30.0, 1000.0}) {
    double s = 0, s2 = 0;
    const int n = 40000;
    for (int i = 0; i < n; ++i) {
      CounterRng rng(1, 99, std::uint64_t(i));
      const double k = double(rng.poisson(lambda));
      s += k;
      s2 += k * k;
    }
    const double mean = s / n, var = s2 / n - mean * mean;
    EXPECT_NEAR(mean, lambda, 5 * std::sqrt(lambda / n)) << lambda;
    EXPECT_NEAR(var / lambda, 1.0, 0.05) << lambda;
  }
}

TEST(SimNoise, RejectsBadModels) {
  const Acquisition a = acquisition();
  NoiseModel n = NoiseModel::gaussian(-0.1);
  EXPECT_NE(thrownMessage([&] { observe(a.glass.ltm, a.L.view(), n); }).find("level"), std::string::npos);
  n = NoiseModel::poissonGaussian(0, 0);
  EXPECT_NE(thrownMessage([&] { observe(a.glass.ltm, a.L.view(), n); }).find("gain"), std::string::npos);
  n = NoiseModel::none();
  n.clip = -1;
  EXPECT_NE(thrownMessage([&] { observe(a.glass.ltm, a.L.view(), n); }).find("clip"), std::string::npos);
  ImageStack wrong(2, 16, 16, 1);
  EXPECT_THROW(observe(a.glass.ltm, wrong.view(), NoiseModel::none()), InvalidArgument);
}
