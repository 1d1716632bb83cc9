// SPDX-License-Identifier: Apache-2.0
// Natural illumination (simulate/sky.h) and frame screening (recovery/screening.h).
#include <gtest/gtest.h>

#include <cmath>
#include <numeric>

#include "vitrail/recovery/screening.h"
#include "vitrail/simulate/sky.h"

using namespace vitrail;

namespace {

Environment uniformMap(float r, float g, float b, int w = 64, int h = 32) {
  Image img(h, w, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      img.at(y, x, 0) = r;
      img.at(y, x, 1) = g;
      img.at(y, x, 2) = b;
    }
  return Environment(std::move(img));
}

// Radiance = elevation-dependent gradient plus texture, so that frames have spatial detail.
Environment texturedMap(int w = 256, int h = 128) {
  Image img(h, w, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double v = 1.0 - (y + 0.5) / h;
      const double t = 0.5 + 0.25 * std::sin(x * 0.37) * std::cos(y * 0.23);
      img.at(y, x, 0) = float(0.3 + 0.6 * v * t);
      img.at(y, x, 1) = float(0.4 + 0.7 * v * t);
      img.at(y, x, 2) = float(0.6 + 0.9 * v);
    }
  return Environment(std::move(img));
}

double frameMean(const ImageStack& s, int p) {
  const std::size_t n = s.view().frameStride();
  const float* f = s.data() + std::size_t(p) * n;
  return std::accumulate(f, f + n, 0.0) / double(n);
}

}  // namespace

TEST(Sky, SolarPositionMatchesTheTextbookCases) {
  // June solstice noon at 46.5°N: 90 − 46.5 + 23.44.
  const SunPosition noon = solarPosition(172, 12.0, 46.5);
  EXPECT_NEAR(noon.elevation, 66.94, 0.1);
  EXPECT_NEAR(noon.azimuth, 180.0, 0.5);
  // Equatorial equinox noon: the zenith; the morning sun in the east, symmetric afternoon.
  EXPECT_GT(solarPosition(81, 12.0, 0.0).elevation, 89.0);
  const SunPosition am = solarPosition(172, 9.0, 46.5), pm = solarPosition(172, 15.0, 46.5);
  EXPECT_NEAR(am.elevation, pm.elevation, 1e-9);
  EXPECT_NEAR(am.azimuth + pm.azimuth, 360.0, 1e-9);
  EXPECT_LT(am.azimuth, 180.0);
  EXPECT_LT(solarPosition(172, 0.0, 46.5).elevation, -15.0);  // midnight
  EXPECT_THROW(solarPosition(172, 12, 91), InvalidArgument);
}

TEST(Sky, EquirectangularMappingIsBlenders) {
  auto uv = Environment::uvOf({1, 0, 0});
  EXPECT_NEAR(uv[0], 0.5, 1e-12);  // +X at the centre
  EXPECT_NEAR(uv[1], 0.5, 1e-12);
  uv = Environment::uvOf({0, 1, 0});
  EXPECT_NEAR(uv[0], 0.25, 1e-12);
  uv = Environment::uvOf({0, 0, 1});
  EXPECT_NEAR(uv[1], 1.0, 1e-12);  // zenith at the top
  for (double u : {0.05, 0.3, 0.77})
    for (double v : {0.1, 0.5, 0.93}) {
      const auto back = Environment::uvOf(Environment::directionAt(u, v));
      EXPECT_NEAR(back[0], u, 1e-12);
      EXPECT_NEAR(back[1], v, 1e-12);
    }
  // Azimuth/elevation round trip.
  const SunPosition p = positionOf(directionOf({123.0, 17.0}));
  EXPECT_NEAR(p.azimuth, 123.0, 1e-9);
  EXPECT_NEAR(p.elevation, 17.0, 1e-9);
}

TEST(Sky, LightPlaneLooksAlongTheNormal) {
  WindowView v;
  v.normal = {0, -1, 0};
  v.fov = 90;
  const Size2 light{32, 16};
  const Direction c = lightPlaneDirection(v, light, 16, 8);
  EXPECT_NEAR(c[1], -1.0, 1e-12);
  // Left edge at 45° to the east... looking south, +X (east) is on the left: right = n × up.
  const Direction left = lightPlaneDirection(v, light, 0, 8);
  EXPECT_NEAR(std::atan2(left[0], -left[1]) * 180 / 3.14159265358979, 45.0, 1e-9);
  const Direction top = lightPlaneDirection(v, light, 16, 0);
  EXPECT_GT(top[2], 0);
  v.up = {0, -2, 0};
  EXPECT_THROW(lightPlaneDirection(v, light, 0, 0), InvalidArgument);
}

TEST(Sky, UniformSkyGivesAUniformPlaneAndGradientsKeepTheirOrder) {
  const Environment env = uniformMap(0.5f, 1.0f, 2.0f);
  const Image plane = sampleLightPlane(env, WindowView{}, {12, 10});
  for (int y = 0; y < 10; ++y)
    for (int x = 0; x < 12; ++x) {
      EXPECT_NEAR(plane.at(y, x, 0), 0.5, 1e-6);
      EXPECT_NEAR(plane.at(y, x, 2), 2.0, 1e-6);
    }
  const Image g = sampleLightPlane(texturedMap(), WindowView{}, {8, 16});
  // Blue grows with elevation: top rows brighter than bottom rows.
  for (int y = 1; y < 16; ++y) EXPECT_LT(g.at(y, 4, 2), g.at(y - 1, 4, 2));
}

TEST(Sky, EnvironmentRefusesBadPixelsAndFindsItsSun) {
  Image bad(8, 16, 3, 1.f);
  bad.at(3, 5, 1) = -1.f;
  EXPECT_THROW(Environment{bad}, InvalidArgument);
  Image img(64, 128, 3, 1.f);
  for (int c = 0; c < 3; ++c) img.at(10, 40, c) = 1e5f;  // a sun high in the sky
  const Environment env(std::move(img));
  EXPECT_TRUE(env.hasSun());
  const SunPosition s = positionOf(env.brightest());
  EXPECT_NEAR(s.elevation, 90.0 * (1.0 - 2.0 * (10.5 / 64.0)), 1e-6);
  EXPECT_FALSE(env.withoutSun().hasSun());
  EXPECT_THROW(loadEnvironment("/nonexistent/sky.exr"), IoError);
}

TEST(Sky, TimeLapseIsDeterministicAndPlantsItsFrames) {
  NaturalIlluminationOptions o;
  o.frames = 24;
  o.days = 1.0;
  o.hours = {8, 18};
  o.nightFrames = {3};
  o.sunBehindFrames = {11};
  o.samples = 2;
  o.seed = 7;
  const Environment env = texturedMap();
  o.threads = 1;
  NaturalIllumination a = naturalIllumination(env, {16, 16}, o);
  o.threads = 2;
  NaturalIllumination b = naturalIllumination(env, {16, 16}, o);
  ASSERT_EQ(a.light.pixels(), b.light.pixels());  // any thread count
  o.seed = 8;
  EXPECT_NE(naturalIllumination(env, {16, 16}, o).light.pixels(), a.light.pixels());
  ASSERT_EQ(a.frames.size(), 24u);
  std::vector<double> means;
  for (int p = 0; p < 24; ++p) means.push_back(frameMean(a.light, p));
  std::vector<double> sorted = means;
  std::sort(sorted.begin(), sorted.end());
  const double median = sorted[12];
  for (int p = 0; p < 24; ++p) {
    const FrameInfo& f = a.frames[p];
    EXPECT_GE(f.solarHour, 8.0);
    EXPECT_LT(f.solarHour, 18.0);
    if (p == 3) {
      EXPECT_EQ(f.planted, "night");
      EXPECT_TRUE(f.night);
      EXPECT_LT(means[p], 1e-2 * median);
    } else if (p == 11) {
      EXPECT_EQ(f.planted, "sun_behind");
      EXPECT_TRUE(f.sunBehind);
      EXPECT_GT(f.sunIrradiance, 0);
    } else {
      EXPECT_FALSE(f.night);
      EXPECT_FALSE(f.sunBehind) << p;  // south window, 20° up: the summer sun passes above its view
      EXPECT_GT(means[p], 0.1 * median);
    }
  }
  // The daylight follows the sun: noon brighter than the late afternoon.
  EXPECT_GT(a.frames[12].daylight, a.frames[22].daylight);
  EXPECT_GT(a.condition[0].median, 1.0);
}

TEST(Sky, ContrastKnobConditionsEachChannel) {
  NaturalIlluminationOptions o;
  o.frames = 40;
  o.hours = {8, 18};
  o.samples = 2;
  o.channelContrast = {0.1, 1.0, 1.0};
  const NaturalIllumination r = naturalIllumination(texturedMap(), {16, 16}, o, 5);
  // A factor k on the spatial detail divides the small eigenvalues by k²: cond grows ~100×.
  EXPECT_GT(r.condition[0].median, 20.0 * r.condition[1].median);
  EXPECT_EQ(r.conditionWindow, 5);
}

TEST(Sky, ConditionNumbersOfKnownStacks) {
  // Every frame identical: rank one, singular.
  ImageStack same(20, 6, 6, 1, 1.f);
  EXPECT_EQ(windowConditionNumbers(same.view(), 3)[0].median, 1e16);
  // Orthogonal frames (the identity on a 3x3 window): perfectly conditioned.
  ImageStack eye(9, 3, 3, 1, 0.f);
  for (int p = 0; p < 9; ++p) eye.data()[p * 9 + p] = 2.f;
  const auto s = windowConditionNumbers(eye.view(), 3);
  EXPECT_NEAR(s[0].median, 1.0, 1e-12);
  EXPECT_EQ(s[0].windows, 1);
  EXPECT_THROW(windowConditionNumbers(eye.view(), 4), InvalidArgument);
  EXPECT_THROW(windowConditionNumbers(eye.view(), 5), InvalidArgument);
}

TEST(Sky, ScheduleRefusesBadOptions) {
  NaturalIlluminationOptions o;
  o.frames = 10;
  o.nightFrames = {10};
  EXPECT_THROW(naturalSchedule(o), InvalidArgument);
  o.nightFrames = {2};
  o.sunBehindFrames = {2};
  EXPECT_THROW(naturalSchedule(o), InvalidArgument);
  o.sunBehindFrames = {};
  o.hours = {18, 8};
  EXPECT_THROW(naturalSchedule(o), InvalidArgument);
  o.hours = {0, 24};
  o.view.fov = 180;
  EXPECT_THROW(naturalIllumination(uniformMap(1, 1, 1), {8, 8}, o), InvalidArgument);
}

TEST(Screening, FindsDarkSunAndSaturatedFramesAndNoOthers) {
  const int P = 30;
  ImageStack L(P, 8, 8, 3, 1.f);
  for (int p = 0; p < P; ++p)
    for (int i = 0; i < 64 * 3; ++i) L.data()[p * 64 * 3 + i] = float(1.0 + 0.3 * std::sin(p * 0.7 + i * 0.13));
  for (int i = 0; i < 64 * 3; ++i) L.data()[4 * 64 * 3 + i] *= 1e-4f;  // night
  for (int c = 0; c < 3; ++c) L.data()[(9 * 64 + 20) * 3 + c] = 5000.f;  // the sun in one pixel
  ScreeningReport r = screenFrames(L.view());
  EXPECT_EQ(r.rejected, (std::vector<int>{4, 9}));
  EXPECT_EQ(r.frames[4].reason, "dark");
  EXPECT_EQ(r.frames[9].reason, "sun_behind");
  EXPECT_GT(r.frames[9].peakScore, 5.0);
  EXPECT_EQ(int(r.kept.size()), P - 2);
  // Observations saturated in frame 17 only.
  ImageStack Y(P, 4, 4, 3, 0.5f);
  for (int i = 0; i < 16 * 3; ++i) Y.data()[17 * 48 + i] = 1.f;
  ScreeningOptions o;
  o.observationClip = 1.0;
  r = screenFrames(L.view(), o, Y.view());
  EXPECT_EQ(r.rejected, (std::vector<int>{4, 9, 17}));
  EXPECT_EQ(r.frames[17].reason, "saturated");
  // The user's word is last.
  o.keep = {9};
  o.reject = {0};
  r = screenFrames(L.view(), o, Y.view());
  EXPECT_EQ(r.rejected, (std::vector<int>{0, 4, 17}));
  EXPECT_EQ(r.frames[9].reason, "kept by user: sun_behind");
  EXPECT_EQ(r.frames[0].reason, "rejected by user");
  o.reject = {9};
  EXPECT_THROW(screenFrames(L.view(), o), InvalidArgument);
  o.keep = {};
  o.reject = {30};
  EXPECT_THROW(screenFrames(L.view(), o), InvalidArgument);
}

TEST(Screening, NearDuplicatesAreOptional) {
  ImageStack L(6, 4, 4, 1, 1.f);
  for (int p = 0; p < 6; ++p)
    for (int i = 0; i < 16; ++i) L.data()[p * 16 + i] = float(1 + 0.5 * std::sin(i * (p + 1) * 0.9));
  for (int i = 0; i < 16; ++i) L.data()[3 * 16 + i] = 2.f * L.data()[1 * 16 + i];  // frame 1, twice as bright
  EXPECT_TRUE(screenFrames(L.view()).rejected.empty());
  ScreeningOptions o;
  o.duplicateTolerance = 1e-3;
  const ScreeningReport r = screenFrames(L.view(), o);
  EXPECT_EQ(r.rejected, (std::vector<int>{3}));
  EXPECT_EQ(r.frames[3].duplicateOf, 1);
  ImageStack nan(3, 2, 2, 1, 1.f);
  nan.data()[5] = NAN;
  EXPECT_THROW(screenFrames(nan.view()), InvalidArgument);
}
